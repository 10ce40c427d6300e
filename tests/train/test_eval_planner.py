"""train.eval_planner: the raw and masked decision rules under one rollout, the heading rule, the
families as tiers, and `edgeflight eval planner --policy / --planner heading / --tier FAMILY`."""

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from artifacts import shipped
from edgeflight_cli.main import app
from train.eval_planner import evaluate, heading_q_fn, policy_env_config, rollout
from train.planner_env import COLLISION, RECOVERED, SUCCESS, TIMEOUT, PlannerEnvConfig
from uav.errors import InputError
from uav.world_families import FAMILIES, family_scenarios

runner = CliRunner()


def test_raw_ends_the_flight_at_the_first_collision_masked_rejects_it():
    sc = family_scenarios("bugtrap", 30, seed=3)  # the straight line to the target hits the cup
    cfg = PlannerEnvConfig(max_failures=5)
    raw = rollout(heading_q_fn, sc, cfg, policy="raw")
    assert np.all(raw["outcome"] == COLLISION) and np.all(raw["failures"] == 1)
    assert np.all(raw["decisions"] == raw["waypoints"] + 1)  # every move flown but the last one
    masked = rollout(heading_q_fn, sc, cfg, policy="masked")
    assert not np.any(masked["outcome"] == COLLISION)  # the mask never offers the blocked move
    assert np.all(masked["outcome"] == TIMEOUT)  # and greedy heading never finds the way round
    assert policy_env_config(cfg, "raw").on_collision == "terminate"
    assert policy_env_config(cfg, "masked").on_collision == "stay"
    with pytest.raises(InputError, match="unknown policy"):
        policy_env_config(cfg, "safe")


def test_masked_recovers_where_the_q_values_point_into_an_obstacle():
    sc = family_scenarios("gaps", 20, seed=1, difficulty=0.0)  # one wall with a 4 x 4 gap

    def into_the_wall(obs, env, rows):  # heading, but the first move is always +x into whatever is there
        q = heading_q_fn(obs, env, rows)
        q[env.steps[rows] == 0, 25] = 10.0  # action 25 = (1, 1, 1)
        return q

    cfg = PlannerEnvConfig(max_failures=5)
    raw = rollout(into_the_wall, sc, cfg, policy="raw")
    masked = rollout(into_the_wall, sc, cfg, policy="masked")
    assert not np.any(raw["outcome"] == RECOVERED)  # raw never continues after a collision
    assert np.all(masked["outcome"] != COLLISION)
    assert np.all(raw["outcome"][raw["failures"] > 0] == COLLISION)


def test_heading_is_optimal_in_moves_on_empty_worlds():
    sc = family_scenarios("thesis", 100, seed=8, difficulty=0.0)
    for policy in ("raw", "masked"):
        r = rollout(heading_q_fn, sc, PlannerEnvConfig(), policy=policy)
        assert np.all(r["outcome"] == SUCCESS)
        np.testing.assert_array_equal(r["waypoints"], np.abs(sc.target - sc.start).max(axis=1))


def test_evaluate_says_which_policy_and_tier_ran():
    res = evaluate(planner="heading", policy="raw", tier="bugtrap", scenarios=8, seed=2)
    assert res["planner"] == "heading" and res["policy"] == "raw" and res["tier"] == "bugtrap"
    assert res["env"]["on_collision"] == "terminate" and res["outcomes"]["collision"] == 8
    assert res["latency_ms_p99"] >= res["latency_ms_p50"] > 0 and res["cpu_ms_p99"] >= res["cpu_ms_p50"] >= 0
    res = evaluate(model=str(shipped("planner.pt")), policy="raw", tier="maze", scenarios=6, seed=2)
    assert res["planner"] == "dqn" and res["policy"] == "raw" and sum(res["outcomes"].values()) == 6
    assert res["outcomes"]["recovered"] == 0
    res = evaluate(planner="astar", tier="rooms", scenarios=6, seed=2)
    assert res["policy"] is None and res["success_rate"] == 1.0
    with pytest.raises(InputError, match="unknown tier"):
        evaluate(planner="astar", tier="caves", scenarios=2)
    with pytest.raises(InputError, match="unknown policy"):
        evaluate(planner="heading", policy="soft", scenarios=2)


@pytest.mark.parametrize("family", FAMILIES)
def test_cli_tier_takes_every_family(family):
    res = runner.invoke(app, ["eval", "planner", "--planner", "heading", "--tier", family, "--scenarios", "3",
                              "--policy", "raw", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["tier"] == family and out["policy"] == "raw" and out["scenarios"] == 3


def test_cli_bad_policy_is_one_line_exit_2():
    proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "eval", "planner", "--policy", "greedy"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "policy" in lines[0]


def test_evaluation_uses_the_trajectory_weights_the_checkpoint_was_trained_with():
    from train.eval_planner import env_config_of
    from uav.trajectory import DEFAULT_Q, gains_data

    gains = gains_data(Q=2.0 * np.asarray(DEFAULT_Q), source="ga")
    cfg = env_config_of({"meta": {"env_config": {"reward": "thrust", "gains": gains}}})
    assert cfg.gains == gains
    assert env_config_of({"meta": {"env_config": {"reward": "thrust"}}}).gains is None
