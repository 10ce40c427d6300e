"""A sweep on a 2-node Ray cluster on this machine (ray.cluster_utils.Cluster): the worker node
is killed as soon as the first trial's result has arrived, while the other trials run or wait;
Ray retries the lost tasks on the remaining node and every trial completes."""

import json

import pytest
import typer.main

from edgeflight_cli.main import app
from edgeflight_cli.sweep.driver import run_sweep
from edgeflight_cli.sweep.runner import RESULT
from edgeflight_cli.sweep.spec import parse_spec

ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")
ROOT = typer.main.get_command(app)


def test_killing_a_node_mid_sweep_still_completes_every_trial(tmp_path):
    if ray.is_initialized():
        ray.shutdown()
    cluster = cluster_utils.Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    worker = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, log_to_driver=False, configure_logging=False)
    try:
        assert ray.cluster_resources()["CPU"] == 2
        spec = parse_spec({"command": "eval planner", "args": {"scenarios": 3},
                           "grid": {"planner": ["astar", "theta"]}, "seeds": [1, 2], "max_retries": 3,
                           "out": str(tmp_path / "sw")}, ROOT)
        killed = []

        def kill_worker_after_first_result(record):
            if not killed:  # the first result is written: kill the other node now, mid-sweep
                assert (tmp_path / "sw" / "trials" / record["trial"] / RESULT).is_file()
                cluster.remove_node(worker, allow_graceful=False)
                killed.append(record["trial"])

        obj = run_sweep(spec, show_progress=False, on_result=kill_worker_after_first_result)
        # removed from the cluster mid-sweep (its raylet killed, not drained); Ray's own node table
        # marks it dead only after its health-check timeout, so that table is not what this test reads
        worker_gone = worker not in cluster.worker_nodes
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert killed and worker_gone
    assert obj["counts"] == {"trials": 4, "ok": 4, "failed": 0, "resumed": 0}, [t["error"] for t in obj["trials"]]
    for t in obj["trials"]:
        saved = json.loads((tmp_path / "sw" / t["folder"] / RESULT).read_text())
        assert saved["status"] == "ok" and saved["result"]["planner"] == t["settings"]["planner"]
    starts = {t["trial"]: len((tmp_path / "sw" / t["folder"] / "attempts.log").read_text().splitlines())
              for t in obj["trials"]}
    print("starts per trial (a retried trial started more than once):", starts)
