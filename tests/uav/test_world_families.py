"""Tests of uav.world_families: every family is seeded, solvable by legal moves, monotone in its
difficulty, places distinct free endpoints, and has its structure."""

from collections import deque

import numpy as np
import pytest

from uav import world
from uav.errors import InputError
from uav.world_families import FAMILIES, MIN_SIZE, family_scenarios, is_face_connected

STRUCTURED = ("rooms", "maze", "forest", "gaps", "bugtrap")


def bfs_face_connected(occ: np.ndarray, start, target) -> bool:
    """Plain breadth-first search over face neighbours on one (N, N, N) grid (independent reference)."""
    n = occ.shape[0]
    start, target = tuple(int(v) for v in start), tuple(int(v) for v in target)
    if occ[start] or occ[target]:
        return False
    seen, queue = {start}, deque([start])
    while queue:
        c = queue.popleft()
        if c == target:
            return True
        for axis in range(3):
            for step in (-1, 1):
                nb = list(c)
                nb[axis] += step
                nb = tuple(nb)
                if 0 <= nb[axis] < n and nb not in seen and not occ[nb]:
                    seen.add(nb)
                    queue.append(nb)
    return False


@pytest.mark.parametrize("family", FAMILIES)
def test_seeded_shapes_endpoints_and_solvable(family):
    a = family_scenarios(family, 60, seed=11)
    b = family_scenarios(family, 60, seed=11)
    c = family_scenarios(family, 60, seed=12)
    for field in ("occupancy", "start", "target"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.occupancy, c.occupancy) or not np.array_equal(a.start, c.start)
    assert a.occupancy.shape == (60, 10, 10, 10) and a.occupancy.dtype == bool
    assert a.start.shape == a.target.shape == (60, 3)
    rows = np.arange(60)
    assert not a.occupancy[rows, a.start[:, 0], a.start[:, 1], a.start[:, 2]].any()
    assert not a.occupancy[rows, a.target[:, 0], a.target[:, 1], a.target[:, 2]].any()
    assert np.all(np.any(a.start != a.target, axis=1))
    assert world.is_solvable(a.occupancy, a.start, a.target).all()
    if family in STRUCTURED:  # the stronger guarantee: reachable by legal (no corner cutting) moves
        assert is_face_connected(a.occupancy, a.start, a.target).all()
        for i in range(0, 60, 6):
            assert bfs_face_connected(a.occupancy[i], a.start[i], a.target[i])


@pytest.mark.parametrize("family", FAMILIES)
def test_difficulty_is_monotone_in_obstacle_cells(family):
    means = [family_scenarios(family, 120, seed=5, difficulty=d).occupancy.sum(axis=(1, 2, 3)).mean()
             for d in (0.0, 0.5, 1.0)]
    assert means[0] < means[1] < means[2]


@pytest.mark.parametrize("family", FAMILIES)
def test_other_sizes_and_every_difficulty(family):
    size = max(MIN_SIZE[family], 8)
    for d in (0.0, 0.3, 1.0):
        sc = family_scenarios(family, 8, seed=2, size=size, difficulty=d)
        assert sc.occupancy.shape == (8, size, size, size)
        assert world.is_solvable(sc.occupancy, sc.start, sc.target).all()
    assert len(family_scenarios(family, 0, seed=0)) == 0


def test_thesis_and_dense_at_difficulty_one_are_the_tiers():
    for tier in ("thesis", "dense"):
        a = family_scenarios(tier, 50, seed=2026)
        b = world.tier_scenarios(tier, 50, seed=2026)
        for field in ("occupancy", "start", "target"):
            assert np.array_equal(getattr(a, field), getattr(b, field))
    assert family_scenarios("thesis", 30, seed=1, difficulty=0.0).occupancy.sum() == 0
    assert family_scenarios("thesis", 100, seed=1, difficulty=0.4).occupancy.sum(axis=(1, 2, 3)).max() <= 10


def test_bad_input_is_an_input_error():
    with pytest.raises(InputError, match="unknown world family"):
        family_scenarios("caves", 4, seed=0)
    for bad in (-0.1, 1.5, float("nan"), "hard"):
        with pytest.raises(InputError, match="difficulty"):
            family_scenarios("maze", 4, seed=0, difficulty=bad)
    with pytest.raises(InputError, match="batch"):
        family_scenarios("rooms", -1, seed=0)
    with pytest.raises(InputError, match="at least"):
        family_scenarios("bugtrap", 4, seed=0, size=5)


# --- each family has its structure --------------------------------------------------------
def _full_height_columns(plane: np.ndarray) -> np.ndarray:
    """(N,) bool over the positions along a vertical plane (N, N)[along, k]: column fully occupied."""
    return plane.all(axis=1)


def test_rooms_have_a_full_height_wall_with_a_doorway_on_the_floor_between_start_and_target():
    sc = family_scenarios("rooms", 80, seed=3)
    n = sc.size
    for occ, s, t in zip(sc.occupancy, sc.start, sc.target):
        separating = False
        for axis in (0, 1):
            for c in range(n):
                plane = occ[c] if axis == 0 else occ[:, c]  # (along, k)
                cols = _full_height_columns(plane)
                is_wall = cols.sum() >= n // 2 and plane.sum() >= 0.6 * n * n
                if is_wall and min(s[axis], t[axis]) < c < max(s[axis], t[axis]):
                    separating = True
                    free = ~plane
                    assert free.any() and free[:, n - 1].any()  # a doorway, standing on the floor
        assert separating


def test_maze_is_corridors_between_full_height_walls():
    sc = family_scenarios("maze", 30, seed=4)
    occ = sc.occupancy
    assert np.array_equal(occ, np.broadcast_to(occ[..., :1], occ.shape))  # extruded: same in every layer
    assert not occ[:, 0:9:2, 0:9:2].any()  # corridor cells
    assert occ[:, 1:9:2, 1:9:2].all()  # wall posts between them
    assert occ[:, 9].all() and occ[:, :, 9].all()  # closed outer walls
    # a perfect maze (difficulty 1) has exactly the spanning tree's openings: 25 cells, 24 links
    openings = (~occ[:, 1:9:2, 0:9:2, 0]).sum(axis=(1, 2)) + (~occ[:, 0:9:2, 1:9:2, 0]).sum(axis=(1, 2))
    assert np.all(openings == 24)
    easy = family_scenarios("maze", 30, seed=4, difficulty=0.0).occupancy
    assert ((~easy[:, 1:9:2, 0:9:2, 0]).sum(axis=(1, 2)) + (~easy[:, 0:9:2, 1:9:2, 0]).sum(axis=(1, 2))).mean() > 26


def test_forest_is_full_height_pillars_between_start_and_target_sides():
    sc = family_scenarios("forest", 50, seed=6)
    occ = sc.occupancy
    assert np.array_equal(occ, np.broadcast_to(occ[..., :1], occ.shape))
    assert not occ[:, :2].any() and not occ[:, -2:].any()
    assert occ.any(axis=(1, 2, 3)).all()
    assert np.all(sc.start[:, 0] < 2) and np.all(sc.target[:, 0] >= 8)


def test_gaps_are_full_walls_with_one_gap_each():
    sc = family_scenarios("gaps", 50, seed=7)
    for occ, s, t in zip(sc.occupancy, sc.start, sc.target):
        walls = [c for c in range(10) if occ[c].sum() >= 100 - 16]
        assert len(walls) == 3  # difficulty 1: three walls
        assert occ.sum() == sum(occ[c].sum() for c in walls)
        for c in walls:
            hole = ~occ[c]
            idx = np.argwhere(hole)
            lo, hi = idx.min(axis=0), idx.max(axis=0)
            assert hole[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1].all() and hole.sum() == np.prod(hi - lo + 1)
            assert hole.sum() <= 4
        assert s[0] < walls[0] and t[0] > walls[-1]


def test_bugtrap_blocks_the_straight_line_and_opens_towards_the_start():
    sc = family_scenarios("bugtrap", 80, seed=8)
    line = np.linspace(0.0, 1.0, 200)[:, None]
    for occ, s, t in zip(sc.occupancy, sc.start, sc.target):
        pts = np.floor(s + line * (t - s) + 0.5).astype(int)
        assert occ[pts[:, 0], pts[:, 1], pts[:, 2]].any()  # the straight line hits the cup
        # the cup's mouth: from the start, going in -x along its row, leaves the cup without obstacles
        assert not occ[:s[0] + 1, s[1], s[2]].any()
        assert occ[s[0] + 1:t[0], s[1], s[2]].any()  # the back plate between start and target
        assert world.trajectory_collides(occ[None], np.array([[s, t]], dtype=float))[0]


def test_thousand_worlds_per_family_generate():
    for family in FAMILIES:
        assert len(family_scenarios(family, 1000, seed=9)) == 1000


def test_world_command_takes_every_family(tmp_path):
    import json

    from typer.testing import CliRunner

    from edgeflight_cli.main import app

    runner = CliRunner()
    for family in ("gaps", "bugtrap"):
        res = runner.invoke(app, ["world", "--tier", family, "--scenarios", "5", "--seed", "3", "--difficulty", "0.5",
                                  "--out", str(tmp_path / f"{family}.npz"), "--json"])
        assert res.exit_code == 0, res.output
        info = json.loads(res.stdout.strip().splitlines()[-1])
        assert info["tier"] == family and info["difficulty"] == 0.5 and info["solvable_fraction"] == 1.0
        back = world.load_scenario_file(tmp_path / f"{family}.npz")
        want = family_scenarios(family, 5, seed=3, difficulty=0.5)
        assert np.array_equal(back.occupancy, want.occupancy) and np.array_equal(back.start, want.start)
    for args in (["--tier", "caves"], ["--tier", "maze", "--difficulty", "2"], ["--tier", "maze", "--rooms"]):
        res = runner.invoke(app, ["world", *args])
        assert res.exit_code == 2, res.output
