"""The PyTorch frontend: `export.from_torch` (TorchScript ONNX exporter) and `.pt2` programs
(torch.export + the dynamo exporter) give graphs that match the module and quantize within
0.5 % of each output's range; `edgeflight export` takes the .onnx/.pt2 files."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch import nn

import export
from export.golden import GoldenModel
from export.quantize import quantize_graph
from uav.errors import InputError


class Res(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(2, 4, 3, padding=1)
        self.bn = nn.BatchNorm2d(4)
        self.conv2 = nn.Conv2d(4, 4, 3, padding=1, groups=4)
        self.pool = nn.AvgPool2d(2)
        self.fc = nn.Linear(4 * 3 * 3 + 3, 3)

    def forward(self, frame, bias):
        y = torch.relu(self.bn(self.conv(frame)))
        y = nn.functional.relu6(self.conv2(y)) + y
        return torch.tanh(self.fc(torch.cat([torch.flatten(self.pool(y), 1), bias], dim=1)))


class Small(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(5, 8), nn.Linear(8, 2)

    def forward(self, obs):
        return torch.sigmoid(self.fc2(nn.functional.leaky_relu(self.fc1(obs), 0.125)))


def _bn(m):
    with torch.no_grad():
        m.bn.running_mean.uniform_(-0.3, 0.3)
        m.bn.running_var.uniform_(0.5, 2.0)
    return m.eval()


@pytest.fixture(scope="module")
def small():
    torch.manual_seed(0)
    return Small().eval()


def test_from_torch_matches_the_module_and_quantizes(small):
    g = export.from_torch(small, torch.randn(2, 5))
    assert list(g.inputs) == ["obs"] and [o.name for o in g.outputs] == ["output"]
    assert [n.op for n in g.nodes] == ["dense", "leaky_relu", "dense", "lut"]
    x = np.random.default_rng(0).normal(size=(400, 5))
    with torch.no_grad():
        ref = small(torch.as_tensor(x, dtype=torch.float32)).numpy()
    assert np.abs(g.forward({"obs": x})["output"] - ref).max() < 1e-5
    b = quantize_graph(g, {"obs": x[:300]})
    err = np.abs(GoldenModel(b).predict({"obs": x[300:]})["output"] - ref[300:]).max(axis=0)
    assert np.all(err <= 0.005 * np.ptp(ref[300:], axis=0))


def test_from_torch_refuses_what_the_bundle_cannot_run():
    class Soft(nn.Module):
        def forward(self, x):
            return torch.softmax(x, dim=1)

    with pytest.raises(InputError, match=r"\(Softmax\) is not supported"):
        export.from_torch(Soft(), torch.randn(2, 4))


@pytest.mark.slow
def test_two_input_residual_cnn_and_pt2_cli(tmp_path):
    torch.manual_seed(1)
    m = _bn(Res())
    ex = (torch.randn(2, 2, 6, 6), torch.randn(2, 3))
    g = export.from_torch(m, ex)
    assert list(g.inputs) == ["frame", "bias"]
    prog = torch.export.export(m, ex, dynamic_shapes=({0: torch.export.Dim("batch")}, {0: torch.export.Dim("batch")}))
    torch.export.save(prog, tmp_path / "res.pt2")
    rng = np.random.default_rng(0)
    np.savez(tmp_path / "calib.npz", frame=rng.normal(size=(300, 2, 6, 6)), bias=rng.normal(size=(300, 3)))
    proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "export", str(tmp_path / "res.pt2"), "--out",
                           str(tmp_path / "o"), "--calib", str(tmp_path / "calib.npz"), "--formats", "ef16,onnx,c",
                           "--json"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads(proc.stdout)
    assert s["frontend"] == "torch.export" and s["c"]["mismatches"] == 0
    assert s["onnx"]["source_vs_import_max_abs"] < 1e-5
    assert all(e["relative_max_error"] < 0.01 for e in s["error"].values())
