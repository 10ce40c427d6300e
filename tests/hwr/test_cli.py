"""The hwr command line: synth, recognize, eval, and bad input -> one line, exit 2."""

import csv
import json

import numpy as np
from PIL import Image
from typer.testing import CliRunner

from hwr.cli import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, list(args))


def assert_bad_input(res, needle):
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0]
    assert "Traceback" not in res.output


def test_synth_and_recognize(tmp_path):
    res = run("synth", "--words", "2", "--seed", "3", "--out", str(tmp_path), "--json")
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(tmp_path / "labels.csv")))
    assert len(rows) == 2 and all((tmp_path / r["file"]).is_file() for r in rows)
    img = np.asarray(Image.open(tmp_path / rows[0]["file"]))
    assert img.shape[0] == 28 and img.dtype == np.uint8 and img.max() == 255  # white paper
    res = run("recognize", *[str(tmp_path / r["file"]) for r in rows], "--top", "5", "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert len(out["results"]) == 2
    for r in out["results"]:
        scores = [c["score"] for c in r["candidates"]]
        assert 1 <= len(scores) <= 5 and scores == sorted(scores, reverse=True)


def test_synth_is_seeded(tmp_path):
    run("synth", "--words", "2", "--seed", "5", "--out", str(tmp_path / "a"))
    run("synth", "--words", "2", "--seed", "5", "--out", str(tmp_path / "b"))
    a = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert a == sorted(p.name for p in (tmp_path / "b").iterdir())
    for name in a:
        if name.endswith(".png"):
            assert np.array_equal(np.asarray(Image.open(tmp_path / "a" / name)),
                                  np.asarray(Image.open(tmp_path / "b" / name)))


def test_bad_images(tmp_path):
    blank = tmp_path / "blank.png"
    Image.fromarray(np.full((28, 60), 255, np.uint8)).save(blank)
    assert_bad_input(run("recognize", str(blank)), "blank")
    cmyk = tmp_path / "cmyk.jpg"
    Image.new("CMYK", (60, 28)).save(cmyk)
    assert_bad_input(run("recognize", str(cmyk)), "mode")
    huge = tmp_path / "huge.png"
    Image.new("L", (5000, 40), 255).save(huge)
    assert_bad_input(run("recognize", str(huge)), "too large")
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"\x89PNG but not really")
    assert_bad_input(run("recognize", str(junk)), "unreadable")
    assert_bad_input(run("recognize", str(tmp_path / "missing.png")), "not found")


def test_bad_options(tmp_path):
    assert_bad_input(run("eval", "--words", "0"), "positive")
    assert_bad_input(run("synth", "--words", "1", "--split", "nope", "--out", str(tmp_path)), "split")
    res = run("eval", "--no-such-option")
    assert res.exit_code == 2 and "Traceback" not in res.output


def test_only_input_errors_exit_2(tmp_path, monkeypatch):
    import hwr.synth
    from hwr.errors import InputError

    assert issubclass(InputError, ValueError)

    def bug(*args, **kwargs):
        raise ValueError("an internal mistake, not bad input")

    monkeypatch.setattr(hwr.synth, "write_dataset", bug)
    res = run("synth", "--words", "1", "--out", str(tmp_path / "a"))
    assert res.exit_code == 1 and isinstance(res.exception, ValueError)

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "a"))

    monkeypatch.setattr(hwr.synth, "write_dataset", disk_full)
    res = run("synth", "--words", "1", "--out", str(tmp_path / "a"))
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: No space left")


def test_input_checks_raise_hwr_input_error():
    """hwr's own input checks raise hwr.errors.InputError, never a bare ValueError."""
    from pathlib import Path

    import hwr

    for path in sorted(Path(hwr.__file__).parent.glob("*.py")):
        assert "raise ValueError(" not in path.read_text(), path.name
