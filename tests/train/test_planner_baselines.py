"""Classical baselines against brute force on tiny grids, against pathfinding3d, and flown by the
lower level."""

import itertools

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from train.planning_baselines import (
    PLANNERS,
    astar,
    densify,
    dstar_lite,
    fly_paths,
    line_of_sight,
    maze_route,
    path_length,
    plan,
    theta_star,
    voronoi_cells,
    voronoi_roadmap,
)
from uav.errors import InputError
from uav.moves import safe_action_mask
from uav.world import ACTIONS, generate_scenarios

N = 5


def brute_force(occ):
    """All-pairs shortest move lengths and move counts on the no-corner-cutting graph, built
    cell by cell from safe_action_mask (independent of the planners' own neighbour code)."""
    n = occ.shape[0]
    cells = np.array(list(itertools.product(range(n), repeat=3)))
    mask = safe_action_mask(np.broadcast_to(occ, (len(cells),) + occ.shape), cells)
    free = ~occ[cells[:, 0], cells[:, 1], cells[:, 2]]
    rows, cols, w = [], [], []
    for i, c in enumerate(cells):
        if not free[i]:
            continue
        for a in np.flatnonzero(mask[i]):
            d = c + ACTIONS[a]
            rows.append(i)
            cols.append(np.ravel_multi_index(tuple(d), occ.shape))
            w.append(np.linalg.norm(ACTIONS[a]))
    graph = csr_matrix((w, (rows, cols)), shape=(len(cells),) * 2)
    hops = csr_matrix((np.ones(len(w)), (rows, cols)), shape=(len(cells),) * 2)
    return shortest_path(graph, directed=True), shortest_path(hops, directed=True, unweighted=True)


def idx(c):
    return np.ravel_multi_index(tuple(c), (N, N, N))


def valid_grid_path(occ, path, s, t):
    assert tuple(path[0]) == tuple(s) and tuple(path[-1]) == tuple(t)
    for a, b in zip(path[:-1], path[1:]):
        move = b - a
        k = np.flatnonzero(np.all(ACTIONS == move, axis=1))
        assert k.size == 1, f"{a} -> {b} is not a neighbour move"
        assert safe_action_mask(occ[None], a[None])[0, k[0]], f"{a} -> {b} cuts a corner or hits an obstacle"


@pytest.fixture(scope="module")
def tiny():
    sc = generate_scenarios(30, seed=11, size=N, obstacles=(0, 45), guarantee_path=False)
    # seal the first 8 worlds with a wall x = 2 between start and target: unreachable
    sc.occupancy[:8, 2] = True
    sc.start[:8, 0], sc.target[:8, 0] = 0, 4
    rows = np.arange(8)
    sc.occupancy[rows, 0, sc.start[:8, 1], sc.start[:8, 2]] = False
    sc.occupancy[rows, 4, sc.target[:8, 1], sc.target[:8, 2]] = False
    return sc, [brute_force(sc.occupancy[i]) for i in range(len(sc))]


def test_astar_dstar_maze_match_brute_force(tiny):
    sc, bf = tiny
    reachable = 0
    for i in range(len(sc)):
        occ, s, t = sc.occupancy[i], sc.start[i], sc.target[i]
        dist, hops = bf[i]
        best, fewest = dist[idx(s), idx(t)], hops[idx(s), idx(t)]
        pa, pd, pm = astar(occ, s, t), dstar_lite(occ, s, t), maze_route(occ, s, t)
        if not np.isfinite(best):
            assert pa is None and pd is None and pm is None
            continue
        reachable += 1
        for p in (pa, pd, pm):
            valid_grid_path(occ, p, s, t)
        assert path_length(pa) == pytest.approx(best, abs=1e-9)
        assert path_length(pd) == pytest.approx(best, abs=1e-9)
        assert len(pm) - 1 == fewest  # Lee's wavefront gives the fewest moves
    assert 10 <= reachable < len(sc)  # both cases exercised


def test_theta_star_is_any_angle_and_never_longer_than_astar(tiny):
    sc, bf = tiny
    for i in range(len(sc)):
        occ, s, t = sc.occupancy[i], sc.start[i], sc.target[i]
        p = theta_star(occ, s, t)
        best = bf[i][0][idx(s), idx(t)]
        if not np.isfinite(best):
            assert p is None
            continue
        assert tuple(p[0]) == tuple(s) and tuple(p[-1]) == tuple(t)
        assert all(line_of_sight(occ, a, b) for a, b in zip(p[:-1], p[1:]))
        assert path_length(p) <= best + 1e-9
        if line_of_sight(occ, s, t):
            assert len(p) == 2  # a clear view is one straight leg


def test_against_pathfinding3d():
    sc = generate_scenarios(40, seed=2, size=N, obstacles=(0, 40), guarantee_path=False)
    for i in range(len(sc)):
        occ, s, t = sc.occupancy[i], sc.start[i], sc.target[i]
        ours, lib = astar(occ, s, t), astar(occ, s, t, backend="pathfinding3d")
        assert (ours is None) == (lib is None)
        if ours is not None:
            assert path_length(ours) == pytest.approx(path_length(lib), abs=1e-9)
    # open grid: both Theta* give the straight leg
    occ = np.zeros((N, N, N), dtype=bool)
    for s, t in [((0, 0, 0), (4, 2, 1)), ((4, 4, 0), (0, 1, 3))]:
        a, b = theta_star(occ, s, t), theta_star(occ, s, t, backend="pathfinding3d")
        assert path_length(a) == pytest.approx(path_length(b)) == pytest.approx(np.linalg.norm(np.subtract(t, s)))


def test_voronoi_diagram_and_roadmap(tiny):
    # an open cube: the diagram holds the centre cell (equidistant from all six walls) and is
    # symmetric under the cube's reflections
    vor = voronoi_cells(np.zeros((N, N, N), dtype=bool))
    assert vor[2, 2, 2]
    np.testing.assert_array_equal(vor, vor[::-1])
    np.testing.assert_array_equal(vor, vor.transpose(1, 0, 2))
    sc, bf = tiny
    for i in range(len(sc)):
        occ, s, t = sc.occupancy[i], sc.start[i], sc.target[i]
        p = voronoi_roadmap(occ, s, t)
        if not np.isfinite(bf[i][0][idx(s), idx(t)]):
            assert p is None
            continue
        valid_grid_path(occ, p, s, t)
        assert len({tuple(c) for c in p}) == len(p)  # no loops


def test_densify_and_fly_paths():
    d = densify(np.array([[0, 0, 0], [4, 1, 0], [4, 2, 0]]))
    steps = np.linalg.norm(np.diff(d, axis=0), axis=1)
    assert steps.max() <= np.sqrt(3) + 1e-9 and len(d) == 1 + 3 + 1
    occ = np.zeros((2, N, N, N), dtype=bool)
    occ[1, 2, 0, 0] = True  # blocks the straight line in world 1
    paths = [np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]])]
    res = fly_paths(occ, paths)
    assert res.reached.tolist() == [True, False] and res.collided.tolist() == [False, True]
    assert res.waypoints.tolist() == [2, 2]
    assert 2 * 894.0 < res.thrust_cost[0] < 2 * 894.08 * 1.05


@pytest.mark.parametrize("name", PLANNERS)
def test_every_planner_flies_thesis_worlds_without_collision(name):
    sc = generate_scenarios(8, seed=4, size=8, obstacles=(0, 25))
    paths = [plan(name, sc.occupancy[i], sc.start[i], sc.target[i]) for i in range(len(sc))]
    res = fly_paths(sc.occupancy, paths)
    assert res.reached.all() and not res.collided.any()


def test_bad_input():
    occ = np.zeros((N, N, N), dtype=bool)
    occ[1, 1, 1] = True
    with pytest.raises(InputError):
        astar(occ, (1, 1, 1), (0, 0, 0))
    with pytest.raises(InputError):
        plan("nope", occ, (0, 0, 0), (2, 2, 2))
    with pytest.raises(InputError):
        astar(occ[0], (0, 0, 0), (2, 2, 2))


def test_baselines_list_heading_next_to_astar_and_astar_solves_every_family():
    from train.planning_baselines import BASELINES, Q_RULES
    from uav.world_families import FAMILIES, family_scenarios

    assert BASELINES[:2] == ("astar", "heading") and set(BASELINES) == set(PLANNERS) | set(Q_RULES)
    with pytest.raises(InputError):
        plan("heading", np.zeros((4, 4, 4), dtype=bool), (0, 0, 0), (3, 3, 3))  # not a plan-then-fly planner
    for family in FAMILIES:  # the families' guarantee: a path of legal moves exists, A* finds it
        sc = family_scenarios(family, 4, seed=21)
        for occ, s, t in zip(sc.occupancy, sc.start, sc.target):
            path = plan("astar", occ, s, t, fallback=False)
            assert path is not None and tuple(path[0]) == tuple(s) and tuple(path[-1]) == tuple(t)


def test_distance_field_counts_moves_without_corner_cutting():
    from train.planning_baselines import distance_field

    occ = np.zeros((5, 5, 5), dtype=bool)
    d = distance_field(occ, (0, 0, 0))
    cells = np.indices(occ.shape).reshape(3, -1).T
    assert np.array_equal(d.reshape(-1), cells.max(axis=1))  # empty grid: the Chebyshev distance
    # a wall at x = 2 with one hole at (2, 2, 2): no diagonal squeezes through the hole
    occ[2] = True
    occ[2, 2, 2] = False
    d, cut = distance_field(occ, (0, 2, 2)), distance_field(occ, (0, 2, 2), corner_cutting=True)
    assert d[2, 2, 2] == 2 and d[3, 3, 3] == 4 and cut[3, 3, 3] == 3  # through the hole straight, then diagonal
    assert d[2, 0, 0] == -1 and cut[2, 0, 0] == -1  # obstacles are unreachable
    assert np.all((cut <= d) | (d < 0))
