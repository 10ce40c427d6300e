"""Shared CLI plumbing: JSON on stdout, human output and progress bars on stderr, and the
exit-status rule (DESIGN.md contracts).

Owns the exit-status rule of every command: bad input (`uav.errors.InputError`, raised by
input checks only) ends in one line `error: ...` on stderr and exit status 2 (`user_errors`,
`fail`); a user's file that is missing, a folder or unreadable is bad input (`input_file`), and
so is a path the command cannot write or read (an OSError naming a file: a folder where a file
is wanted, a file where a folder is wanted, a read-only folder, a name too long) and a file
that ends early (EOFError: bad input, not Ctrl-C); anything else (a tool that failed, a bug)
is not caught here: its cause is printed and the exit status is 1 (`edgeflight_cli.main.main`).
Before the error line, a progress bar still on screen is cleared, and numpy's RuntimeWarnings
raised on the way (NaN or overflow in bad data) are dropped: the error names the problem in
one line. A command that succeeds prints each such warning once as a `warning:` line.

Also owns the two helpers every command uses for its outputs and counts: `output_path` /
`output_dir` (every check on an output path before the first byte is written: the folder is a
folder and writable, the name fits, the suffix is one the writer knows), `atomic_write` (a
temporary file in the target folder, renamed over the target only when complete, so a failure
leaves the old file untouched; uav.files, re-exported here), and `count_option` (a count option bounded by a limit of
uav.limits, checked before any work starts).
Must not: import a stage (torch, train, export, hdl, firmware_sim) or turn any other error
into exit status 2.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from uav import limits
from uav.errors import InputError
from uav.files import atomic_write
from uav.plain import to_plain

__all__ = ["InputError", "atomic_write", "count_option", "emit_json", "fail", "input_file", "npz_input",
           "output_dir", "output_path", "progress", "stderr", "user_errors"]

NAME_MAX = 255  # bytes of one path component on the file systems this runs on (ext4, tmpfs, APFS)

stderr = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])


def emit_json(obj: dict) -> None:
    """Print exactly one JSON object on stdout."""
    sys.stdout.write(json.dumps(to_plain(obj), sort_keys=False) + "\n")
    sys.stdout.flush()


def _clear_live() -> None:
    """Stop and erase any progress bar or status spinner still drawn on stderr."""
    for live in list(getattr(stderr, "_live_stack", [])):
        live.transient = True
        with contextlib.suppress(Exception):
            live.stop()


def fail(message: str) -> NoReturn:
    """One line on stderr, exit status 2 (bad input)."""
    _clear_live()
    first = str(message).strip().splitlines()[0] if str(message).strip() else "invalid input"
    stderr.print(f"[bold red]error:[/] {first}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def path_error_message(exc: OSError) -> str | None:
    """One line for an OSError about a user's path (it names a file), or None for another OSError
    (a socket, a tool): those are not bad input."""
    if exc.filename is None or isinstance(exc, (ConnectionError, TimeoutError, BlockingIOError)):
        return None
    target = f"{exc.filename}" + (f" -> {exc.filename2}" if exc.filename2 is not None else "")
    reason = exc.strerror or type(exc).__name__
    if isinstance(exc, NotADirectoryError):
        reason = "a part of the path is a file, not a folder"
    elif isinstance(exc, IsADirectoryError):
        reason = "it is a folder, not a file"
    return f"{target}: {reason}"


def user_errors(func: F) -> F:
    """Wrap a command: the `InputError` it raises becomes `fail` (one line, exit 2), as do an
    OSError about a user's path and an EOFError (a file that ends early); every other exception
    passes through (a tool failure or a bug is never shown as bad input)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with _numpy_warnings() as held:
            result = _mapped(func, args, kwargs)
        for message in held:  # the command succeeded: say what numpy warned about, once each
            stderr.print(f"[yellow]warning:[/] {message}", highlight=False, soft_wrap=True)
        return result

    wrapper.user_errors = True  # type: ignore[attr-defined]  # tests check every command has it
    return wrapper  # type: ignore[return-value]


@contextlib.contextmanager
def _numpy_warnings() -> Iterator[list]:
    """Hold back RuntimeWarnings (numpy on NaN, overflow, empty slices) while a command runs:
    the list it yields holds their unique messages, printed only if the command succeeds;
    other warnings are shown as usual."""
    held: list[str] = []
    with warnings.catch_warnings():
        shown = warnings.showwarning

        def hold(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, RuntimeWarning):
                text = str(message).strip().splitlines()[0] if str(message).strip() else category.__name__
                if text not in held:
                    held.append(text)
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = hold
        yield held


def _mapped(func: Callable, args: tuple, kwargs: dict) -> Any:
    """func(*args, **kwargs) with bad input mapped to `fail` (the rule of `user_errors`)."""
    try:
        return func(*args, **kwargs)
    except InputError as exc:
        fail(str(exc) or type(exc).__name__)
    except EOFError as exc:  # click would report it as an abort (Ctrl-C, exit 130)
        fail(f"unexpected end of input{': ' + str(exc) if str(exc) else ''}")
    except OSError as exc:
        message = path_error_message(exc)
        if message is None:
            raise
        fail(message)


def input_file(path: str | Path, what: str = "file") -> Path:
    """The user's input file `path`, opened once to check it: InputError (one line) when it is
    missing, a folder or unreadable, so the stage that reads it never meets those as OSError."""
    p = Path(path)
    try:
        with open(p, "rb"):
            pass
    except FileNotFoundError:
        raise InputError(f"{what} {p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{what} {p} is a folder, not a file") from None
    except NotADirectoryError:
        raise InputError(f"{what} {p}: a part of the path is not a folder") from None
    except PermissionError:
        raise InputError(f"{what} {p}: permission denied") from None
    return p


def npz_input(path: str | Path, what: str = "file") -> Path:
    """`input_file` for an .npz, and its arrays' size once decompressed (read from the zip
    directory, nothing decompressed) within the limit npz_bytes: a small compressed file
    cannot expand into gigabytes. InputError (one line) otherwise; a file that is not a zip is
    left to the reader, which names the problem."""
    import zipfile

    p = input_file(path, what)
    try:
        with zipfile.ZipFile(p) as z:
            total = sum(i.file_size for i in z.infolist())
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return p
    limits.check("npz_bytes", total, f"{what} {p}: decompressed bytes")
    return p


class _Progress(Progress):
    """A progress bar that leaves nothing on screen when its block ends in an error, so the
    error line is the only line (a bar kept at the end of a run that succeeded stays)."""

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.live.transient = True
        return super().__exit__(exc_type, exc, tb)


def progress(transient: bool = True) -> Progress:
    """A rich progress bar on stderr (stdout stays clean for --json); erased if its block
    ends in an error."""
    return _Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=stderr,
        transient=transient,
    )


def count_option(default: int, *param_decls: str, limit: str, min: int = 1, help: str = "") -> Any:
    """A typer option for a count or size (scenarios, grid cells per axis, population) that is
    at least `min` and at most the uav.limits limit `limit`; a value outside is a usage error
    (one line, exit 2) before the command starts. The limit is read when the option is parsed,
    so `edgeflight --limit NAME=N` raises it.

        scenarios: int = count_option(100, "--scenarios", limit="scenarios", help="Scenarios.")
    """

    def check(value):
        if value is not None and value > limits.limit(limit):
            raise typer.BadParameter(f"{value:,} exceeds the limit {limit} = {limits.limit(limit):,} "
                                     f"(raise it with --limit {limit}=N; see docs/limits.md)")
        return value

    bound = limits.DEFAULTS[limit][0]
    return typer.Option(default, *param_decls, min=min, callback=check,
                        help=f"{help} [at most {bound:,}: limit {limit}]".strip())


def _check_name(path: Path, what: str) -> None:
    for part in path.parts:
        if len(os.fsencode(part)) > NAME_MAX:
            raise InputError(f"{what} {str(path)[:80]}...: a name in the path is longer than {NAME_MAX} bytes")


def _writable_folder(folder: Path, what: str, path: Path) -> None:
    """The folder `folder` (or, when it does not exist yet, its nearest existing ancestor, in
    which it will be created) is a folder this process can write in."""
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{what} {path}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"{what} {path}: folder {probe} is not writable")


def output_path(path: str | Path, what: str = "--out", suffixes: tuple[str, ...] | None = None) -> Path:
    """Check an output file path before anything is computed or written: InputError (one line)
    when the name is too long, the suffix is not one of `suffixes` (lower case, with the dot),
    the path is a folder, a part of it is a file, or its folder is not writable."""
    p = Path(path)
    _check_name(p, what)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise InputError(f"{what} {p} must end in {suffixes[0]}" if len(suffixes) == 1 else
                         f"{what} {p}: {p.suffix or 'no suffix'} is not a format it writes ({', '.join(suffixes)})")
    if p.is_dir():
        raise InputError(f"{what} {p} is a folder, not a file")
    _writable_folder(p.parent, what, p)
    return p


def output_dir(path: str | Path, what: str = "--out") -> Path:
    """Check an output folder before anything is written: InputError (one line) when the name
    is too long, it exists as a file, a part of it is a file, or it cannot be created/written."""
    p = Path(path)
    _check_name(p, what)
    if p.exists() and not p.is_dir():
        raise InputError(f"{what} {p} exists and is not a folder")
    _writable_folder(p, what, p)
    return p
