"""The planner that is evaluated is the one that flies: train/eval_planner.py's rollout and the
vehicle's planner (firmware_sim/controller/mission.py) make the same decisions, move for move,
when they see the same Q values (both use uav.planner_policy and uav.moves)."""

import numpy as np
import pytest
import torch

from firmware_sim.controller.mission import DqnPlanner, WorldFrame
from train.eval_planner import rollout_dqn
from train.planner_env import COLLISION, RECOVERED, SUCCESS, TIMEOUT, PlannerEnvConfig
from uav.world import ACTIONS, Scenarios, generate_scenarios

N = 6


def q_table(seed: int) -> np.ndarray:
    """Q over (position relative to the target, action): heading to the target plus a large
    seeded perturbation, so that the rule's loops, failures and random choices all occur."""
    rel = np.stack(np.meshgrid(*[np.arange(-(N - 1), N)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    dist = np.linalg.norm(rel[:, None, :] + ACTIONS[None], axis=-1)
    noise = np.random.default_rng(seed).normal(0.0, 1.5, size=dist.shape)
    return (-dist + noise).astype(np.float32)


def _index(state: np.ndarray) -> np.ndarray:
    """Row of q_table for states (B, 9) whose position is relative to the target (m = cells)."""
    r = np.rint(np.asarray(state, dtype=float)[:, 0:3]).astype(np.int64) + (N - 1)
    return (r[:, 0] * (2 * N - 1) + r[:, 1]) * (2 * N - 1) + r[:, 2]


class TableNet(torch.nn.Module):
    """The evaluated form: a torch module (grid, state) -> Q (B, 26)."""

    def __init__(self, table):
        super().__init__()
        self.table = torch.from_numpy(table)

    def forward(self, grid, state):
        return self.table[torch.from_numpy(_index(state.numpy()))]


class TableBundle:
    """The flown form: what DqnPlanner needs of an int16 bundle (export.golden.GoldenModel)."""

    input_names, output_names = ["grid", "state"], ["q"]
    shapes = {"grid": (1, N, N, N), "state": (9,), "q": (26,)}

    def __init__(self, table):
        self.table = table

    def predict(self, inputs):
        return {"q": self.table[_index(inputs["state"])].astype(float)}


def boxed_in() -> Scenarios:
    """Two starts in the grid's corner without a legal (safe) move: one whose only way out is the
    corner-cutting diagonal (the collision test lets it fly), one fully enclosed. The rule falls
    back to the plain argmax, moves are rejected and the top-M choice runs over all moves."""
    occ = np.zeros((2, N, N, N), dtype=bool)
    for o in [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1), (0, 1, 1)]:
        occ[:, o[0], o[1], o[2]] = True
    occ[1, 1, 1, 1] = True
    return Scenarios(occ, np.zeros((2, 3), dtype=np.int64), np.array([[4, 2, 2], [4, 4, 4]]))


@pytest.mark.parametrize("seed", [0, 1])
def test_evaluation_and_flight_decide_the_same(seed):
    table = q_table(seed)
    sc = Scenarios.concatenate([generate_scenarios(12, seed=seed, size=N, obstacles=(10, 40), min_distance=3),
                                boxed_in()])
    cfg = PlannerEnvConfig(size=N, w_max=25, on_collision="stay", max_failures=2)
    flown = DqnPlanner(TableBundle(table), w_max=25, top_m=3, seed=seed, max_failures=2)
    names = {SUCCESS: "reached", RECOVERED: "reached", COLLISION: "stuck", TIMEOUT: "timeout"}
    loops = rejected = 0
    for i in range(len(sc)):
        ev = rollout_dqn(TableNet(table), sc[i], cfg, top_m=3, seed=seed)
        plan = flown.plan(WorldFrame(sc.occupancy[i], sc.start[i], sc.target[i]))
        assert [tuple(c) for c in plan.cells.tolist()] == [tuple(int(v) for v in c) for c in ev["paths"][0]]
        assert plan.outcome == names[int(ev["outcome"][0])]
        assert plan.decisions == ev["decisions"][0] and plan.rejected_collisions == ev["failures"][0]
        loops += plan.loops
        rejected += plan.rejected_collisions
    assert loops > 0 and rejected > 0  # the rule handled loops and rejected moves
