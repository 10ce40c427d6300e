"""The DQN waypoint planner's Q-network (§3.2.2, Table 5.1) from plain data.

Owns the architecture: Conv3d + batch norm + pooling on the grid, the 9-vector joined before
the FC layers, 26 Q outputs in `uav.world.ACTIONS` order; its plain-data description (the
checkpoint `config`, `network_config`), the module rebuilt from that data (`QNetwork`,
`build_network`: torch alone, no other train code, so export/ can do the same), and its size
(`count_params`, `count_flops`).
Must not: train, act or know the environment beyond its state and action sizes.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from train.planner_env import N_ACTIONS, STATE_DIM
from uav.errors import InputError

BN_EPS = 1e-3  # batch-norm epsilon: bounds the gain on features that are nearly constant
BN_MOMENTUM = 0.01  # running-statistics momentum: smooth statistics, slowly moving Q targets
BN_GAMMA_INIT = 0.1  # initial BN scale (see QNetwork)


def network_config(preset: str, size: int) -> dict:
    """Plain-data architecture of the Q-network for a preset and grid size N.

    Layers run in order on the grid tensor (B, 1, N, N, N); 'concat_state' flattens nothing
    itself: it joins the scaled 9-vector to the flattened features (B, C) -> (B, C + 9).
    The first conv is unpadded; the second is padded only when the map left after pooling is
    smaller than its kernel; the third conv's kernel covers the whole remaining map (2^3 for
    N = 10, as Table 5.1), so the features are (B, C3, 1, 1, 1).
    """
    if preset == "default":
        c1, c2, c3, fc = 16, 32, 64, (128, 128)
    elif preset == "thesis":
        c1, c2, c3, fc = 128, 256, 256, (512,)
    else:
        raise InputError(f"unknown preset {preset!r}; choose 'default' or 'thesis'")
    if size < 3:
        raise InputError(f"the Q-network needs grids of at least 3 cells per axis, got {size}")
    layers = []
    s = size - 2  # conv1 3^3, no padding
    layers.append(dict(type="conv3d", in_channels=1, out_channels=c1, kernel=3, stride=1, padding=0))
    if s >= 2:  # pool before batch norm: the same features, 8x cheaper BN on CPU
        layers.append(dict(type="maxpool3d", kernel=2, stride=2, ceil_mode=True))
        s = math.ceil(s / 2)
    layers += [dict(type="batchnorm3d", features=c1, eps=BN_EPS, momentum=BN_MOMENTUM), dict(type="relu")]
    pad2 = 0 if s >= 3 else 1
    s = s + 2 * pad2 - 2
    layers += [dict(type="conv3d", in_channels=c1, out_channels=c2, kernel=3, stride=1, padding=pad2),
               dict(type="batchnorm3d", features=c2, eps=BN_EPS, momentum=BN_MOMENTUM), dict(type="relu")]
    layers += [dict(type="conv3d", in_channels=c2, out_channels=c3, kernel=s, stride=1, padding=0),
               dict(type="batchnorm3d", features=c3, eps=BN_EPS, momentum=BN_MOMENTUM), dict(type="relu")]
    layers += [dict(type="flatten"), dict(type="concat_state", features=STATE_DIM)]
    width = c3 + STATE_DIM
    for hidden in fc:
        layers += [dict(type="linear", in_features=width, out_features=hidden), dict(type="relu")]
        width = hidden
    layers.append(dict(type="linear", in_features=width, out_features=N_ACTIONS))
    return {
        "preset": preset,
        "grid_size": size,
        "inputs": {"grid": [1, size, size, size], "state": [STATE_DIM]},
        "input_scale": {"grid": 0.1, "state": 1.0},
        "layers": layers,
        "outputs": N_ACTIONS,
        "output": "Q values of the 26 actions (uav.world.ACTIONS order)",
    }


class QNetwork(nn.Module):
    """Q-network rebuilt from `network_config` data; state-dict keys 'layers.<i>.<param>'."""

    def __init__(self, config: dict):
        super().__init__()
        self.config = config
        self.grid_scale = float(config["input_scale"]["grid"])
        self.state_scale = float(config["input_scale"]["state"])
        mods = []
        for spec in config["layers"]:
            t = spec["type"]
            if t == "conv3d":
                mods.append(nn.Conv3d(spec["in_channels"], spec["out_channels"], spec["kernel"], spec["stride"],
                                      spec["padding"]))
            elif t == "batchnorm3d":
                mods.append(nn.BatchNorm3d(spec["features"], eps=spec["eps"], momentum=spec.get("momentum", 0.1)))
            elif t == "relu":
                mods.append(nn.ReLU())
            elif t == "maxpool3d":
                mods.append(nn.MaxPool3d(spec["kernel"], spec["stride"], ceil_mode=spec["ceil_mode"]))
            elif t == "flatten":
                mods.append(nn.Flatten())
            elif t == "concat_state":
                mods.append(nn.Identity())
            elif t == "linear":
                mods.append(nn.Linear(spec["in_features"], spec["out_features"]))
            else:
                raise InputError(f"unknown layer type {t!r} in the network config")
        self.layers = nn.ModuleList(mods)
        self.kinds = [spec["type"] for spec in config["layers"]]
        for m in self.modules():  # normal weight init (He-scaled), zero biases
            if isinstance(m, (nn.Conv3d, nn.Linear)):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm3d):
                # small BN gain: grid features start small next to the 9-vector, as without BN
                nn.init.constant_(m.weight, BN_GAMMA_INIT)

    def forward(self, grid: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """grid (B, N, N, N) §3.2.1 encoding, state (B, 9) -> Q (B, 26)."""
        x = grid.unsqueeze(1) * self.grid_scale
        for kind, layer in zip(self.kinds, self.layers):
            x = torch.cat([x, state * self.state_scale], dim=1) if kind == "concat_state" else layer(x)
        return x


def build_network(config: dict) -> QNetwork:
    return QNetwork(config)


def count_params(config: dict) -> int:
    return sum(p.numel() for p in QNetwork(config).parameters())


def count_flops(config: dict) -> int:
    """FLOPs of one forward pass (batch 1): 2 per multiply-accumulate, 1 per bias add, 2 per
    batch-norm output (scale and shift, folded at inference), 1 per ReLU output and
    kernel^3 - 1 comparisons per max-pool output. The input scaling is not counted."""
    s = config["grid_size"]
    ch, elems, flops = 1, config["grid_size"] ** 3, 0
    for spec in config["layers"]:
        t = spec["type"]
        if t == "conv3d":
            k, p = spec["kernel"], spec["padding"]
            s = (s + 2 * p - k) // spec["stride"] + 1
            ch = spec["out_channels"]
            elems = ch * s ** 3
            flops += 2 * elems * spec["in_channels"] * k ** 3 + elems
        elif t == "batchnorm3d":
            flops += 2 * elems
        elif t == "relu":
            flops += elems
        elif t == "maxpool3d":
            k, st = spec["kernel"], spec["stride"]
            s = (math.ceil((s - k) / st) if spec["ceil_mode"] else (s - k) // st) + 1
            elems = ch * s ** 3
            flops += elems * (k ** 3 - 1)
        elif t == "concat_state":
            elems += spec["features"]
        elif t == "linear":
            elems = spec["out_features"]
            flops += 2 * spec["in_features"] * elems + elems
    return int(flops)
