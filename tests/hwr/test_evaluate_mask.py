"""The validation tools for masked span crops: observations as recognition makes them, and which
neighbours touch."""

import numpy as np

from hwr.evaluate import letter_components, observe_lattice
from hwr.recognize import WordRecognizer
from hwr.synth import synth_word


def test_unmasked_observations_are_the_recognizers():
    wr = WordRecognizer.load()
    img = synth_word("cabin", np.random.default_rng(2), "val").image
    ref = wr.observe_lattice(img)
    got = observe_lattice(wr, img, mask=False)
    assert np.array_equal(got.lattice.cuts, ref.lattice.cuts) and np.array_equal(got.lattice.spans, ref.lattice.spans)
    assert np.allclose(got.probs, ref.probs, atol=1e-9)
    masked = observe_lattice(wr, img, mask=True)
    assert np.array_equal(masked.lattice.cuts, ref.lattice.cuts)
    assert masked.probs.shape == (len(masked.lattice.spans), 26)
    assert np.allclose(masked.probs.sum(axis=1), 1.0)


def test_letter_components_tell_touching_neighbours_from_separate_ones():
    img = np.zeros((28, 30), np.float32)
    a, b, c = (np.zeros_like(img) for _ in range(3))
    a[5:20, 2:4] = 1.0
    b[5:20, 8:10] = 1.0
    b[12:14, 3:10] = 1.0  # b's stroke reaches into a: they touch
    c[5:20, 20:22] = 1.0  # c stands apart
    word = np.maximum(np.maximum(a, b), c)
    comps = letter_components(word, [a, b, c])
    assert comps[0] & comps[1] and not (comps[1] & comps[2]) and all(comps)
