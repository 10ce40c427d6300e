"""Word image synthesis (§2.3.1), reading word pictures, package independence."""

import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from hwr import data as hd
from hwr.synth import GAP_RANGE, ink_image, read_word_image, synth_word, to_png_array


def test_word_geometry_and_writers():
    rng = np.random.default_rng(0)
    wi = synth_word("handwriting", rng, "test")
    assert wi.image.shape[0] == 28 and wi.image.dtype == np.float32
    assert len(wi.boxes) == 11 and wi.boxes[-1][1] <= wi.image.shape[1]
    assert set(wi.writers) <= set(hd.split_indices("test"))
    assert len(set(wi.writers)) >= 8  # letters from different writers (styles)
    gaps = [b[0] - a[1] for a, b in zip(wi.boxes, wi.boxes[1:])]
    assert all(g >= GAP_RANGE[0] for g in gaps) and all(g <= GAP_RANGE[1] for g in gaps)
    assert any(g <= 0 for g in gaps)  # some neighbours touch or overlap


def test_synthesis_is_seeded():
    a = synth_word("word", np.random.default_rng(7))
    b = synth_word("word", np.random.default_rng(7))
    assert np.array_equal(a.image, b.image) and a.writers == b.writers
    with pytest.raises(ValueError):
        synth_word("Word", np.random.default_rng(0))


def test_reading_back_is_polarity_and_size_invariant(tmp_path):
    wi = synth_word("ink", np.random.default_rng(1))
    dark_on_white = tmp_path / "a.png"
    Image.fromarray(to_png_array(wi.image)).save(dark_on_white)
    light_on_dark = tmp_path / "b.png"
    Image.fromarray((wi.image * 255).astype(np.uint8)).resize((wi.image.shape[1] * 2, 56)).save(light_on_dark)
    a, b = read_word_image(dark_on_white), read_word_image(light_on_dark)
    assert a.shape[0] == b.shape[0] == 28
    assert abs(a.shape[1] - b.shape[1]) <= 1
    assert np.abs(a - wi.image).max() < 0.01  # PNG round trip is lossless up to 8 bits
    with pytest.raises(ValueError, match="blank"):
        ink_image(np.ones((28, 50)))


UAV_PACKAGES = ("uav", "train", "export", "hdl", "firmware_sim", "edgeflight_cli")


def test_hwr_imports_no_uav_package():
    code = ("import sys, hwr.cli, hwr.evaluate, hwr.train, hwr.baselines, hwr.errors; "
            f"bad = [m for m in {UAV_PACKAGES!r} if m in sys.modules]; "
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_hwr_sources_name_no_uav_package():
    """Also function-level imports, which a subprocess import alone does not run."""
    import re
    from pathlib import Path

    import hwr

    pattern = re.compile(rf"^\s*(from|import)\s+({'|'.join(UAV_PACKAGES)})\b", re.MULTILINE)
    for path in sorted(Path(hwr.__file__).parent.glob("*.py")):
        assert not pattern.search(path.read_text()), path.name
