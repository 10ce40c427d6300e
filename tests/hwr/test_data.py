"""Character data: rendering, normalization, writer split, augmentation, fonts."""

import numpy as np
import pytest

from hwr import ALPHABET
from hwr import data as hd


def test_split_sizes_are_32_10_13_and_disjoint():
    tr, va, te = (set(hd.split_indices(s)) for s in ("train", "val", "test"))
    assert (len(tr), len(va), len(te)) == (32, 10, 13)
    assert not (tr & va or tr & te or va & te)
    assert tr | va | te == set(range(55))
    with pytest.raises(ValueError):
        hd.split_indices("holdout")


def test_dictionary_is_a_to_z_only():
    words = hd.load_words()
    # 58,111 lines: 2 duplicates (brake, drive) and one hyphenated word are dropped
    assert len(words) == 58108
    assert "cross-bun" not in words and words == sorted(set(words))
    assert all(set(w) <= set(ALPHABET) for w in words)


def test_render_height_thickness_and_crop():
    s = hd.load_strokes()
    thin = hd.render_strokes(s["l"][0], 28, hd.StrokeStyle(thickness=1.5))
    thick = hd.render_strokes(s["l"][0], 28, hd.StrokeStyle(thickness=4.0))
    assert thin.shape[0] == 28 and thick.shape[0] == 28
    assert thin.dtype == np.float32 and 0.0 <= thin.min() and thin.max() <= 1.0
    assert thick.sum() > 1.5 * thin.sum()  # thicker pen, more ink
    # cropped: the first and last columns hold ink
    assert thin[:, 0].max() > 0.05 and thin[:, -1].max() > 0.05


def test_max_width_keeps_aspect_and_centres():
    s = hd.load_strokes()
    wide = hd.render_strokes(s["m"][0], 28)
    capped = hd.render_strokes(s["m"][0], 28, max_width=20)
    assert capped.shape[1] <= 21 < wide.shape[1]
    rows = np.flatnonzero(capped.max(axis=1) > 0.05)
    assert rows[0] > 0 and rows[-1] < 27  # drawn smaller, centred vertically


def test_normalize_glyph_box_and_centre_of_mass():
    img = np.zeros((40, 100), np.float32)
    img[10:30, 5:85] = 1.0  # 20 x 80 bar
    g = hd.normalize_glyph(img)
    assert g.shape == (28, 28)
    cols = np.flatnonzero(g.max(axis=0) > 0.5)
    assert cols.size == 20  # longer side scaled to 20 px
    yy, xx = np.mgrid[0:28, 0:28]
    assert abs((g * xx).sum() / g.sum() - 14) < 1.0 and abs((g * yy).sum() / g.sum() - 14) < 1.0
    with pytest.raises(ValueError):
        hd.normalize_glyph(np.zeros((28, 28)))


def test_augmentation_is_seeded_and_changes_the_glyph():
    s = hd.load_strokes()
    src = hd.render_strokes(s["a"][0])
    a = hd.augmented_glyph(src, np.random.default_rng(3))
    b = hd.augmented_glyph(src, np.random.default_rng(3))
    c = hd.augmented_glyph(src, np.random.default_rng(4))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.shape == (28, 28)


def test_fonts_are_optional(monkeypatch, tmp_path):
    monkeypatch.setattr(hd, "FONT_ROOT", tmp_path)
    hd.font_glyphs.cache_clear()
    try:
        assert hd.font_glyphs() == ()
    finally:
        hd.font_glyphs.cache_clear()


def test_font_glyphs_cover_all_letters_when_installed():
    glyphs = hd.font_glyphs()
    if not glyphs:
        pytest.skip("no Debian handwriting fonts installed")
    labels = np.array([k for _, k in glyphs])
    assert len(glyphs) % 26 == 0 and np.all(np.bincount(labels, minlength=26) == len(glyphs) // 26)
    assert all(g.shape[0] == hd.WORD_HEIGHT for g, _ in glyphs)


def test_missing_data_file_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        hd.load_words(str(tmp_path / "nope.txt"))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="JSON"):
        hd.load_strokes(str(bad))


def _spans_check(img: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> None:
    glyphs, kept = hd.normalize_spans(img, x0, x1)
    assert glyphs.shape == (int(kept.sum()), 28, 28) and glyphs.dtype == np.float32
    want_kept = []
    want = []
    for a, b in zip(x0, x1):
        try:
            want.append(hd.normalize_glyph(img[:, a:b]))
            want_kept.append(True)
        except ValueError:
            want_kept.append(False)
    assert kept.tolist() == want_kept
    if want:  # the same glyphs, to float32 rounding of the resampling passes
        assert np.abs(glyphs - np.stack(want)).max() <= 1e-6


def test_normalize_spans_gives_normalize_glyph_of_every_range():
    rng = np.random.default_rng(3)
    for width in (5, 37, 120):
        img = np.zeros((28, width), np.float32)
        for _ in range(width // 4 + 1):  # random strokes and dots, some anti-aliased
            y, x = rng.integers(0, 28), rng.integers(0, width)
            img[y: y + rng.integers(1, 12), x: x + rng.integers(1, 4)] = rng.choice([1.0, 0.5, 0.07])
        x0 = rng.integers(0, width, 300)
        x1 = x0 + rng.integers(0, 40, 300)  # empty, blank, one-column and wider-than-image ranges
        _spans_check(img, x0, np.minimum(x1, width))
    # symmetric crops put the centre of mass exactly on a rounding tie: placed as normalize_glyph does
    img = np.zeros((28, 12), np.float32)
    img[3:9, 2] = 1.0
    img[4:24, 5:7] = 1.0
    _spans_check(img, np.array([0, 2, 5, 0]), np.array([3, 3, 7, 12]))


def test_normalize_spans_on_word_lattice_spans():
    from hwr import synth
    from hwr.segment import build_lattice

    rng = np.random.default_rng(0)
    for word in ("minimum", "jazz", "bookkeeper"):
        img = synth.synth_word(word, rng, "val").image.astype(np.float32)
        lat = build_lattice(img, 14.0)
        obs = lat.observations()
        _spans_check(img, np.array([o.x0 for o in obs]), np.array([o.x1 for o in obs]))
