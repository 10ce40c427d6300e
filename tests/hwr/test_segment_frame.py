"""Segmentation of touching letters: the frame recognition cuts in (deslanted or not) and the cut at
the junction of two touching glyphs."""

import numpy as np

from hwr import pens
from hwr.segment import candidate_cuts, column_separation, deslant_for_segmentation, touching_cuts


def ring(h=20, w=12, t=3):
    g = np.zeros((h, w), np.float32)
    g[:t], g[-t:], g[:, :t], g[:, -t:] = 1.0, 1.0, 1.0, 1.0
    return g


def side_by_side(*glyphs, gap=2, h=28, top=4):
    """Upright glyphs set left to right `gap` px apart (negative: overlapping boxes), as hwr compose sets letters."""
    width = sum(g.shape[1] for g in glyphs) + gap * (len(glyphs) - 1) + 8
    img = np.zeros((h, width), np.float32)
    x = 4
    for g in glyphs:
        np.maximum(img[top: top + g.shape[0], x: x + g.shape[1]], g, out=img[top: top + g.shape[0], x: x + g.shape[1]])
        x += g.shape[1] + gap
    return img


def test_upright_letters_side_by_side_are_not_sheared_into_each_other(monkeypatch):
    img = side_by_side(ring(), ring(), ring())
    monkeypatch.setattr(pens, "estimate_slant", lambda _: 0.4)  # a slant estimate the letters do not have
    assert column_separation(pens.shear(img, -0.4)) > column_separation(img)  # sheared, the rings overlap in x
    out, s = deslant_for_segmentation(img)
    assert s == 0.0 and out.shape == img.shape and np.array_equal(out, img)


def test_slanted_letters_are_deslanted_when_that_separates_them():
    upright = side_by_side(ring(), ring(), ring(), gap=3)
    slanted = pens.shear(upright, 0.4)  # a slanted writer: the letters meet along slanted lines
    assert column_separation(slanted)[0] > 0  # overlapping in x: no vertical cut separates them
    out, s = deslant_for_segmentation(slanted)
    assert abs(s - 0.4) <= 0.15  # estimate_slant's grid step is 0.1
    assert column_separation(out) < column_separation(slanted) and column_separation(out)[0] == 0


def test_touching_glyphs_get_a_cut_at_their_junction():
    # two rings joined by a 2-px-thick bridge at mid height, no blank column between them
    a, b = ring(), ring()
    img = side_by_side(a, b, gap=4)
    img[13:15, 16:20] = 1.0  # the bridge: columns 16..19, between the rings' edges 16 and 20
    assert np.all(img[4:24, 4:32].sum(axis=0) > 0)
    cuts = candidate_cuts(img, char_width_px=14.0)
    assert np.min(np.abs(cuts - 18)) <= 2  # a cut inside the bridge, near the junction's middle
    assert cuts[0] == 4 and cuts[-1] == 32


def test_touching_overlapping_glyphs_get_a_cut_near_their_junction():
    # two rings whose boxes overlap by 2 px and whose strokes merge there: one ink component, no gap
    img = side_by_side(ring(), ring(), gap=-2)
    assert np.all(img[:, 4:26].sum(axis=0) >= 6)  # every column holds two strokes or more: no valley to speak of
    cuts = candidate_cuts(img, char_width_px=14.0)
    assert np.min(np.abs(cuts - 15)) <= 2  # the merged edges are columns 14 and 15


def test_contour_cuts_split_a_wide_component_at_its_dip_and_leave_single_letters_alone():
    img = side_by_side(ring(), ring(), gap=4)
    img[20:24, 16:20] = 1.0  # joined along the bottom: one ink component 28 px wide (> 1.5 T_w)
    cuts = touching_cuts(img, char_width_px=14.0)
    assert cuts.size >= 1 and np.all((cuts >= 15) & (cuts <= 20))  # where the upper contour dips to the join
    assert set(cuts.tolist()) & set(candidate_cuts(img, char_width_px=14.0).tolist())  # among the candidates
    m_like = side_by_side(ring(h=20, w=18))
    m_like[4:10, 10:12] = 0.0  # a notch in the top bar: a dip inside one letter
    assert touching_cuts(m_like, char_width_px=14.0).size == 0  # 18 px: one letter (< 1.5 T_w), no cut
