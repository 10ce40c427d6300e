"""Sweeps on a real local Ray (2 CPUs): six short trials complete (and are skipped on a rerun),
a failing trial is reported while the others finish, and a sharded evaluation (planner and
tracker) gives the same metrics as one process."""

import json

import pytest
import typer.main

from edgeflight_cli.main import app
from edgeflight_cli.sweep.driver import run_sweep
from edgeflight_cli.sweep.runner import start_ray
from edgeflight_cli.sweep.spec import parse_spec

ray = pytest.importorskip("ray")
ROOT = typer.main.get_command(app)


@pytest.fixture(scope="module")
def local_ray():
    if ray.is_initialized():
        ray.shutdown()
    start_ray(None, 2)  # local Ray on 2 CPUs (tried again if a busy machine makes it miss Ray's start window)
    yield
    ray.shutdown()


def test_six_trials_complete_and_a_rerun_skips_them(local_ray, tmp_path):
    spec = parse_spec({"command": "eval planner", "args": {"scenarios": 3}, "grid": {"planner": ["astar", "theta"]},
                       "seeds": [1, 2, 3], "out": str(tmp_path / "sw")}, ROOT)
    obj = run_sweep(spec, show_progress=False)
    assert obj["engine"] == "ray"
    assert obj["counts"] == {"trials": 6, "ok": 6, "failed": 0, "resumed": 0}
    assert [(t["settings"]["planner"], t["seed"]) for t in obj["trials"]] == [
        (p, s) for p in ("astar", "theta") for s in (1, 2, 3)]
    for t in obj["trials"]:
        assert t["result"]["planner"] == t["settings"]["planner"] and t["result"]["seed"] == t["seed"]
        assert t["result"]["scenarios"] == 3
    astar = obj["summary"][0]
    assert astar["settings"] == {"planner": "astar"}
    sr = astar["metrics"]["success_rate"]
    assert sr["n"] == 3 and sr["seeds"] == [1, 2, 3] and sr["ci95"][0] <= sr["iqm"] <= sr["ci95"][1]
    assert {"sweep.json", "sweep.md", "sweep.png", "trials"} <= {p.name for p in (tmp_path / "sw").iterdir()}
    assert json.loads((tmp_path / "sw" / "sweep.json").read_text())["counts"]["ok"] == 6

    again = run_sweep(spec, show_progress=False)  # resumed: nothing runs, the same results
    assert again["counts"]["resumed"] == 6 and again["timing"]["ray_start_s"] is None
    assert [t["result"] for t in again["trials"]] == [t["result"] for t in obj["trials"]]


def test_a_failing_trial_is_reported_and_the_rest_finish(local_ray, tmp_path):
    spec = parse_spec({"command": "eval planner", "args": {"scenarios": 3},
                       "grid": {"planner": ["astar", "theta", "nonexistent", "maze", "dstar", "voronoi"]},
                       "seeds": [4], "out": str(tmp_path / "sw")}, ROOT)
    obj = run_sweep(spec, show_progress=False)
    assert obj["counts"]["trials"] == 6 and obj["counts"]["ok"] == 5 and obj["counts"]["failed"] == 1
    bad = [t for t in obj["trials"] if t["status"] == "failed"]
    assert bad[0]["settings"]["planner"] == "nonexistent" and "nonexistent" in bad[0]["error"]
    assert all(t["result"]["success_rate"] >= 0 for t in obj["trials"] if t["status"] == "ok")
    assert "nonexistent" in (tmp_path / "sw" / "sweep.md").read_text()


def test_sharded_planner_evaluation_equals_one_process(local_ray):
    from edgeflight_cli.sweep.shard import TIMING_KEYS, evaluate_planner
    from train.eval_planner import evaluate

    ref = evaluate(planner="astar", scenarios=24, seed=5)
    got = evaluate_planner("astar", scenarios=24, seed=5, workers=2)
    assert got["workers"] == 2
    drop = set(TIMING_KEYS) | {"workers"}
    assert {k: v for k, v in got.items() if k not in drop} == {k: v for k, v in ref.items() if k not in drop}


def test_eval_planner_workers_gives_the_one_process_metrics(local_ray, capsys):
    from edgeflight_cli.main import run
    from edgeflight_cli.sweep.shard import TIMING_KEYS

    args = ["eval", "planner", "--planner", "astar", "--scenarios", "16", "--seed", "3", "--json"]
    assert run(args) == 0
    one = json.loads(capsys.readouterr().out)
    assert run(args + ["--workers", "2"]) == 0
    two = json.loads(capsys.readouterr().out)
    assert two["workers"] == 2
    drop = set(TIMING_KEYS) | {"workers"}
    assert {k: v for k, v in two.items() if k not in drop} == {k: v for k, v in one.items() if k not in drop}
    assert run(["eval", "planner", "--scenarios", "4", "--workers", "2"]) == 2  # the DQN: refused in one line
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--workers" in err[0]


def test_eval_tracker_workers_gives_the_one_process_metrics(local_ray, capsys):
    from edgeflight_cli.main import run

    args = ["eval", "tracker", "--controller", "pid", "--controller", "geometric", "--trajectories", "8",
            "--mismatch", "0.2", "--noise", "--gust", "large", "--seed", "3", "--json"]
    assert run(args) == 0
    one = json.loads(capsys.readouterr().out)
    assert run(args + ["--workers", "2"]) == 0
    two = json.loads(capsys.readouterr().out)
    assert (one["workers"], two["workers"]) == (1, 2)
    one.pop("workers"), two.pop("workers")
    assert two == one
