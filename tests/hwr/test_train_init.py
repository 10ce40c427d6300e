"""hwr.train: fine-tuning from a checkpoint (TrainConfig.init_model)."""

import pytest
import torch

from hwr.model import default_model_path, load_checkpoint
from hwr.train import TrainConfig, train_recognizer


@pytest.mark.slow
def test_init_model_starts_from_the_checkpoints_weights():
    """With a zero learning rate nothing moves: the trained weights are the checkpoint's."""
    ref = load_checkpoint(default_model_path()).model.state_dict()
    cfg = TrainConfig(init_model=str(default_model_path()), epochs=1, lr=0.0, use_fonts=False, window_strings=1,
                      lattice_words=2, spans_per_word=2, confusion_words=1, real_copies=1)
    rec, report = train_recognizer(cfg, progress=False)
    got = rec.model.state_dict()
    assert set(got) == set(ref)
    assert all(torch.equal(got[k], ref[k]) for k in ref)
    assert report["train_config"]["init_model"] == str(default_model_path())
