"""Bad input to the `hwr` command: one line `error: ...` on stderr, exit status 2, no traceback.

Regression tests for usage errors (typer's multi-line usage box before), a PNG declaring
20000 x 20000 px in a few bytes (a DecompressionBombError traceback before) and checkpoints
with missing or absurd fields (KeyError / ZeroDivisionError before).
"""

import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
import torch
from PIL import Image

from hwr.cli import app
from hwr.model import LeNet, Recognizer, load_checkpoint, save_checkpoint


def hwr(capsys, *args):
    """Run the `hwr` entry point in-process as the installed script does: (exit status, stdout, stderr)."""
    with pytest.raises(SystemExit) as exc:
        app(list(args), prog_name="hwr")
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def assert_one_line(code, err, needle=""):
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], err
    assert "Traceback" not in err and "╭" not in err


@pytest.mark.parametrize("args, needle", [
    ((), "Missing command"),
    (("bogus",), "No such command"),
    (("recognize",), "Missing argument"),
    (("recognize", "--top", "x", "a.png"), "--top"),
    (("eval", "--no-such-option"), "No such option"),
    (("compose", "letters", "--words", "1e11"), "--words"),
])
def test_usage_errors_are_one_line(capsys, args, needle):
    assert_one_line(*hwr(capsys, *args)[::2], needle)


def test_help_still_exits_0(capsys):
    code, out, err = hwr(capsys, "recognize", "--help")
    assert code == 0 and "recognize" in out


def test_usage_error_through_the_console_script():
    res = subprocess.run([sys.executable, "-c", "from hwr.cli import main; main()", "recognize", "--top", "x",
                          "a.png"], capture_output=True, text=True)
    assert_one_line(res.returncode, res.stderr, "--top")
    assert res.stdout == ""


def _png_declaring(width, height):
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b"")


def test_png_declaring_20000_square_is_refused(capsys, tmp_path):
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_png_declaring(20000, 20000))
    assert bomb.stat().st_size < 100
    assert_one_line(*hwr(capsys, "recognize", str(bomb))[::2], "too large")


def _checkpoint(tmp_path, name="m.pt", **changes):
    torch.manual_seed(0)
    path = tmp_path / name
    save_checkpoint(path, Recognizer(LeNet(), np.full((26, 26), 1 / 26), 21.5, {}))
    blob = torch.load(path, weights_only=True)
    for k, v in changes.items():
        if v is None:
            del blob[k]
        else:
            blob[k] = v
    torch.save(blob, path)
    return path


@pytest.mark.parametrize("changes, needle", [
    ({"char_width_px": None}, "lacks char_width_px"),
    ({"confusion": None, "meta": None}, "lacks confusion, meta"),
    ({"char_width_px": 0.0}, "char_width_px"),
    ({"char_width_px": float("nan")}, "char_width_px"),
    ({"confusion": torch.zeros(26, 26, dtype=torch.float64)}, "confusion"),
    ({"confusion": torch.ones(3, 3)}, "confusion"),
    ({"config": {"conv1": 10**9, "conv2": 50, "ip1": 500, "n_classes": 26}}, "out of range"),
    ({"config": {"conv1": 20, "conv2": 50, "ip1": 500, "n_classes": 10}}, "out of range"),
    ({"config": "lenet"}, "config"),
    ({"state_dict": {}}, "LeNet"),
    ({"meta": {"letter_stats": {"width_mean": [0.0] * 26}}}, "letter_stats"),
])
def test_malformed_checkpoints_are_bad_input(capsys, tmp_path, changes, needle):
    path = _checkpoint(tmp_path, **changes)
    with pytest.raises(ValueError, match=needle):
        load_checkpoint(path)
    word = tmp_path / "w.png"
    img = np.full((28, 40), 255, np.uint8)
    img[4:24, 10:14] = 0
    Image.fromarray(img).save(word)
    assert_one_line(*hwr(capsys, "recognize", str(word), "--model", str(path))[::2], "model file")


def test_non_finite_weights_are_refused(tmp_path):
    torch.manual_seed(0)
    model = LeNet()
    with torch.no_grad():
        model.features[0].weight[0, 0, 0, 0] = float("nan")
    save_checkpoint(tmp_path / "nan.pt", Recognizer(model, np.full((26, 26), 1 / 26), 21.5, {}))
    with pytest.raises(ValueError, match="non-finite"):
        load_checkpoint(tmp_path / "nan.pt")


def test_a_changed_weight_is_caught_by_the_digest(tmp_path):
    path = _checkpoint(tmp_path)
    blob = torch.load(path, weights_only=True)
    blob["state_dict"]["classifier.1.weight"][3, 7] = 60.5  # what a flipped byte in the zip can do
    torch.save(blob, path)
    with pytest.raises(ValueError, match="digest"):
        load_checkpoint(path)


def test_a_flipped_byte_in_the_file_is_refused(capsys, tmp_path):
    from hwr.model import default_model_path

    data = bytearray(default_model_path().read_bytes())
    data[len(data) // 2] ^= 0x40  # inside the largest tensor's record; torch's reader does not check CRCs
    (tmp_path / "flip.pt").write_bytes(bytes(data))
    with pytest.raises(ValueError, match="corrupt|not a readable"):
        load_checkpoint(tmp_path / "flip.pt")


def test_checkpoint_without_digest_needs_the_flag(capsys, tmp_path):
    path = _checkpoint(tmp_path, digest=None)
    with pytest.raises(ValueError, match="allow-unverified"):
        load_checkpoint(path)
    rec = load_checkpoint(path, allow_unverified=True)
    assert rec.char_width_px == 21.5
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: ")


@pytest.mark.parametrize("args", [
    ("synth", "--words", "100000000000"),
    ("synth", "--words", "50000", "--images-per-word", "3"),
    ("compose", ".", "--words", "200000"),
    ("eval", "--words", "100001"),
    ("train", "--epochs", "100000"),
])
def test_huge_counts_are_refused_before_any_work(capsys, tmp_path, args):
    args = tuple(str(tmp_path / "out") if a == "." else a for a in args)
    extra = ("--out", str(tmp_path / "words")) if args[0] in ("synth", "compose") else ()
    code, _, err = hwr(capsys, *args, *extra)
    assert_one_line(code, err, "at most" if args[0] != "train" else "--epochs")
    assert not (tmp_path / "words").exists()


@pytest.mark.parametrize("cmd", ["synth", "compose", "train"])
def test_unwritable_out_paths_are_refused_before_any_work(capsys, tmp_path, cmd):
    (tmp_path / "afile").write_text("x")
    args = {"synth": ("synth", "--words", "1"), "compose": ("compose", str(tmp_path), "--words", "1"),
            "train": ("train", "--epochs", "1")}[cmd]
    for out, needle in ((tmp_path / "afile" / "sub", "under a file"), (tmp_path / ("a" * 300), "too long")):
        code, _, err = hwr(capsys, *args, "--out", str(out))
        assert_one_line(code, err, needle)
    assert (tmp_path / "afile").read_text() == "x"
