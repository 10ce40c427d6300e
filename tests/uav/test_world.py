"""Tests of uav.world: generators, encoding, actions, solvability, files, collision test."""

from collections import deque
from itertools import product

import numpy as np
import pytest

from uav import world
from uav.errors import InputError
from uav.world import ACTIONS, Scenarios


# --- independent references written for the tests --------------------------------------
def bfs_connected(occ: np.ndarray, start, target) -> bool:
    """Plain 26-neighbour breadth-first search on one (N, N, N) grid."""
    n = occ.shape[0]
    start, target = tuple(int(v) for v in start), tuple(int(v) for v in target)
    if occ[start] or occ[target]:
        return False
    offsets = [o for o in product((-1, 0, 1), repeat=3) if o != (0, 0, 0)]
    seen = {start}
    queue = deque([start])
    while queue:
        c = queue.popleft()
        if c == target:
            return True
        for o in offsets:
            nb = (c[0] + o[0], c[1] + o[1], c[2] + o[2])
            if all(0 <= v < n for v in nb) and nb not in seen and not occ[nb]:
                seen.add(nb)
                queue.append(nb)
    return False


def sampled_cells(positions: np.ndarray, per_segment: int = 4000) -> set:
    """Cells met by densely sampled points of the polyline (misses slivers < spacing)."""
    p = np.asarray(positions, dtype=float)
    s = np.linspace(0.0, 1.0, per_segment)[:, None]
    pts = np.concatenate([p[i] + s * (p[i + 1] - p[i]) for i in range(len(p) - 1)])
    return {tuple(c) for c in np.floor(pts + 0.5).astype(int)}


# --- generators ------------------------------------------------------------------------
def test_same_seed_same_scenarios_different_seed_differs():
    a = world.generate_scenarios(50, seed=3)
    b = world.generate_scenarios(50, seed=3)
    c = world.generate_scenarios(50, seed=4)
    for field in ("occupancy", "start", "target"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.occupancy, c.occupancy)
    assert not np.array_equal(a.start, c.start)


@pytest.mark.parametrize(
    "kwargs",
    [dict(), dict(obstacles=0, density=(0.10, 0.20)), dict(obstacles=5, boxes=(1, 3)), dict(min_distance=6.0)],
)
def test_start_target_distinct_free_and_solvable(kwargs):
    sc = world.generate_scenarios(200, seed=11, **kwargs)
    rows = np.arange(len(sc))
    assert sc.occupancy.shape == (200, 10, 10, 10)
    assert not np.any(np.all(sc.start == sc.target, axis=1))
    assert not sc.occupancy[rows, *sc.start.T].any()
    assert not sc.occupancy[rows, *sc.target.T].any()
    assert np.all(sc.distance >= kwargs.get("min_distance", 1.0))
    assert world.is_solvable(sc.occupancy, sc.start, sc.target).all()
    for i in range(0, 200, 20):  # independent check on a few worlds
        assert bfs_connected(sc.occupancy[i], sc.start[i], sc.target[i])


def test_obstacle_counts_and_density():
    sc = world.generate_scenarios(100, seed=0, obstacles=7)
    assert np.all(sc.occupancy.sum(axis=(1, 2, 3)) == 7)
    sc = world.generate_scenarios(300, seed=0, obstacles=(0, 25))
    counts = sc.occupancy.sum(axis=(1, 2, 3))
    assert counts.min() >= 0 and counts.max() <= 25 and len(np.unique(counts)) > 10
    sc = world.generate_scenarios(100, seed=0, obstacles=0, density=(0.10, 0.20))
    counts = sc.occupancy.sum(axis=(1, 2, 3))
    assert counts.min() >= 100 and counts.max() <= 200
    with pytest.raises(InputError):
        world.generate_scenarios(5, seed=0, obstacles=3, density=0.1)


def test_guarantee_path_matters_in_dense_worlds():
    # free cells stop percolating (26-neighbour site percolation) only near 90 % occupancy:
    # at 80 % some scenarios are unsolvable without the guarantee and none is with it
    # (checked by BFS independently of scipy's labels).
    loose = world.generate_scenarios(100, seed=5, obstacles=0, density=0.8, guarantee_path=False)
    solvable = [bfs_connected(loose.occupancy[i], loose.start[i], loose.target[i]) for i in range(100)]
    assert not all(solvable)
    assert np.array_equal(world.is_solvable(loose.occupancy, loose.start, loose.target), solvable)
    tight = world.generate_scenarios(30, seed=5, obstacles=0, density=0.8, guarantee_path=True)
    assert all(bfs_connected(tight.occupancy[i], tight.start[i], tight.target[i]) for i in range(30))


def test_boxes_are_axis_aligned_boxes():
    sc = world.generate_scenarios(20, seed=2, obstacles=0, boxes=1, box_size=(2, 3))
    for occ in sc.occupancy:
        idx = np.argwhere(occ)
        lo, hi = idx.min(axis=0), idx.max(axis=0)
        assert np.all((hi - lo + 1 >= 2) & (hi - lo + 1 <= 3))
        assert occ[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1].all()
        assert occ.sum() == np.prod(hi - lo + 1)


def test_room_world_has_walls_with_doorways_and_is_solvable():
    sc = world.room_world(40, seed=1, walls=1, doors_per_wall=1, door_width=2, door_height=2)
    for i, occ in enumerate(sc.occupancy):
        full_x = [c for c in range(10) if occ[c].sum() == 100 - 4]
        full_y = [c for c in range(10) if occ[:, c].sum() == 100 - 4]
        assert len(full_x) + len(full_y) == 1  # one wall with one 2 x 2 doorway
        assert occ.sum() == 96
        assert bfs_connected(occ, sc.start[i], sc.target[i])
    a = world.room_world(10, seed=1)
    b = world.room_world(10, seed=1)
    assert np.array_equal(a.occupancy, b.occupancy)


def test_scenarios_indexing_and_len():
    sc = world.generate_scenarios(10, seed=0)
    assert len(sc) == 10
    one = sc[3]
    assert len(one) == 1 and np.array_equal(one.start[0], sc.start[3])
    assert len(sc[2:5]) == 3 and len(sc[sc.distance > 3]) == int((sc.distance > 3).sum())
    assert np.array_equal(sc[-1].target[0], sc.target[9])
    both = Scenarios.concatenate([sc[:4], sc[4:]])
    assert np.array_equal(both.occupancy, sc.occupancy)


# --- encoding, actions, masks, solvability -------------------------------------------------
def test_encoding_values():
    occ = np.zeros((2, 4, 4, 4), dtype=bool)
    occ[0, 1, 2, 3] = True
    occ[1, 0, 0, 0] = True
    target = np.array([[3, 3, 3], [1, 1, 1]])
    uav_cell = np.array([[0, 0, 0], [2, 1, 0]])
    enc = world.encode(occ, target, uav_cell)
    assert enc.dtype == np.float32 and enc.shape == (2, 4, 4, 4)
    assert enc[0, 1, 2, 3] == -10 and enc[0, 3, 3, 3] == 10 and enc[0, 0, 0, 0] == 1
    assert enc[1, 0, 0, 0] == -10 and enc[1, 1, 1, 1] == 10 and enc[1, 2, 1, 0] == 1
    assert np.count_nonzero(enc) == 6
    assert set(np.unique(enc)) == {-10.0, 0.0, 1.0, 10.0}
    with pytest.raises(InputError):
        world.encode(occ, np.array([[4, 0, 0], [0, 0, 0]]), uav_cell)


def test_actions_are_the_26_neighbour_offsets_in_lexicographic_order():
    assert ACTIONS.shape == (26, 3)
    assert set(np.unique(ACTIONS)) == {-1, 0, 1}
    assert len({tuple(a) for a in ACTIONS}) == 26
    assert not np.any(np.all(ACTIONS == 0, axis=1))
    assert [tuple(a) for a in ACTIONS] == sorted(tuple(a) for a in ACTIONS)


def test_is_solvable_matches_bfs():
    sc = world.generate_scenarios(60, seed=21, obstacles=0, density=(0.6, 0.9), guarantee_path=False)
    fast = world.is_solvable(sc.occupancy, sc.start, sc.target)
    slow = [bfs_connected(sc.occupancy[i], sc.start[i], sc.target[i]) for i in range(60)]
    assert np.array_equal(fast, slow) and 0 < sum(slow) < 60


# --- scenario files ----------------------------------------------------------------------
def test_scenario_file_round_trip(tmp_path):
    sc = world.generate_scenarios(12, seed=4, boxes=2)
    path = tmp_path / "worlds.npz"
    world.save_scenario_file(path, sc)
    back = world.load_scenario_file(path)
    for field in ("occupancy", "start", "target"):
        assert np.array_equal(getattr(back, field), getattr(sc, field))
    assert np.load(path)["grids"].dtype == np.int8


def _good_arrays():
    grids = np.zeros((2, 5, 5, 5), dtype=np.int8)
    grids[:, 2, 2, 2] = 1
    return dict(grids=grids, starts=np.array([[0, 0, 0], [1, 1, 1]]), targets=np.array([[4, 4, 4], [3, 3, 3]]))


@pytest.mark.parametrize(
    "mutate, fragment",
    [
        (lambda d: d.pop("targets"), "missing array 'targets'"),
        (lambda d: d.update(grids=d["grids"].astype(float)), "integer"),
        (lambda d: d.update(starts=np.array([[0, 0, np.nan], [1, 1, 1]])), "NaN"),
        (lambda d: d.update(grids=d["grids"][0]), "shape"),
        (lambda d: d.update(grids=np.zeros((2, 5, 5, 4), np.int8)), "shape"),
        (lambda d: d.update(starts=np.zeros((3, 3), int)), "shape"),
        (lambda d: d.update(targets=np.zeros((2, 2), int)), "shape"),
        (lambda d: d["grids"].__setitem__((0, 0, 0, 1), 2), "values must be 0"),
        (lambda d: d["starts"].__setitem__((1, 2), 5), "outside"),
        (lambda d: d["targets"].__setitem__((0, 0), -1), "outside"),
        (lambda d: d["starts"].__setitem__(0, [2, 2, 2]), "obstacle"),
        (lambda d: d["targets"].__setitem__(1, [2, 2, 2]), "obstacle"),
        (lambda d: d["targets"].__setitem__(1, [1, 1, 1]), "start equals target"),
    ],
)
def test_scenario_file_rejects_bad_content(tmp_path, mutate, fragment):
    arrays = _good_arrays()
    path = tmp_path / "good.npz"
    np.savez(path, **arrays)
    world.load_scenario_file(path)  # the unmutated file is fine
    mutate(arrays)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(InputError, match=fragment) as info:
        world.load_scenario_file(bad)
    assert "\n" not in str(info.value)


def test_scenario_file_rejects_unreadable_files(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip archive at all")
    with pytest.raises(InputError, match="readable"):
        world.load_scenario_file(junk)
    with pytest.raises(InputError, match="no such file"):
        world.load_scenario_file(tmp_path / "missing.npz")
    objects = tmp_path / "objects.npz"
    np.savez(objects, grids=np.array([None, 1], dtype=object), starts=np.zeros((1, 3), int),
             targets=np.ones((1, 3), int))
    with pytest.raises(InputError, match="objects.npz: cannot read"):
        world.load_scenario_file(objects)
    plain = tmp_path / "plain.npy"
    np.save(plain, np.zeros(3))
    with pytest.raises(InputError):
        world.load_scenario_file(plain)


# --- collision test ------------------------------------------------------------------------
def line(a, b, n=20):
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


def test_segment_through_obstacle_caught_parallel_one_beside_not():
    occ = np.zeros((1, 10, 10, 10), dtype=bool)
    occ[0, 2, 0, 0] = True
    through = line((0, 0, 0), (4, 0, 0))
    beside = line((0, 1, 0), (4, 1, 0))  # runs through the free cells (i, 1, 0)
    near_inside = line((0, 0.45, 0), (4, 0.45, 0))  # still inside the row y = 0
    near_outside = line((0, 0.55, 0), (4, 0.55, 0))  # already in the row y = 1
    pos = np.stack([through, beside, near_inside, near_outside])
    got = world.trajectory_collides(np.repeat(occ, 4, axis=0), pos)
    assert got.tolist() == [True, False, True, False]
    # only two points, the obstacle lies strictly between them: exact traversal still sees it
    assert world.trajectory_collides(occ, np.array([[[0.0, 0, 0], [4.0, 0, 0]]]))[0]


def test_diagonal_grazing_edges_and_corners():
    occ = np.zeros((1, 10, 10, 10), dtype=bool)
    occ[0, 1, 0, 0] = True
    occ[0, 0, 1, 0] = True
    diag = np.array([[[0.0, 0, 0], [1.0, 1.0, 0]]])  # through the shared edge of both obstacles
    assert not world.trajectory_collides(occ, diag)[0]  # default: grazing is not entering
    assert world.trajectory_collides(occ, diag, touching=True)[0]
    noisy = np.array([[[0.0, 0, 0], [1.0, 1.0 + 1e-9, 0]]])  # float noise: a 1e-9 sliver in (0,1,0)
    assert not world.trajectory_collides(occ, noisy)[0]  # below tol = 1e-6 cells
    assert world.trajectory_collides(occ, noisy, tol=1e-12)[0]
    into = np.array([[[0.0, 0, 0], [1.0, 0.9, 0]]])  # crosses x = 0.5 at y = 0.45: enters (1,0,0)
    assert world.trajectory_collides(occ, into)[0]
    occ3 = np.zeros((1, 10, 10, 10), dtype=bool)
    occ3[0, 1, 0, 0] = True
    diag3 = np.array([[[0.0, 0, 0], [1.0, 1.0, 1.0]]])  # touches (1, 0, 0) only at a corner point
    assert not world.trajectory_collides(occ3, diag3)[0]
    assert world.trajectory_collides(occ3, diag3, touching=True)[0]
    assert {tuple(c) for c in world.cells_visited(diag[0])} == {(0, 0, 0), (1, 1, 0)}
    assert {tuple(c) for c in world.cells_visited(diag[0], touching=True)} == {
        (0, 0, 0), (1, 1, 0), (1, 0, 0), (0, 1, 0)}
    assert len(world.cells_visited(diag3[0], touching=True)) == 8


def test_leaving_the_grid_is_a_collision():
    occ = np.zeros((4, 10, 10, 10), dtype=bool)
    pos = np.stack([
        line((0, 0, 0), (-1, 0, 0), 3),  # leaves through the x = -0.5 face
        line((0, 0, 0), (-0.4, 0, 0), 3),  # stays inside cell (0, 0, 0)
        line((9, 5, 5), (9, 5, 9.6), 3),  # leaves through the bottom (z down) face
        np.array([[5.0, 5, 5], [5.0, 5, 20.0], [5.0, 5, 5]]),  # out and back between samples
    ])
    assert world.trajectory_collides(occ, pos).tolist() == [True, False, True, True]


def test_cells_visited_matches_dense_sampling_and_order():
    rng = np.random.default_rng(7)
    for _ in range(20):
        pts = rng.uniform(-1.0, 6.0, size=(4, 3))
        exact = world.cells_visited(pts)
        assert {tuple(c) for c in exact} == sampled_cells(pts)
        one = world.cells_visited(pts[:2])  # a single segment never revisits a cell
        assert np.all(np.abs(np.diff(one, axis=0)).max(axis=1) == 1)  # a connected walk
    stay = world.cells_visited(np.array([[2.2, 3.0, 4.4]]))
    assert stay.tolist() == [[2, 3, 4]]
    scaled = world.cells_visited(np.array([[0.0, 0, 0], [1.0, 0, 0]]), cell_size=0.5)
    assert scaled.tolist() == [[0, 0, 0], [1, 0, 0], [2, 0, 0]]


def test_collision_batched_equals_one_at_a_time_and_sampling():
    rng = np.random.default_rng(3)
    b, t = 60, 12
    occ = rng.random((b, 10, 10, 10)) < 0.15
    start = rng.uniform(0, 9, size=(b, 1, 3))
    pos = start + np.cumsum(rng.uniform(-0.8, 0.8, size=(b, t, 3)), axis=1)
    pos[0] = np.linspace([0.0, 0, 0], [9.0, 9, 9], t)  # long segments: several crossings each
    batched = world.trajectory_collides(occ, pos)
    single = [world.trajectory_collides(occ[i:i + 1], pos[i:i + 1])[0] for i in range(b)]
    assert np.array_equal(batched, single)
    for mode in (False, True):
        assert np.array_equal(world.trajectory_collides(occ, pos, touching=mode),
                              [world.trajectory_collides(occ[i:i + 1], pos[i:i + 1], touching=mode)[0]
                               for i in range(b)])
    reference = []
    for i in range(b):
        cells = sampled_cells(pos[i], per_segment=2000)
        reference.append(any(not all(0 <= v < 10 for v in c) or occ[i][c] for c in cells))
    assert np.array_equal(batched, reference)
    assert 0 < batched.sum() < b


def test_collision_rejects_bad_input():
    occ = np.zeros((2, 10, 10, 10), dtype=bool)
    with pytest.raises(InputError, match="shape"):
        world.trajectory_collides(occ, np.zeros((3, 5, 3)))
    bad = np.zeros((2, 5, 3))
    bad[1, 2, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        world.trajectory_collides(occ, bad)
