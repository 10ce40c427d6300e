"""CLI contract of `edgeflight eval tracker` and `edgeflight train tracker`."""

import json
import subprocess
import sys

import numpy as np
import pytest


def run(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", *args], capture_output=True, text=True,
                          timeout=timeout)


def one_json(proc):
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_side_by_side_eval_reports_every_shape_and_metric():
    out = one_json(run("eval", "tracker", "--controller", "pid", "--controller", "geometric",
                       "--trajectories", "4", "--seed", "3", "--json"))
    assert out["trajectories"] == 4 and out["seed"] == 3
    for name in ("pid", "geometric"):
        res = out["controllers"][name]
        assert set(res) == {"line", "zshape", "spiral", "circle", "mean"}
        for key in ("pos_err_l1", "vel_err_l1", "track_time", "power", "crashed"):
            assert res["mean"][key] is not None
        assert res["mean"]["crashed"] == 0.0
    assert set(out["reduction_vs_pid"]["geometric"]) == {"pos_err_l1", "vel_err_l1", "track_time", "power"}


def test_gust_eval_reports_recovery_and_peak():
    out = one_json(run("eval", "tracker", "--controller", "geometric", "--gust", "large", "--trajectories", "4",
                       "--json"))
    assert out["controller"] == "geometric" and out["gust"] == "large"
    assert 0.0 < out["mean"]["peak_deviation"] < 1.0  # m
    assert out["mean"]["recovery_time"] > 0.0  # s


def test_reference_file_eval(tmp_path):
    t = np.arange(800) * 0.01
    u = np.clip(t / 3.0, 0, 1)
    a = u**3 * (10 - 15 * u + 6 * u**2)  # smoothstep amplitude: starts at rest
    w = 0.6  # rad/s: a figure eight at about 1.2 m/s, not one of the four training shapes
    pd = np.stack([2 * a * np.sin(w * t), a * np.sin(2 * w * t), -2 - 0.2 * a * np.sin(w * t)], axis=-1)
    path = tmp_path / "eight.npz"
    np.savez(path, t=t, pd=np.stack([pd, pd + [1.0, 0.0, 0.0]]))
    out = one_json(run("eval", "tracker", "--controller", "geometric", "--reference-file", str(path), "--json"))
    assert out["trajectories"] == 2 and set(out) >= {"user", "mean"}
    assert out["mean"]["crashed"] == 0.0 and out["mean"]["pos_err_l1"] < 0.1  # m (0.04 measured)


@pytest.mark.parametrize("args", [
    ("eval", "tracker", "--controller", "pid", "--trajectories", "6"),
    ("eval", "tracker", "--controller", "pid", "--gust", "medium", "--trajectories", "4"),
    ("eval", "tracker", "--trajectories", "4"),
    ("eval", "tracker", "--controller", "lqr", "--trajectories", "4"),
    ("eval", "tracker", "--model", "/no/such/tracker.pt", "--trajectories", "4"),
    ("train", "tracker", "--state", "huge"),
    ("train", "tracker", "--preset", "finetune"),
    ("train", "tracker", "--init-from", "artifacts/tracker.pt"),
    ("train", "tracker", "--preset", "finetune", "--init-from", "/no/such/tracker.pt"),
    ("train", "tracker", "--preset", "polish"),
    ("train", "tracker", "--preset", "join"),
    ("train", "tracker", "--preset", "refine"),
    ("train", "tracker", "--preset", "shaped"),
    ("train", "tracker", "--preset", "polish", "--init-from", "artifacts/tracker.pt",
     "--expert-gains", "25", "7", "-6", "2.54", "0.8"),
])
def test_bad_input_is_one_line_exit_2(args):
    proc = run(*args)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr


def test_corrupt_reference_file_and_checkpoint_exit_2(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"junk")
    for args in (("--controller", "pid", "--reference-file", str(bad)), ("--model", str(bad))):
        proc = run("eval", "tracker", *args, "--trajectories", "4")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr
        assert len([ln for ln in proc.stderr.splitlines() if ln.strip()]) == 1


def test_train_then_eval_the_checkpoint(tmp_path):
    ckpt = tmp_path / "t.pt"
    small = tmp_path / "small.pt"
    out = one_json(run("train", "tracker", "--preset", "ci", "--pretrain-rounds", "1", "--td3-steps", "2",
                       "--out", str(ckpt), "--strip", str(small), "--curves", str(tmp_path / "c.png"), "--json"))
    assert out["pretrain_rounds"] == 1 and out["td3_steps"] == 2
    assert (tmp_path / "c.png").stat().st_size > 1000
    assert small.stat().st_size < ckpt.stat().st_size
    res = one_json(run("eval", "tracker", "--model", str(small), "--trajectories", "4", "--json"))
    assert res["controller"] == "actor-extended" and "mean" in res


def test_robust_conditions_eval_names_its_conditions_and_degrades():
    base = one_json(run("eval", "tracker", "--controller", "geometric", "--trajectories", "4", "--json"))
    out = one_json(run("eval", "tracker", "--controller", "geometric", "--trajectories", "4", "--mismatch", "0.2",
                       "--noise", "--gust", "large", "--json"))
    assert out["conditions"] == {"mismatch": 0.2, "noise": True, "gust": "large", "motor_lag_s": [0.02, 0.05],
                                 "delay_steps": 1}
    assert out["mean"]["pos_err_l1"] > 1.5 * base["mean"]["pos_err_l1"]
    bad = run("eval", "tracker", "--controller", "geometric", "--mismatch", "1.5")
    assert bad.returncode == 2 and bad.stderr.strip().startswith("error:") and len(bad.stderr.strip().splitlines()) == 1


def test_the_cli_names_every_init_preset():
    from edgeflight_cli.tracker_cmds import INIT_PRESET_NAMES
    from train.tracker_presets import INIT_PRESETS

    assert INIT_PRESET_NAMES == tuple(INIT_PRESETS)
