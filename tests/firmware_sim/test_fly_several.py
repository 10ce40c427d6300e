"""`edgeflight fly --instances N`: several vehicles of one `edgeflight sitl --instances N`
fleet flying one world, one controller loop each (firmware_sim.controller.several)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from test_fly_common import write_world
from test_sitl_fleet import _free_port_run

from firmware_sim.controller.config import FlightConfig
from firmware_sim.controller.flight_log import FlightRecord
from firmware_sim.controller.mission import WorldFrame
from firmware_sim.controller.several import min_separation, vehicle_config, vehicle_world
from firmware_sim.sitl import SitlConfig
from firmware_sim.sitl.fleet import Fleet
from uav.errors import InputError


def _world() -> WorldFrame:
    occ = np.zeros((10, 10, 10), dtype=bool)
    occ[4, 1:6, 7:10] = True  # a wall across both vehicles' straight lines
    return WorldFrame(occ, np.array([2, 1, 9]), np.array([7, 1, 9]))


def _short_world() -> WorldFrame:
    occ = np.zeros((10, 10, 10), dtype=bool)
    occ[3, 0:6, 8:10] = True  # a low wall between start and target of both vehicles
    return WorldFrame(occ, np.array([2, 1, 9]), np.array([4, 1, 9]))


def test_each_vehicle_flies_the_same_grid_from_its_own_home():
    world = _world()
    w1 = vehicle_world(world, 1, 3.0)
    assert np.array_equal(w1.occupancy, world.occupancy)
    assert w1.start.tolist() == [2, 4, 9] and w1.target.tolist() == [7, 4, 9]
    # placed above homes 3 m apart (vehicle 1's home is its local origin), the grids coincide in the world frame
    g0 = world.placed(np.zeros(3)).origin
    g1 = w1.placed(np.zeros(3)).origin + np.array([0.0, 3.0, 0.0])
    assert np.allclose(g0, g1)
    with pytest.raises(InputError, match="vehicle 3"):
        vehicle_world(world, 3, 3.0)  # start at y = 10: outside the grid
    with pytest.raises(InputError, match="whole number of cells"):
        vehicle_world(world, 1, 2.5)
    blocked = world.occupancy.copy()
    blocked[2, 4, 9] = True
    with pytest.raises(InputError, match="vehicle 1"):
        vehicle_world(WorldFrame(blocked, world.start, world.target), 1, 3.0)


def test_vehicle_i_listens_on_port_plus_i_with_its_own_seed_and_folder():
    cfg = FlightConfig(world=_world(), connect="udpin://127.0.0.1:14540", seed=5, out_dir="out", instances=2)
    c1 = vehicle_config(cfg, 1)
    assert c1.connect == "udpin:127.0.0.1:14541" and c1.seed == 6 and c1.instances == 1
    assert c1.out_dir.endswith("vehicle_1") and c1.world.start.tolist() == [2, 4, 9]
    with pytest.raises(InputError, match="UDP"):
        vehicle_config(FlightConfig(world=_world(), connect="tcp://127.0.0.1:5760", instances=2), 1)
    for bad in (0, 101, 2.5):
        with pytest.raises(InputError, match="instances"):
            FlightConfig(world=_world(), instances=bad)


def test_least_separation_is_found_at_a_common_vehicle_time():
    records = [FlightRecord(), FlightRecord()]
    nan3 = (np.nan,) * 3
    for k in range(5):
        t = 0.008 * k
        records[0].add(t, "mission", (0.0, 0.0, -1.0), (0, 0, 0), None, nan3, nan3, nan3, 0.0, (0, 0, 0), [0] * 4, 1.0)
        # vehicle 1 (3 m east in the world) flies west towards vehicle 0, truth known
        records[1].add(t, "mission", (9, 9, 9), (0, 0, 0), (0.0, -0.5 * k, -1.0), nan3, nan3, nan3, 0.0, (0, 0, 0),
                       [0] * 4, 1.0)
    d, t, pair = min_separation(records, 3.0)
    assert d == pytest.approx(1.0) and t == pytest.approx(0.032) and pair == (0, 1)
    assert min_separation(records[:1], 3.0) is None


def test_fly_instances_flies_two_vehicles_of_a_fleet_in_one_world(tmp_path):
    base = _free_port_run(2)
    fleet = Fleet(SitlConfig(offboard_port=base, offboard_local_port=0, gcs_port=None, lockstep=True,
                             integrator="lie_euler", seed=1), 2).start()
    try:
        proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "fly", "--connect",
                               f"udpin://127.0.0.1:{base}", "--lockstep", "--json", "--instances", "2",
                               "--backend", "geometric", "--planner", "astar", "--scenario-file",
                               write_world(_short_world(), tmp_path / "world.npz"), "--settle", "0.5", "--no-plots",
                               "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=400)
    finally:
        fleet.stop()
    assert fleet.error is None, fleet.error
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = json.loads(proc.stdout)
    assert m["instances"] == 2 and m["reached"] and not m["collided"] and m["outcome"] == "reached"
    assert [v["instance"] for v in m["vehicles"]] == [0, 1]
    assert all(v["reached"] and v["landed"] and v["pos_err_l1_mean"] < 0.3 for v in m["vehicles"])
    # the same mission 3 m apart: they never come much closer than that, and the fleet saw no collision
    assert 2.0 < m["min_separation_m"] <= 3.5 and fleet.collisions == []
    for i in range(2):
        assert (tmp_path / "out" / f"vehicle_{i}" / "flight.tlog").stat().st_size > 0
        assert json.loads((tmp_path / "out" / f"vehicle_{i}" / "metrics.json").read_text())["reached"]
    assert "vehicle 1:" in proc.stderr  # progress per vehicle


def test_fly_instances_refuses_what_it_cannot_fly_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from edgeflight_cli.main import app

    world = write_world(_world(), tmp_path / "world.npz")
    for args, what in ((["--instances", "2", "--connect", "tcp://127.0.0.1:5760"], "UDP"),
                       (["--instances", "4"], "vehicle 3"),  # its start would be outside the grid
                       (["--instances", "2", "--instance-spacing", "2.5"], "whole number of cells"),
                       (["--instances", "0"], "instances")):
        res = CliRunner().invoke(app, ["fly", "--backend", "geometric", "--planner", "astar", "--scenario-file",
                                       world, "--out", str(tmp_path / "out"), *args])
        assert res.exit_code == 2, res.output
        lines = [line for line in res.output.splitlines() if line.strip()]
        assert lines[-1].startswith("error:") and what in lines[-1] and "Traceback" not in res.output
