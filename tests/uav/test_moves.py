"""Tests of uav.moves: the plain and the safe (no corner cutting) legal-move rules in all their
forms, against brute force and against the copies of those rules that train/ and firmware_sim/
kept before the rules had one home (frozen below, verbatim in what they compute)."""

from itertools import product

import numpy as np
import pytest

from uav import moves
from uav.errors import InputError
from uav.world import ACTIONS, generate_scenarios


# --- the former copies, frozen as references ---------------------------------------------
def _old_box_offsets():  # train/planner_env.py and firmware_sim/controller/mission.py
    owner, offs = [], []
    for i, a in enumerate(ACTIONS):
        for bx in sorted({0, int(a[0])}):
            for by in sorted({0, int(a[1])}):
                for bz in sorted({0, int(a[2])}):
                    if (bx, by, bz) != (0, 0, 0):
                        owner.append(i)
                        offs.append((bx, by, bz))
    return np.array(owner), np.array(offs, dtype=np.int64)


_OWNER, _OFFS = _old_box_offsets()


def old_world_free_neighbours(occ, cell):  # uav/world.py free_neighbours / action_mask
    b, n = occ.shape[0], occ.shape[1]
    nb = cell[:, None, :] + ACTIONS[None, :, :]
    inside = np.all((nb >= 0) & (nb < n), axis=-1)
    c = np.clip(nb, 0, n - 1)
    return nb, inside & ~occ[np.arange(b)[:, None], c[..., 0], c[..., 1], c[..., 2]]


def old_env_safe_action_mask(occ, cell):  # train/planner_env.py safe_action_mask
    b, n = occ.shape[0], occ.shape[1]
    pts = cell[:, None, :] + _OFFS[None]
    inside = np.all((pts >= 0) & (pts < n), axis=-1)
    c = np.clip(pts, 0, n - 1)
    ok = inside & ~occ[np.arange(b)[:, None], c[..., 0], c[..., 1], c[..., 2]]
    bad = np.zeros((b, 26), dtype=bool)
    np.logical_or.at(bad, (np.repeat(np.arange(b), len(_OWNER)), np.tile(_OWNER, b)), ~ok.reshape(-1))
    return ~bad


def old_mission_safe_moves(occ, cell):  # firmware_sim/controller/mission.py safe_moves
    n = occ.shape[0]
    pts = np.asarray(cell, dtype=np.int64)[None, :] + _OFFS
    inside = np.all((pts >= 0) & (pts < n), axis=1)
    c = np.clip(pts, 0, n - 1)
    ok = inside & ~occ[c[:, 0], c[:, 1], c[:, 2]]
    bad = np.zeros(26, dtype=bool)
    np.logical_or.at(bad, _OWNER, ~ok)
    return ~bad


def old_baseline_neighbours(occ, c, corner_cutting):  # train/planning_baselines.py
    n = occ.shape[0]
    boxes = [[tuple(int(v) for v in o) for o, w in zip(_OFFS, _OWNER) if w == i] for i in range(26)]
    out = []
    for a, box in zip(ACTIONS, boxes):
        for o in ([tuple(a)] if corner_cutting else box):
            x, y, z = c[0] + o[0], c[1] + o[1], c[2] + o[2]
            if not (0 <= x < n and 0 <= y < n and 0 <= z < n) or occ[x, y, z]:
                break
        else:
            out.append((int(c[0] + a[0]), int(c[1] + a[1]), int(c[2] + a[2])))
    return out


def brute_safe(occ, cell, a) -> bool:
    """The bounding box of the move, cell by cell: in the grid and free."""
    n = occ.shape[0]
    for o in product(*[sorted({0, int(v)}) for v in ACTIONS[a]]):
        p = np.asarray(cell) + np.asarray(o)
        if any(o) and (np.any(p < 0) or np.any(p >= n) or occ[tuple(p)]):
            return False
    return True


def random_worlds(count, seed, size=7):
    sc = generate_scenarios(count, seed=seed, size=size, obstacles=(0, size ** 3 // 2), guarantee_path=False)
    cells = np.random.default_rng(seed).integers(0, size, size=(count, 3))
    cells[0], cells[1] = (0, 0, 0), (size - 1,) * 3  # grid corners
    return sc.occupancy, cells


# --- tests --------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_unified_masks_equal_every_former_copy(seed):
    occ, cells = random_worlds(300, seed)
    nb, plain = moves.free_neighbours(occ, cells)
    old_nb, old_plain = old_world_free_neighbours(occ, cells)
    np.testing.assert_array_equal(nb, old_nb)
    np.testing.assert_array_equal(plain, old_plain)
    np.testing.assert_array_equal(moves.action_mask(occ, cells), old_plain)
    safe = moves.safe_action_mask(occ, cells)
    np.testing.assert_array_equal(safe, old_env_safe_action_mask(occ, cells))
    for b in range(0, 300, 7):
        np.testing.assert_array_equal(moves.safe_moves(occ[b], cells[b]), old_mission_safe_moves(occ[b], cells[b]))
        for cut, mask in ((False, safe[b]), (True, plain[b])):
            got = moves.legal_moves(occ[b], tuple(cells[b]), corner_cutting=cut)
            assert [nb for _, nb in got] == old_baseline_neighbours(occ[b], cells[b], cut)
            assert [a for a, _ in got] == np.flatnonzero(mask).tolist()
    assert np.all(safe <= plain)  # the safe rule only removes moves


def test_masks_match_brute_force():
    occ, cells = random_worlds(40, 9, size=5)
    safe = moves.safe_action_mask(occ, cells)
    plain = moves.action_mask(occ, cells)
    for b in range(40):
        for a in range(26):
            c = cells[b] + ACTIONS[a]
            assert plain[b, a] == bool(np.all((c >= 0) & (c < 5)) and not occ[b, c[0], c[1], c[2]])
            assert safe[b, a] == brute_safe(occ[b], cells[b], a)
    assert plain[0].sum() <= 7  # a corner cell has 7 neighbours inside the grid


def test_safe_rule_forbids_corner_cutting():
    occ = np.zeros((5, 5, 5), dtype=bool)
    occ[3, 2, 2] = True
    legal = moves.safe_moves(occ, np.array([2, 2, 2]))
    move = {tuple(a): ok for a, ok in zip(ACTIONS.tolist(), legal)}
    assert not move[(1, 0, 0)] and not move[(1, 1, 0)] and not move[(1, -1, 1)]
    assert move[(0, 1, 0)] and move[(-1, 1, 1)]
    plain = moves.action_mask(occ[None], np.array([[2, 2, 2]]))[0]
    assert plain[ACTIONS.tolist().index([1, 1, 0])]  # the plain rule lets the diagonal pass the corner


def test_boxes_and_reverse():
    for a in range(26):
        assert np.array_equal(ACTIONS[moves.REVERSE[a]], -ACTIONS[a])
        box = moves.MOVE_BOXES[a]
        assert tuple(ACTIONS[a]) in box and len(box) == 2 ** int(np.abs(ACTIONS[a]).sum()) - 1
    assert len(moves.BOX_OWNER) == len(moves.BOX_OFFSETS) == sum(len(b) for b in moves.MOVE_BOXES)


def test_bad_input_raises_input_error():
    occ = np.zeros((2, 4, 4, 4), dtype=bool)
    with pytest.raises(InputError):
        moves.safe_action_mask(occ, np.zeros((3, 3), dtype=int))  # batch mismatch
    with pytest.raises(InputError):
        moves.action_mask(occ, np.full((2, 3), 4))  # outside the grid
    with pytest.raises(InputError):
        moves.safe_action_mask(occ[0], np.zeros((1, 3), dtype=int))  # not batched
    with pytest.raises(InputError):
        moves.safe_moves(occ, np.zeros(3, dtype=int))  # batched where one grid is expected
