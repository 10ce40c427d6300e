"""Segmentation: Algorithm 1 cut points on constructed images, sliding window."""

import numpy as np
import pytest

from hwr.segment import crop_glyphs, local_peak_cuts, observations, stroke_width


def bars(spec, height=28):
    """Image of vertical ink bars: spec = [(x0, x1, rows) ...] with rows = (r0, r1)."""
    width = max(b for _, b, _ in spec) + 3
    img = np.zeros((height, width), np.float32)
    for a, b, (r0, r1) in spec:
        img[r0:r1, a:b] = 1.0
    return img


def test_blank_columns_separate_segments():
    img = bars([(2, 10, (0, 28)), (13, 20, (0, 28)), (24, 30, (4, 20))])
    assert local_peak_cuts(img, blank_threshold=0.5) == [(2, 10), (13, 20), (24, 30)]


def test_valley_cut_between_touching_blocks():
    # two tall blocks joined by a 4-px-thick bridge: the bridge columns are a deep valley
    img = bars([(2, 12, (0, 28)), (12, 18, (12, 16)), (18, 28, (0, 28))])
    cuts = local_peak_cuts(img, blank_threshold=0.5)
    assert len(cuts) == 2
    assert 12 <= cuts[0][1] <= 18 and cuts[0][0] == 2 and cuts[1][1] == 28


def test_shallow_valley_is_not_cut():
    # Delta = 28 - 4 over the blob; the valley (20) is only 4 below its lower neighbour
    # peak (24): less than 0.6 Delta, so no cut
    img = bars([(2, 10, (0, 28)), (10, 14, (0, 20)), (14, 22, (0, 24)), (22, 30, (0, 4))])
    assert local_peak_cuts(img, blank_threshold=0.5) == [(2, 30)]


def test_default_threshold_treats_single_stroke_bridges_as_gaps():
    # three "l" strokes (2-px pen) joined by one 2-px stroke at mid height
    img = bars([(2, 4, (0, 28)), (4, 10, (13, 15)), (10, 12, (0, 28)), (12, 18, (13, 15)),
                (18, 20, (0, 28))])
    assert stroke_width(img) == 2
    assert local_peak_cuts(img) == [(2, 4), (10, 12), (18, 20)]
    # with T below the bridges, the 0.6 Delta valley rule still cuts inside each bridge
    cuts = local_peak_cuts(img, blank_threshold=0.5)
    assert len(cuts) == 3 and 4 <= cuts[0][1] <= 10 and 12 <= cuts[1][1] <= 18


def test_box_letter_interior_is_a_valley():
    # an "o"-like box (2-px pen): its interior columns are a deep valley, Algorithm 1 cuts it
    img = bars([(2, 4, (0, 28)), (4, 12, (0, 2)), (4, 12, (26, 28)), (12, 14, (0, 28))])
    assert stroke_width(img) == 2
    assert len(local_peak_cuts(img, blank_threshold=0.5)) == 2


def test_sliding_window_over_wide_segments_only():
    img = bars([(2, 12, (0, 28)), (15, 65, (0, 28))])
    obs = observations(img, char_width_px=20, blank_threshold=0.5)
    segs = [o for o in obs if o.kind == "segment"]
    wins = [o for o in obs if o.kind == "window"]
    assert [(o.x0, o.x1) for o in segs] == [(2, 12)]
    assert len(wins) == 50 - 20 + 1 and all(o.x1 - o.x0 == 20 for o in wins)
    assert [o.x0 for o in wins] == list(range(15, 46))  # 1-px steps
    whole = observations(img, char_width_px=20, segmentation=False)
    assert len(whole) == 63 - 20 + 1 and whole[0].x0 == 2


def test_crops_are_recognizer_inputs():
    img = bars([(2, 12, (0, 28)), (15, 25, (0, 28))])
    glyphs, kept = crop_glyphs(img, observations(img, 20, blank_threshold=0.5))
    assert glyphs.shape == (2, 28, 28) and kept.all()


def test_bad_image_shape():
    with pytest.raises(ValueError):
        local_peak_cuts(np.zeros((2, 3, 4)))


def test_component_cuts_separate_letters_overlapping_in_x():
    from hwr.segment import candidate_cuts, component_cuts

    # two tall strokes apart in 2-D but overlapping in x (columns 10-13): no blank column and,
    # as the profile is flat, no valley; the components still end where the letters do
    img = np.zeros((28, 30), np.float32)
    img[2:14, 2:14] = 1.0  # upper-left letter
    img[14:26, 10:24] = 1.0  # lower-right letter
    img[13, :] = 0.0
    img[14, :] = 0.0
    cuts = component_cuts(img)
    assert {2, 14, 10, 24} <= set(cuts.tolist()) and 12 in cuts  # ends + middle of the overlap
    assert 12 in candidate_cuts(img, char_width_px=60.0, blank_threshold=0.5)
    assert 12 not in candidate_cuts(img, char_width_px=60.0, blank_threshold=0.5, components=False)
    # T_w 40: an evenly spaced cut falls at 13; component cuts within 2 px of it (12, 14) are not added
    assert candidate_cuts(img, char_width_px=40.0, blank_threshold=0.5, components=False).tolist() == [2, 13, 24]
    assert candidate_cuts(img, char_width_px=40.0, blank_threshold=0.5).tolist() == [2, 10, 13, 24]


def test_component_cuts_ignore_short_specks():
    from hwr.segment import component_cuts

    img = np.zeros((28, 30), np.float32)
    img[2:26, 4:8] = 1.0
    img[2:4, 20:22] = 1.0  # a dot: under a quarter of the ink height
    assert component_cuts(img).tolist() == [4, 8]
    assert component_cuts(np.zeros((28, 5), np.float32)).size == 0
