"""hwr as its own distribution: the wheel holds the model and the dictionary and nothing of edgeflight."""

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import hwr
from hwr.data import default_words_path, load_words
from hwr.model import default_model_path

HWR_DIR = Path(hwr.__file__).resolve().parent
EDGEFLIGHT_PACKAGES = ("uav", "train", "export", "hdl", "firmware_sim", "edgeflight_cli", "artifacts")


def build_wheel(tmp_path: Path) -> Path:
    """pip wheel of a copy of the hwr folder (so that the build leaves nothing in the checkout)."""
    src = tmp_path / "src" / "hwr"
    shutil.copytree(HWR_DIR, src, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info", "dist"))
    out = tmp_path / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                    str(src), "-w", str(out)], check=True, capture_output=True, text=True)
    (wheel,) = out.glob("hwr-*.whl")
    return wheel


def test_shipped_files_are_package_data():
    assert default_model_path().is_file() and default_model_path().is_relative_to(HWR_DIR)
    assert default_words_path().is_file() and default_words_path().is_relative_to(HWR_DIR)
    assert len(load_words()) == 58108


def test_wheel_holds_model_and_dictionary_and_no_edgeflight(tmp_path):
    wheel = zipfile.ZipFile(build_wheel(tmp_path))
    names = wheel.namelist()
    assert "hwr/models/hwr_lenet.pt" in names and "hwr/words/corncob_lowercase.txt" in names
    assert "hwr/cli.py" in names and "hwr/rbp.py" in names and "hwr/pyproject.toml" not in names
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"hwr"}, tops
    assert not tops & set(EDGEFLIGHT_PACKAGES)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "hwr = hwr.cli:main" in wheel.read(entry).decode()


@pytest.mark.slow
def test_fresh_venv_recognizes_from_an_empty_folder(tmp_path):
    """Install the wheel into a fresh venv (dependencies from this environment, no downloads) and
    run `hwr recognize` from an empty folder: the shipped model and dictionary are found."""
    wheel = build_wheel(tmp_path)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = Path(subprocess.check_output([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                        text=True).strip())
    # numpy, torch, ... from this environment; a plain path entry runs none of its .pth files, so
    # an editable edgeflight install there stays invisible
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index",
                    str(wheel)], check=True, capture_output=True, text=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    img = np.full((40, 90), 255, np.uint8)
    img[8:32, 10:14] = 0  # a bar and a ring: some word comes out, what matters is that it runs
    img[8:12, 20:40] = 0
    img[28:32, 20:40] = 0
    Image.fromarray(img).save(empty / "word.png")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "EDGEFLIGHT_DATA")}
    res = subprocess.run([str(venv / "bin" / "hwr"), "recognize", "word.png", "--json"], cwd=empty,
                         capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr
    assert '"candidates"' in res.stdout
    res = subprocess.run([str(py), "-c", "import uav"], cwd=empty, capture_output=True, text=True, env=env)
    assert res.returncode != 0  # nothing of edgeflight came with it
