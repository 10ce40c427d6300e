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
    Image.new("L", (30000, 40), 255).save(huge)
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


def _word_png(tmp_path, name="w.png", seed=3):
    from hwr.synth import synth_word, to_png_array

    wi = synth_word("garden", np.random.default_rng(seed), "test")
    path = tmp_path / name
    Image.fromarray(to_png_array(wi.image)).save(path)
    return path, wi.image


def test_recognize_any_height_polarity_and_colour(tmp_path):
    """The same word at 28 px dark on white, and 4x larger light on dark in RGB: the same ink reaches
    the recognizer, and both are recognized."""
    from hwr.synth import read_word_image

    path, ink = _word_png(tmp_path)
    big = Image.fromarray((np.clip(ink, 0, 1) * 255).astype(np.uint8)).resize((ink.shape[1] * 4, 112))
    rgb = np.stack([np.asarray(big)] * 3, axis=-1)
    rgb[..., 2] = np.maximum(rgb[..., 2], 40)  # a dark blue board with light ink
    Image.fromarray(rgb, "RGB").save(tmp_path / "big.png")
    res = run("recognize", str(path), str(tmp_path / "big.png"), "--json", "--top", "3")
    assert res.exit_code == 0, res.output
    a, b = json.loads(res.stdout)["results"]
    assert a["candidates"] and b["candidates"]
    ink_a, ink_b = read_word_image(path), read_word_image(tmp_path / "big.png")
    assert ink_a.shape == ink_b.shape and np.abs(ink_a - ink_b).mean() < 0.06
    inverted = (255 - np.asarray(Image.open(path))).astype(np.uint8)  # light on dark, grey
    Image.fromarray(inverted).save(tmp_path / "inv.png")
    assert np.abs(read_word_image(tmp_path / "inv.png") - ink_a).max() < 1e-6


def test_recognize_line_splits_at_word_gaps(tmp_path):
    from hwr.synth import synth_word, to_png_array

    rng = np.random.default_rng(4)
    parts = [synth_word(w, rng, "test").image for w in ("sun", "rain", "moon")]
    gap = np.zeros((28, 20), np.float32)
    line = np.concatenate([parts[0], gap, parts[1], gap, parts[2]], axis=1)
    Image.fromarray(to_png_array(line)).save(tmp_path / "line.png")
    res = run("recognize", str(tmp_path / "line.png"), "--line", "--json")
    assert res.exit_code == 0, res.output
    (r,) = json.loads(res.stdout)["results"]
    assert len(r["words"]) == 3 and all(w["candidates"] for w in r["words"])


def test_recognize_dictionary_override(tmp_path):
    path, _ = _word_png(tmp_path)
    (tmp_path / "words.txt").write_text("garden\ngarlic\nbanana\n")
    res = run("recognize", str(path), "--dictionary", str(tmp_path / "words.txt"), "--json")
    assert res.exit_code == 0, res.output
    words = {c["word"] for c in json.loads(res.stdout)["results"][0]["candidates"]}
    assert words and words <= {"garden", "garlic", "banana"}
    assert_bad_input(run("recognize", str(path), "--dictionary", str(tmp_path / "none.txt")), "not found")
    assert_bad_input(run("recognize", str(path), "--model", str(tmp_path / "none.pt")), "not found")


def _png_header(width, height):
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_more_bad_images(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    assert_bad_input(run("recognize", str(tmp_path / "empty.png")), "unreadable")
    (tmp_path / "zero.png").write_bytes(_png_header(0, 0))
    assert_bad_input(run("recognize", str(tmp_path / "zero.png")), "")
    (tmp_path / "bomb.png").write_bytes(_png_header(100_000, 100_000))  # 10^10 px declared, a few bytes
    assert_bad_input(run("recognize", str(tmp_path / "bomb.png")), "too large")
    Image.new("L", (100_000, 1), 255).save(tmp_path / "thin.png")
    assert_bad_input(run("recognize", str(tmp_path / "thin.png")), "image")
    nan = np.full((28, 60), np.nan, np.float32)
    Image.fromarray(nan, "F").save(tmp_path / "nan.tif")
    assert_bad_input(run("recognize", str(tmp_path / "nan.tif")), "non-finite")
    (tmp_path / "text.png").write_text("not an image at all\n")
    assert_bad_input(run("recognize", str(tmp_path / "text.png")), "unreadable")


def test_compose_writes_words_from_a_letter_folder(tmp_path):
    root = tmp_path / "letters"
    for c in "abdeglnorst":
        (root / c).mkdir(parents=True)
        for n in (1, 2, 3):
            img = np.full((40, 30), 255, np.uint8)
            img[5 + n: 35, 8 + n: 12 + n] = 0  # a bar per letter file, shifted by the writer number
            Image.fromarray(img).save(root / c / f"{n}.png")
    res = run("compose", str(root), "--out", str(tmp_path / "out"), "--words", "4", "--writers", "2-3",
              "--height", "40", "--json")
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(tmp_path / "out" / "labels.csv")))
    assert len(rows) == 4
    for r in rows:
        assert set(r["word"]) <= set("abdeglnorst")
        assert all(f.split("/")[1] in ("2.png", "3.png") for f in r["letters"].split())
        img = np.asarray(Image.open(tmp_path / "out" / r["file"]))
        assert img.shape[0] == 40 and img.min() < 128
    again = run("compose", str(root), "--out", str(tmp_path / "out2"), "--words", "4", "--writers", "2-3",
                "--height", "40")
    assert again.exit_code == 0
    assert open(tmp_path / "out" / "labels.csv").read() == open(tmp_path / "out2" / "labels.csv").read()
    assert_bad_input(run("compose", str(tmp_path / "nowhere")), "not found")
    assert_bad_input(run("compose", str(root), "--writers", "x-y"), "writer")
    assert_bad_input(run("compose", str(root), "--writers", "7-9", "--out", str(tmp_path / "o3")), "match")
