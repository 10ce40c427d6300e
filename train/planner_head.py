"""The tied Q head of the 'plan' / 'wave' planner networks (`train.planner_net`).

Owns the head's per-move inputs (`_move_inputs`: which readout features and state components
each of the 26 moves reads) and its training form `TiedPlanHead` (the same weights for every
move), with its dense form (two plain linear layers, what the network config holds).
Must not: build or run the frozen layers (`train.planner_net`) or train (`train.dqn_plan`).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn

from train.planner_env import N_ACTIONS, STATE_DIM
from uav.world import ACTIONS

PLAN_FEATURE_SCALE = 0.125  # the gated features are scaled into [0, ~2] for the Q head
PLAN_HIDDEN = 64  # hidden units of the per-move Q head (one copy per move, weights shared)
PLAN_MOVE_INPUTS = 9  # per-move inputs of the head, see `TiedPlanHead`
# readout feature order: arrival time at the 26 neighbours (ACTIONS order) and at the cell itself,
# then 'free' (in the grid and not an obstacle) of the 26 neighbours
PLAN_FEATURES = 2 * N_ACTIONS + 1


def _move_inputs(reach: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per move a: P (26, M, F + 9) and C (26, M) with g_a = P_a [features, state] + C_a (see
    `TiedPlanHead`; M = PLAN_MOVE_INPUTS). reach (the wave's K + 1, or None): the second input is
    D(a) - reach instead of D(a), minus the moves left from the destination (see `TiedPlanHead`)."""
    from uav.moves import MOVE_BOXES

    width = PLAN_FEATURES + STATE_DIM
    P = torch.zeros(N_ACTIONS, PLAN_MOVE_INPUTS, width, dtype=torch.float64)
    C = torch.zeros(N_ACTIONS, PLAN_MOVE_INPUTS, dtype=torch.float64)
    index = {tuple(int(v) for v in a): j for j, a in enumerate(ACTIONS)}
    s = PLAN_FEATURES
    for j, a in enumerate(ACTIONS):
        unit = torch.tensor(a, dtype=torch.float64) / float(np.linalg.norm(a))
        P[j, 0, j], P[j, 0, N_ACTIONS] = 1.0, -1.0  # D(destination) - D(here)
        P[j, 1, j] = 1.0  # D(destination)
        if reach is not None:  # ... minus reach: -(moves left from it), -reach on obstacles and beyond the reach
            C[j, 1] = -float(reach) * PLAN_FEATURE_SCALE
        for box in MOVE_BOXES[j]:  # blocked cells of the move's box: box size - free cells
            P[j, 2, N_ACTIONS + 1 + index[box]] = -1.0
        C[j, 2] = len(MOVE_BOXES[j]) * PLAN_FEATURE_SCALE
        P[j, 3, s:s + 3] = unit  # position relative to the target, along the move
        P[j, 4, s + 3:s + 6] = unit  # velocity along the move
        P[j, 5, s + 6:s + 9] = unit  # acceleration along the move
        C[j, 6] = 1.0
        kind = int(np.abs(a).sum())  # 1 face, 2 edge diagonal, 3 corner diagonal
        if kind > 1:
            C[j, 5 + kind] = 1.0
    return P.float(), C.float()


def head_reach(net_config: dict) -> int | None:
    """The head's `reach` of a network config: K + 1 where the config asks for the distance
    inputs ('head_inputs': 'distance'), else None."""
    return int(net_config["steps"]) + 1 if net_config.get("head_inputs") == "distance" else None


class TiedPlanHead(nn.Module):
    """The 'plan' Q head in training form: Q_a = w2 . relu(W g_a + b) + c_a for every move a,
    with the same W, b, w2 for all 26 moves. g_a (PLAN_MOVE_INPUTS): the arrival-time gain of
    the move D(a) - D(here), D(a), the blocked cells of its box (a move must not cut corners),
    the position relative to the target, velocity and acceleration along the move, a constant
    and the kind of move (edge or corner diagonal). Every g_a is affine in [features, state], so
    the head is two dense layers (`dense_weights`), which the network config holds as plain
    'linear' layers; the shared form lets what one move learns serve all 26.

    reach = K + 1 (`head_reach`, the 'wave_dist' preset): the second input is D(a) - (K + 1)
    instead, minus the legal moves left from a free destination within the wave's reach, and
    -(K + 1) on obstacles and beyond the reach: the same numbers for any K where a route exists,
    the worst value where none does. With D(a) itself every free cell's input carries the
    offset K + 1, which grows with K while the one-move differences between neighbours stay 1;
    trained so at K = 40 the head often took a move that keeps the distance rather than one that
    shortens it. A constant shift of one input, so the dense form keeps its shape."""

    def __init__(self, reach: int | None = None):
        super().__init__()
        P, C = _move_inputs(reach)
        self.register_buffer("P", P)
        self.register_buffer("C", C)
        self.W = nn.Parameter(torch.randn(PLAN_HIDDEN, PLAN_MOVE_INPUTS) * math.sqrt(2.0 / PLAN_MOVE_INPUTS))
        self.b = nn.Parameter(torch.zeros(PLAN_HIDDEN))
        self.w2 = nn.Parameter(torch.randn(PLAN_HIDDEN) * math.sqrt(1.0 / PLAN_HIDDEN))
        self.c = nn.Parameter(torch.zeros(N_ACTIONS))

    def dense_weights(self) -> dict:
        """The two dense layers: w1 (26 H, F + 9), b1 (26 H), w2 (26, 26 H), b2 (26)."""
        w1 = torch.einsum("hm,amk->ahk", self.W, self.P).reshape(N_ACTIONS * PLAN_HIDDEN, -1)
        b1 = (torch.einsum("hm,am->ah", self.W, self.C) + self.b[None, :]).reshape(-1)
        w2 = torch.block_diag(*([self.w2[None, :]] * N_ACTIONS))
        return {"w1": w1, "b1": b1, "w2": w2, "b2": self.c}

    def forward(self, features: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """(features (B, F), state (B, 9)) -> Q (B, 26), without building the dense form."""
        x = torch.cat([features, state], dim=1)
        g = torch.einsum("amk,bk->bam", self.P, x) + self.C[None]  # (B, 26, M)
        return torch.relu(g @ self.W.T + self.b) @ self.w2 + self.c

    def load_into(self, net: nn.Module) -> None:
        """Copy the dense form into a 'plan' QNetwork's last two linear layers."""
        d = self.dense_weights()
        lin = [m for m in net.layers if isinstance(m, nn.Linear)]
        with torch.no_grad():
            lin[-2].weight.copy_(d["w1"])
            lin[-2].bias.copy_(d["b1"])
            lin[-1].weight.copy_(d["w2"])
            lin[-1].bias.copy_(d["b2"])
