"""The lattice diagnosis's letter columns: each letter's own ink, sheared as recognition deslants the word."""

import numpy as np

from hwr import pens
from hwr.evaluate import deslanted_layers
from hwr.segment import deslant_for_segmentation


def slanted_word():
    img = np.zeros((28, 40), np.float32)
    layers = []
    for x0 in (4, 14):  # two slanted bars, apart but overlapping in x (the word is their sum)
        layer = np.zeros_like(img)
        for y in range(2, 26):
            x = x0 + int(round(0.4 * (14 - y)))
            layer[y, x + 4: x + 7] = 1.0
        layers.append(layer)
        img += layer
    return img, layers


def test_deslanted_layers_add_up_to_the_deslanted_word():
    img, layers = slanted_word()
    s = pens.estimate_slant(img)
    assert abs(s) >= pens.MIN_SLANT and deslant_for_segmentation(img)[1] == s  # deslanted at recognition
    parts = deslanted_layers(img, layers)
    ref = pens.shear(img, -s)
    assert len(parts) == 2 and all(p.shape == ref.shape for p in parts)
    np.testing.assert_allclose(parts[0] + parts[1], ref, atol=2e-3)
    # each part stays on its own side: the first letter's ink ends before the second's begins
    cols = [np.flatnonzero(p.max(axis=0) > 0.05) for p in parts]
    assert cols[0][-1] < cols[1][0]


def test_unslanted_or_not_deslanted_layers_are_unchanged():
    img, layers = slanted_word()
    assert deslanted_layers(img, layers, deslant=False) is layers
    upright = np.zeros((28, 20), np.float32)
    upright[2:26, 5:8] = 1.0
    assert abs(pens.estimate_slant(upright)) < pens.MIN_SLANT
    assert deslanted_layers(upright, [upright])[0] is upright
