"""Builders for the export tests: small random networks of the tracker's and the
planner's shapes, built in torch (the reference) and as the export Graph."""

import numpy as np
import torch

TRACKER_SIZES = (36, 64, 128, 128, 4)
TRACKER_SLOPE = 1.0 / 128.0  # a power of two, so float and int16 use the same LeakyReLU


def tracker_torch(seed=0, sizes=TRACKER_SIZES, slope=TRACKER_SLOPE):
    torch.manual_seed(seed)
    mods = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        mods.append(torch.nn.Linear(a, b))
        mods.append(torch.nn.ReLU() if i < len(sizes) - 2 else torch.nn.LeakyReLU(slope))
    return torch.nn.Sequential(*mods).double().eval()


def tracker_layers(sizes=TRACKER_SIZES, slope=TRACKER_SLOPE):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append({"op": "dense", "param": f"{2 * i}", "name": f"fc{i + 1}"})
        layers.append({"op": "relu", "name": f"h{i + 1}"} if i < len(sizes) - 2 else
                      {"op": "leaky_relu", "slope": slope, "name": "action"})
    return layers


def numpy_state(module):
    return {k: v.detach().double().numpy() for k, v in module.state_dict().items()}


class PlannerNet(torch.nn.Module):
    """A planner-shaped network: conv (padded) -> BN -> ReLU -> pool (ceil) -> conv (stride 2)
    -> BN -> ReLU -> flatten, 9-vector joined, FC -> ReLU -> FC (26)."""

    def __init__(self, size=6, c1=4, c2=8, fc=32, seed=0):
        super().__init__()
        torch.manual_seed(seed)
        self.conv1 = torch.nn.Conv3d(1, c1, 3, padding=1)
        self.bn1 = torch.nn.BatchNorm3d(c1)
        self.pool = torch.nn.MaxPool3d(2, 2, ceil_mode=True)
        self.conv2 = torch.nn.Conv3d(c1, c2, 2, stride=2, padding=1)
        self.bn2 = torch.nn.BatchNorm3d(c2)
        with torch.no_grad():
            n = self._features(torch.zeros(1, 1, size, size, size)).shape[1]
        self.fc1 = torch.nn.Linear(n + 9, fc)
        self.fc2 = torch.nn.Linear(fc, 26)
        with torch.no_grad():
            for bn in (self.bn1, self.bn2):
                bn.running_mean.normal_(0, 0.3)
                bn.running_var.uniform_(0.5, 2.0)
                bn.weight.uniform_(0.5, 1.5)
                bn.bias.normal_(0, 0.1)
        self.double().eval()

    def _features(self, g):
        x = self.pool(torch.relu(self.bn1(self.conv1(g))))
        return torch.flatten(torch.relu(self.bn2(self.conv2(x))), 1)

    def forward(self, grid, state):
        return self.fc2(torch.relu(self.fc1(torch.cat([self._features(grid), state], dim=1))))


PLANNER_LAYERS = [
    {"op": "conv3d", "param": "conv1", "padding": 1, "name": "conv1"},
    {"op": "batchnorm", "param": "bn1", "name": "bn1"},
    {"op": "relu", "name": "r1"},
    {"op": "maxpool3d", "kernel": 2, "stride": 2, "ceil_mode": True, "name": "pool1"},
    {"op": "conv3d", "param": "conv2", "stride": 2, "padding": 1, "name": "conv2"},
    {"op": "batchnorm", "param": "bn2", "name": "bn2"},
    {"op": "relu", "name": "r2"},
    {"op": "flatten", "name": "features"},
    {"op": "concat", "inputs": ["features", "state"], "name": "joined"},
    {"op": "dense", "param": "fc1", "name": "fc1"},
    {"op": "relu", "name": "h1"},
    {"op": "dense", "param": "fc2", "name": "q"},
]


def planner_inputs(n, size=6, seed=0):
    rng = np.random.default_rng(seed)
    grid = rng.choice([-10.0, 0.0, 1.0, 10.0], p=[0.2, 0.78, 0.01, 0.01], size=(n, 1, size, size, size))
    state = np.concatenate([rng.integers(-5, 6, (n, 3)), rng.normal(0, 0.7, (n, 3)), rng.normal(0, 1.5, (n, 3))], 1)
    return {"grid": grid, "state": state}


def tracker_inputs(n, seed=0, dim=36):
    rng = np.random.default_rng(seed)
    return {"state": rng.normal(0, 1.0, (n, dim))}
