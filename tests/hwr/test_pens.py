"""Pens: thinning, re-stroking, slant, and the normalization that makes every pen look alike."""

import numpy as np

from hwr import letters, pens


def test_thin_gives_a_one_pixel_line():
    bar = np.zeros((30, 40), bool)
    bar[10:17, 5:35] = True  # a 7-px-thick horizontal bar
    skel = pens.thin(bar)
    cols = skel[:, 10:30].sum(axis=0)
    assert skel.sum() > 0 and np.all(cols == 1)


def test_normalize_ink_makes_thin_and_thick_pens_alike():
    skel = np.zeros((56, 60), bool)
    yy = np.arange(8, 48)
    skel[yy, 20 + yy // 4] = True  # a stroke
    skel[28, 10:50] = True  # and a crossbar
    thin_pen = np.asarray(pens._resize(pens.restroke(skel, 0.6), 28, 30))
    thick_pen = np.asarray(pens._resize(pens.restroke(skel, 5.0), 28, 30))
    a = pens.normalize_ink(thin_pen / thin_pen.max(), deslant=False) > 0.5
    b = pens.normalize_ink(thick_pen, deslant=False) > 0.5
    before = ((thin_pen > 0.3) & (thick_pen > 0.3)).sum() / ((thin_pen > 0.3) | (thick_pen > 0.3)).sum()
    after = (a & b).sum() / (a | b).sum()
    assert after > 0.5 and after > before


def test_estimate_slant_recovers_a_shear():
    img = np.zeros((28, 40), np.float32)
    img[2:26, 10:13] = 1.0
    img[2:26, 25:28] = 1.0
    leaning = pens.shear(img, 0.3)  # top to the right
    assert abs(pens.estimate_slant(leaning) - 0.3) <= 0.1
    assert abs(pens.estimate_slant(img)) <= 0.05
    upright = pens.normalize_ink(leaning)
    assert abs(pens.estimate_slant(upright)) <= 0.1


def test_random_pen_output():
    rng = np.random.default_rng(0)
    img = np.zeros((105, 105), np.float32)
    img[20:90, 50:54] = 1.0
    img[20:24, 30:80] = 1.0
    for _ in range(5):
        out = pens.random_pen(img, rng)
        assert out.shape[0] == 28 and out.min() >= 0 and out.max() <= 1 and out.max() > 0.2


def test_writer_splits_are_disjoint():
    assert not set(letters.OMNIGLOT_SPLITS["train"]) & set(letters.OMNIGLOT_SPLITS["test"])
    assert not set(letters.OMNIGLOT_SPLITS["val"]) & set(letters.OMNIGLOT_SPLITS["test"])
    assert set().union(*map(set, letters.OMNIGLOT_SPLITS.values())) == set(range(1, 21))
    assert letters.parse_writers("1,3,17-20") == {1, 3, 17, 18, 19, 20}
    tr = letters.split_files("emnist_sample", "train")
    te = letters.split_files("emnist_sample", "test")
    for c in te:
        assert not set(tr.get(c, [])) & set(te[c])
    om = letters.split_files("omniglot_latin", "test")
    assert all(int(p.stem) in range(17, 21) for ps in om.values() for p in ps)
