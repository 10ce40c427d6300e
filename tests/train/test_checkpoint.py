import pytest
import torch

from train.checkpoint import load_checkpoint, save_checkpoint
from uav.errors import InputError


def test_round_trip_loads_with_weights_only(tmp_path):
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4))
    path = save_checkpoint(tmp_path / "m.pt", "toy", {"sizes": [3, 4]}, net.state_dict(), {"steps": 7})
    raw = torch.load(path, weights_only=True)  # the contract: no pickled code
    assert raw["kind"] == "toy"
    data = load_checkpoint(path, kind="toy")
    assert data["config"] == {"sizes": [3, 4]} and data["meta"]["steps"] == 7
    for k, v in net.state_dict().items():
        assert torch.equal(data["state_dict"][k], v)


def test_rejects_wrong_kind_corrupt_and_nan(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", "toy", {}, {"w": torch.zeros(2)})
    with pytest.raises(InputError, match="expected 'other'"):
        load_checkpoint(path, kind="other")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    nan = save_checkpoint(tmp_path / "nan.pt", "toy", {}, {"w": torch.tensor([float("nan")])})
    with pytest.raises(InputError, match="NaN"):
        load_checkpoint(nan)
    with pytest.raises(ValueError, match="JSON-able"):
        save_checkpoint(tmp_path / "x.pt", "toy", {"f": object()}, {})
    with pytest.raises(InputError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
