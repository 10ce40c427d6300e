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


def _textbook_thin(mask: np.ndarray) -> np.ndarray:
    """Zhang-Suen as usually written: both sub-iterations over the whole image until an iteration deletes nothing."""
    img = np.pad(np.asarray(mask, dtype=np.uint8), 1)
    changed = True
    while changed:
        changed = False
        for step in (0, 1):
            p = [img[:-2, 1:-1], img[:-2, 2:], img[1:-1, 2:], img[2:, 2:],
                 img[2:, 1:-1], img[2:, :-2], img[1:-1, :-2], img[:-2, :-2]]  # p2..p9
            b = sum(q.astype(int) for q in p)
            a = sum(((p[i] == 0) & (p[(i + 1) % 8] == 1)).astype(int) for i in range(8))
            p2, p4, p6, p8 = p[0], p[2], p[4], p[6]
            cond = ((p2 * p4 * p6 == 0) & (p4 * p6 * p8 == 0)) if step == 0 else \
                ((p2 * p4 * p8 == 0) & (p2 * p6 * p8 == 0))
            kill = (img[1:-1, 1:-1] == 1) & (b >= 2) & (b <= 6) & (a == 1) & cond
            if kill.any():
                img[1:-1, 1:-1][kill] = 0
                changed = True
    return img[1:-1, 1:-1].astype(bool)


def test_thin_is_textbook_zhang_suen():
    """The bit-parallel thinning gives the textbook skeleton exactly, on composed validation-writer
    words at the 2x resolution normalize_ink thins them, thick pens, noise and images taller than 64 px."""
    rng = np.random.default_rng(7)
    masks = [rng.random((40, 70)) > q for q in (0.2, 0.5, 0.8)]
    masks += [rng.random((90, 23)) > 0.3, rng.random((2, 50)) > 0.2]
    masks += [np.ones((12, 9), bool), np.zeros((6, 5), bool), np.ones((1, 9), bool), np.ones((9, 1), bool)]
    for src in ("omniglot_latin", "emnist_sample"):
        pool = letters.split_files(src, "val")
        for word in ("minimum", "together", "wax"):
            img, _, _ = letters.compose_word(word, pool, rng)
            thick = pens.random_pen(img, rng, width=5.0, geometric=False)
            for ink in (img, thick):
                big = pens._resize(ink, 2 * ink.shape[0], 2 * ink.shape[1])
                masks.append(big > 0.35 * big.max())
    for m in masks:
        assert np.array_equal(pens.thin(m), _textbook_thin(m))


def test_restroke_of_a_constant_pen_equals_the_distance_transform():
    from scipy import ndimage

    rng = np.random.default_rng(3)
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(3, 70, 2))
        skel = rng.random((h, w)) < rng.uniform(0.002, 0.3)
        skel[int(rng.integers(h)), int(rng.integers(w))] = True
        d = ndimage.distance_transform_edt(~skel)
        for radius in (0.3, 1.2, pens.CANONICAL_PEN, 2.5, 3.7, 4.0, 6.0):  # 6.0: past the disc, the transform itself
            want = np.clip(radius + 0.5 - d, 0.0, 1.0).astype(np.float32)
            assert np.array_equal(pens.restroke(skel, radius), want)
