"""LeNet structure and the checkpoint contract (weights_only=True loadable)."""

import numpy as np
import pytest
import torch

from hwr.model import LeNet, Recognizer, default_model_path, load_checkpoint, save_checkpoint
from hwr.train import confusion_matrix, topi_per_class


def test_caffe_lenet_structure():
    m = LeNet()
    shapes = [tuple(p.shape) for p in m.parameters()]
    assert shapes == [(20, 1, 5, 5), (20,), (50, 20, 5, 5), (50,), (500, 800), (500,), (26, 500), (26,)]
    assert m(torch.zeros(3, 1, 28, 28)).shape == (3, 26)


def test_checkpoint_roundtrip(tmp_path):
    torch.manual_seed(0)
    rec = Recognizer(LeNet(), np.full((26, 26), 1 / 26), 21.5, {"note": "x", "acc": [0.5, 0.7]})
    path = tmp_path / "m.pt"
    save_checkpoint(path, rec)
    blob = torch.load(path, weights_only=True)  # plain data only
    assert blob["format"] == "hwr-lenet/1" and blob["config"]["ip1"] == 500
    back = load_checkpoint(path)
    x = np.random.default_rng(0).random((4, 28, 28)).astype(np.float32)
    assert np.allclose(back.probabilities(x), rec.probabilities(x))
    assert back.char_width_px == 21.5 and back.meta["acc"] == [0.5, 0.7]


def test_bad_checkpoints(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_checkpoint(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        load_checkpoint(bad)
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="hwr-lenet"):
        load_checkpoint(tmp_path / "other.pt")


def test_probabilities_shape_check():
    rec = Recognizer(LeNet(), np.eye(26), 20.0, {})
    with pytest.raises(ValueError):
        rec.probabilities(np.zeros((2, 20, 20)))


def test_confusion_and_topi_statistics():
    probs = np.array([[0.7, 0.2, 0.1] + [0] * 23, [0.1, 0.6, 0.3] + [0] * 23, [0.5, 0.4, 0.1] + [0] * 23])
    labels = np.array([0, 1, 1])
    c = confusion_matrix(probs, labels, smoothing=0.0)
    assert np.allclose(c.sum(axis=0)[:2], 1) and np.isclose(c[0, 1], 0.3) and np.isclose(c[1, 1], 0.5)
    t = topi_per_class(probs, labels, 3)
    assert np.allclose(t[0], [1, 1, 1]) and np.allclose(t[1], [0.5, 1, 1])


def test_shipped_model_meets_its_recorded_accuracy():
    from hwr import trainset

    rec = load_checkpoint(default_model_path())
    assert rec.meta["normalized_ink"] is True
    # the recorded test accuracy on the held-out omniglot_latin writers (17-20) is what the model gives
    pool = trainset.letter_pool("test", ("omniglot_latin",))
    x = np.stack([trainset.glyph(img, None) for img, _, _ in pool])
    y = np.array([k for _, k, _ in pool])
    top1 = float((rec.probabilities(x).argmax(1) == y).mean())
    assert top1 == pytest.approx(rec.meta["test_top1_by_source"]["omniglot_latin"], abs=1e-9)
    assert top1 > 0.6
    assert len(rec.meta["test_topi_per_class"]) == 26
    assert 15 < rec.char_width_px < 30 and rec.confusion.shape == (26, 26)
    assert default_model_path().stat().st_size < 3_000_000


def test_probabilities_equal_the_plain_module():
    """The inference path (channels-last, max-pools as maxima of strided views, inference mode) gives
    what the LeNet module's own forward gives, on glyphs of validation-writer words' spans."""
    from hwr import letters
    from hwr.data import normalize_spans

    rec = load_checkpoint(default_model_path())
    rng = np.random.default_rng(3)
    img, boxes, _ = letters.compose_word("together", letters.split_files("omniglot_latin", "val"), rng)
    x0 = np.array([a for a, _ in boxes] + [boxes[0][0]])
    x1 = np.array([b + 1 for _, b in boxes] + [boxes[2][1] + 1])  # the letters and a three-letter span
    glyphs, _ = normalize_spans(img, x0, x1)
    glyphs = np.concatenate([glyphs, rng.random((5, 28, 28), dtype=np.float32)])
    got = rec.probabilities(glyphs)
    plain = LeNet(rec.model.config)
    plain.load_state_dict(rec.model.state_dict())
    with torch.no_grad():
        want = torch.softmax(plain.eval()(torch.from_numpy(glyphs)[:, None]).double(), dim=1).numpy()
    assert got.shape == (len(glyphs), 26)
    assert np.allclose(got, want, rtol=0, atol=1e-6)
    assert (got.argmax(axis=1) == want.argmax(axis=1)).all()
