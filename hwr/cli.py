"""The `hwr` command line: synth, compose, train, eval, recognize.

Owns: argument parsing (typer), progress bars and tables on stderr (rich), one JSON object
on stdout with --json, and the exit-status contract: bad input (`hwr.errors.InputError`,
raised by hwr's input checks) becomes one line `error: ...` on stderr and exit status 2,
never a traceback; an OSError (an output file that cannot be written) is one line and exit
status 1; any other exception is a bug and ends with its traceback and exit status 1.

Must not: import any UAV package, hold recognition logic (it calls hwr's modules), or turn
an error other than `InputError` into exit status 2.
"""

from __future__ import annotations

import errno
import functools
import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from hwr.errors import InputError

try:  # typer >= 0.20 carries its own copy of click
    from typer._click import exceptions as _click_errors
except ImportError:  # pragma: no cover
    from click import exceptions as _click_errors



class _App(typer.Typer):
    """typer.Typer whose usage errors (an unknown command or option, a value that does not parse)
    end, like InputError, in one line `error: ...` on stderr and exit status 2 instead of click's
    usage box; this holds for both entry points (`hwr.cli:app` and `hwr.cli:main`)."""

    def __call__(self, *args, **kwargs):
        kwargs.setdefault("standalone_mode", False)
        try:
            rc = super().__call__(*args, **kwargs)
        except _click_errors.ClickException as exc:  # UsageError, BadParameter, NoSuchOption, FileError ...
            msg = " ".join(exc.format_message().split())
            ctx = getattr(exc, "ctx", None)
            where = f"{ctx.command_path}: " if ctx is not None and ctx.command_path else ""
            typer.echo(f"error: {where}{msg or type(exc).__name__}", err=True)
            raise SystemExit(2 if isinstance(exc, _click_errors.UsageError) else exc.exit_code) from None
        except _click_errors.Abort:
            typer.echo("error: interrupted", err=True)
            raise SystemExit(130) from None
        raise SystemExit(rc if isinstance(rc, int) else 0)


app = _App(add_completion=False, no_args_is_help=False,
           help="Handwritten word recognition: LeNet + recurrent belief propagation over a dictionary trie.")
err = Console(stderr=True)
MAX_IMAGES = 100_000  # most word images one synth / compose / eval call makes (words x images per word)
MAX_EPOCHS = 1000
USER_PATH_ERRNOS = {errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EACCES, errno.EPERM, errno.EROFS,
                    errno.ENAMETOOLONG, errno.EEXIST}
"""OSErrors that a path the user gave explains (exit 2); others, such as a full disk, exit 1"""


def _check_out(path: Path, folder: bool) -> None:
    """Refuse an output path that cannot be written, before any work: an existing folder where a
    file is wanted (or a file where a folder is), or a nearest existing parent that is not a
    writable folder."""
    if path.exists() and path.is_dir() != folder:
        raise InputError(f"--out exists and is {'not ' if folder else ''}a folder: {path}")
    parent = path if folder else path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"--out is under a file, not a folder: {path}")
    if not os.access(parent, os.W_OK):
        raise InputError(f"--out folder is not writable: {parent}")
    if len(path.name.encode()) > 255:
        raise InputError(f"--out name is too long ({len(path.name.encode())} bytes): {path.name[:40]}...")


def _check_count(words: int, images_per_word: int = 1) -> None:
    """Refuse non-positive or absurd counts before any work (one line, exit 2)."""
    if words <= 0 or images_per_word <= 0:
        raise InputError("--words and --images-per-word must be positive")
    if words * images_per_word > MAX_IMAGES:
        raise InputError(f"at most {MAX_IMAGES} word images per call, asked for {words * images_per_word}")


def _fail(msg: str, code: int) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(code)


def _guard(fn):
    """InputError -> one line on stderr, exit status 2; an OSError -> one line, exit status 2
    when the user's path explains it (missing, not a folder, no permission, read-only, name too
    long), else 1 (a full disk); anything else propagates (traceback, 1)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except InputError as exc:
            _fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__, 2)
        except OSError as exc:
            bad_path = exc.errno in USER_PATH_ERRNOS or isinstance(exc, (FileNotFoundError, NotADirectoryError,
                                                                         IsADirectoryError, PermissionError))
            _fail(f"{exc.strerror or type(exc).__name__}: {exc.filename or exc}", 2 if bad_path else 1)
    return wrapper


@app.command()
@_guard
def synth(words: Annotated[int, typer.Option("--words", help="number of dictionary words")] = 20,
          seed: Annotated[int, typer.Option(help="random seed")] = 0,
          out: Annotated[Path, typer.Option("--out", help="output folder")] = Path("hwr_words"),
          images_per_word: Annotated[int, typer.Option(help="images per word")] = 1,
          split: Annotated[str, typer.Option(help="writers: train, val or test")] = "test",
          as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False) -> None:
    """Write synthetic word images (PNG, §2.3.1) and labels.csv."""
    from hwr.synth import write_dataset

    if out.exists() and not out.is_dir():
        raise InputError(f"--out exists and is not a folder: {out}")
    _check_count(words, images_per_word)
    _check_out(out, folder=True)
    rows = write_dataset(out, words, seed, images_per_word, split)
    if as_json:
        print(json.dumps({"out": str(out), "images": len(rows), "labels": str(out / "labels.csv")}))
    else:
        err.print(f"wrote {len(rows)} images and labels.csv to {out}")


@app.command()
@_guard
def train(out: Annotated[Path, typer.Option(help="checkpoint to write")] = Path("hwr_lenet.pt"),
          epochs: Annotated[int, typer.Option(help="training epochs")] = 3,
          seed: Annotated[int, typer.Option(help="random seed")] = 0,
          fonts: Annotated[bool, typer.Option(help="use installed handwriting fonts")] = True,
          as_json: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False) -> None:
    """Train the LeNet character recognizer on CPU; report per-class top-i test accuracy (Fig. 2.9)."""
    from hwr.model import save_checkpoint
    from hwr.train import TrainConfig, train_recognizer

    if not 0 < epochs <= MAX_EPOCHS:
        raise InputError(f"--epochs must be 1 .. {MAX_EPOCHS}")
    _check_out(out, folder=False)
    rec, report = train_recognizer(TrainConfig(epochs=epochs, seed=seed, use_fonts=fonts))
    save_checkpoint(out, rec)
    report["checkpoint"] = str(out)
    table = Table(title="test accuracy: true letter within the i highest scores")
    table.add_column("letter")
    for i in range(1, 7):
        table.add_column(f"top-{i}", justify="right")
    for c, vals in report["test_topi_per_class"].items():
        table.add_row(c, *[f"{v:.2f}" for v in vals])
    table.add_row("mean", *[f"{v:.3f}" for v in report["test_topi_mean"]])
    err.print(table)
    err.print(f"trained in {report['train_seconds']:.0f} s, wrote {out}")
    if as_json:
        report.pop("history", None)
        print(json.dumps(report))


@app.command("eval")
@_guard
def eval_cmd(words: Annotated[int, typer.Option("--words", help="evaluation words")] = 100,
             images_per_word: Annotated[int, typer.Option(help="images per word")] = 1,
             seed: Annotated[int, typer.Option(help="random seed")] = 0,
             model: Annotated[Path | None, typer.Option(help="checkpoint")] = None,
             allow_unverified: Annotated[bool, typer.Option(
                 "--allow-unverified", help="load a checkpoint that has no tensor digest (with a warning)")] = False,
             ablation: Annotated[bool, typer.Option(help="also run the ablation")] = True,
             as_json: Annotated[bool, typer.Option("--json", help="print results as one JSON object")] = False) -> None:
    """Evaluate the full system, the baselines and the ablation on synthetic test-writer words."""
    from hwr.evaluate import evaluate
    from hwr.recognize import WordRecognizer

    _check_count(words, images_per_word)
    wr = WordRecognizer.load(str(model) if model else None, allow_unverified=allow_unverified)
    with Progress(console=err, transient=True) as bar:
        task = bar.add_task("hwr eval", total=words * images_per_word)
        res = evaluate(words, images_per_word, seed, wr, ablation, progress=lambda: bar.advance(task))
    table = Table(title=f"hwr eval: {words} words x {images_per_word} images, seed {seed}")
    for col in ("system", "top1", "top5", "top10", "top20", "cand", "E[rank]", "mrr", "ms/word"):
        table.add_column(col, justify="right")
    rows = dict(res["systems"]) | {f"ablation {k}": v for k, v in res.get("ablation", {}).items()}
    for name, m in rows.items():
        er = m["expected_rank"]
        table.add_row(name, *[f"{m[f'top{k}']:.3f}" for k in (1, 5, 10, 20)], f"{m['mean_candidates']:.1f}",
                      "-" if er is None else f"{er:.2f}", f"{m['mrr']:.3f}", f"{m['ms_per_word']:.1f}")
    err.print(table)
    if as_json:
        print(json.dumps(res))


@app.command()
@_guard
def recognize(images: Annotated[list[Path], typer.Argument(help="word images (PNG, JPEG, ...), any height, "
                                                               "dark on light or light on dark, grey or colour")],
              top: Annotated[int, typer.Option(help="candidates to show")] = 10,
              line: Annotated[bool, typer.Option("--line", help="each image is a line: split it at word gaps")] = False,
              model: Annotated[Path | None, typer.Option(help="checkpoint (default: the shipped model)")] = None,
              dictionary: Annotated[Path | None, typer.Option(
                  help="word list, one word per line (default: the shipped dictionary)")] = None,
              as_json: Annotated[bool, typer.Option("--json", help="print results as one JSON object")] = False,
              allow_unverified: Annotated[bool, typer.Option(
                  "--allow-unverified", help="load a checkpoint that has no tensor digest (with a warning)")] = False,
              ) -> None:
    """Recognize word images: ranked candidate words with scores (Table 2.1)."""
    import torch

    from hwr.recognize import WordRecognizer
    from hwr.synth import read_word_image, split_line

    if top <= 0:
        raise InputError("--top must be positive")
    if model is not None and not model.is_file():
        raise InputError(f"model file not found: {model}")
    if dictionary is not None and not dictionary.is_file():
        raise InputError(f"dictionary not found: {dictionary}")
    torch.set_num_threads(1)
    inks = [read_word_image(p) for p in images]  # validate every input before loading the model
    words = [split_line(ink) if line else [ink] for ink in inks]
    wr = WordRecognizer.load(str(model) if model else None, str(dictionary) if dictionary else None,
                             allow_unverified=allow_unverified)
    results = []
    with Progress(console=err, transient=True, disable=sum(map(len, words)) < 50) as bar:
        task = bar.add_task("hwr recognize", total=sum(map(len, words)))
        # LeNet runs batched over the spans of many images at a time
        flat = iter(wr.recognize_many([ink for pieces in words for ink in pieces],
                                      progress=lambda n: bar.advance(task, n)))
        for p, pieces in zip(images, words):
            found = []
            for _ in pieces:
                c = next(flat)
                found.append({"candidates": [{"word": w, "score": float(s)} for w, s in zip(c.words[:top],
                                                                                           c.scores[:top])],
                              "n_candidates": len(c.words), "n_observations": c.n_observations})
            results.append({"image": str(p), **(found[0] if not line else {"words": found})})
    if as_json:
        print(json.dumps({"results": results}))
        return
    for r in results:
        parts = r["words"] if line else [r]
        if line:
            print(f"{r['image']}: " + " ".join(w["candidates"][0]["word"] if w["candidates"] else "?" for w in parts))
        else:
            best = ", ".join(f"{c['word']} ({c['score']:.2f})" for c in r["candidates"])
            print(f"{r['image']}: {best or '(no candidate)'}")


@app.command()
@_guard
def compose(folder: Annotated[Path, typer.Argument(help="folder of <letter>/<n>.png letter images")],
            out: Annotated[Path, typer.Option("--out", help="output folder")] = Path("hwr_composed"),
            words: Annotated[int, typer.Option("--words", help="number of words")] = 300,
            seed: Annotated[int, typer.Option(help="random seed")] = 0,
            height: Annotated[int, typer.Option(help="word height in px")] = 28,
            writers: Annotated[str | None, typer.Option(
                help="use only files with these numbers, e.g. 17-20 (same number = same writer)")] = None,
            tail: Annotated[float | None, typer.Option(
                help="use only the last fraction of each letter's files in number order, e.g. 0.2")] = None,
            dictionary: Annotated[Path | None, typer.Option(help="word list (default: the shipped one)")] = None,
            as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False) -> None:
    """Compose dictionary words from letter images (neighbours may touch) and write PNGs + labels.csv."""
    from hwr import letters
    from hwr.data import load_words

    if out.exists() and not out.is_dir():
        raise InputError(f"--out exists and is not a folder: {out}")
    if writers is not None and tail is not None:
        raise InputError("give --writers or --tail, not both")
    if tail is not None and not 0 < tail <= 1:
        raise InputError(f"--tail must be in (0, 1], got {tail}")
    _check_count(words)
    _check_out(out, folder=True)
    files = letters.scan_folder(folder)
    pool = letters.select(files, letters.parse_writers(writers) if writers else None,
                          (1.0 - tail, 1.0) if tail else None)
    if not pool:
        raise InputError(f"no letter files in {folder} match the selection")
    vocab = load_words(str(dictionary) if dictionary else None)
    with Progress(console=err, transient=True) as bar:
        task = bar.add_task("hwr compose", total=words)
        rows = letters.compose_dataset(pool, out, words, seed, vocab, height, root=folder,
                                       progress=lambda: bar.advance(task))
    summary = {"out": str(out), "images": len(rows), "labels": str(out / "labels.csv"),
               "letters": "".join(sorted(pool)), "letter_files": sum(map(len, pool.values()))}
    if as_json:
        print(json.dumps(summary))
    else:
        err.print(f"wrote {len(rows)} images and labels.csv to {out}")


def main() -> None:  # pragma: no cover
    app()  # exits with the command's status (see _App)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
