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


def _flip_weight_byte(path, tensor: torch.Tensor) -> None:
    """Flip one byte inside the tensor's stored data (torch's zip reader checks no CRC)."""
    data = bytearray(path.read_bytes())
    at = bytes(data).find(tensor.numpy().tobytes())
    assert at > 0, "tensor bytes not found in the archive"
    data[at + 3] ^= 0x42  # the high byte of the first float: a large change of the weight
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("loader", ["train", "export"])
def test_a_flipped_weight_byte_is_refused_by_every_loader(tmp_path, loader):
    from export.checkpoint import load_checkpoint_file

    w = torch.linspace(-0.5, 0.5, 64)
    path = save_checkpoint(tmp_path / "c.pt", "planner_dqn", {"layers": []}, {"w": w})
    load = (lambda p: load_checkpoint(p)) if loader == "train" else load_checkpoint_file
    load(path)  # intact: loads
    _flip_weight_byte(path, w)
    assert not torch.equal(torch.load(path, weights_only=True)["state_dict"]["w"], w)  # torch loads it silently
    with pytest.raises(InputError, match="corrupt"):
        load(path)


def test_a_checkpoint_without_digest_is_refused_unless_allowed(tmp_path, capsys, monkeypatch):
    path = save_checkpoint(tmp_path / "c.pt", "planner_dqn", {"layers": []}, {"w": torch.ones(3)})
    data = torch.load(path, weights_only=True)
    del data["digest"]
    torch.save(data, path)
    monkeypatch.delenv("EDGEFLIGHT_ALLOW_NO_DIGEST", raising=False)
    with pytest.raises(InputError, match="no digest"):
        load_checkpoint(path)
    monkeypatch.setenv("EDGEFLIGHT_ALLOW_NO_DIGEST", "1")
    capsys.readouterr()
    assert torch.equal(load_checkpoint(path)["state_dict"]["w"], torch.ones(3))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning:") and "no digest" in err[0]


def test_a_changed_config_is_refused(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", "planner_dqn", {"width": 4}, {"w": torch.ones(3)})
    data = torch.load(path, weights_only=True)
    data["config"]["width"] = 5
    torch.save(data, path)
    with pytest.raises(InputError, match="corrupt"):
        load_checkpoint(path)
