"""Benchmark of the export stage: what int16 quantization loses, sizes, cross-checks, speed.

For the tracker actor (36 and 42 inputs) and the planner (default preset; thesis preset with
--thesis) it runs the whole `edgeflight export` job and records: sizes (float32 vs int16),
output error against the float network (real units and LSB), greedy-action agreement
(planner) and applied-command error (tracker), saturation counts, ONNX vs torch, QDQ vs
golden, C kernel vs golden (bit-exact count), golden-model latency at batch 1 and throughput.
With a trained checkpoint (artifacts/planner.pt, artifacts/tracker.pt, or --planner/--tracker)
it also flies both the float and the int16 model closed loop (tracker: `uav.rollout` on test
references; planner: train.eval_planner's rollout on tier `thesis`) and reports the
closed-loop difference between them. Without one it uses randomly initialised networks of
the trainers' shapes and says so (closed-loop rows are then skipped: a random actor only
crashes). Writes benchmarks/results/export_summary.{json,md} (+ export_closed_loop.*).
--quick: 128 calibration samples, 2 flights per shape, 20 planner scenarios, written to
benchmarks/results/quick/.

Export memory (benchmarks/results/export_memory.{json,md}): `export_checkpoint` of the planner
checkpoint with its default calibration (synthetic scenarios, 512 samples; --memory-samples
512,1000 adds the 1000 of bench_hls4ml.py), every format, in a fresh process each: peak resident memory of that process
(getrusage ru_maxrss; the gcc it starts for the C check is a separate process), the resident
memory after its imports, wall and CPU time. `--only memory` runs just this part.

    .venv/bin/python benchmarks/bench_export.py [--thesis] [--tracker CKPT] [--planner CKPT] [--quick]
                                                [--only memory] [--memory-samples 512]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from export.golden import GoldenModel  # noqa: E402
from export.pipeline import export_checkpoint  # noqa: E402
from train.checkpoint import save_checkpoint  # noqa: E402

import _results  # noqa: E402
from _results import best_rate, write  # noqa: E402

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"


def random_tracker(path: Path, extended: bool) -> Path:
    from train.td3 import KIND, Actor, actor_config
    from uav.dynamics import QuadrotorParams

    dim = 42 if extended else 36
    torch.manual_seed(dim)
    actor = Actor(dim)
    return save_checkpoint(path, KIND, actor_config(dim, extended, (64, 128, 128), QuadrotorParams(), 0.01),
                           actor.folded_state_dict(), meta={"note": "random init"})


def random_planner(path: Path, preset: str) -> Path:
    from train.dqn import KIND, QNetwork, network_config

    torch.manual_seed(1)
    cfg = network_config(preset, 10)
    net = QNetwork(cfg)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm3d):  # non-trivial statistics, as after training
                m.running_mean.normal_(0, 0.3)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0, 0.1)
    return save_checkpoint(path, KIND, cfg, net.eval().state_dict(), meta={"note": "random init"})


def c_rate(bundle, codes: dict, out_dir: Path) -> float:
    """Inferences/s of the compiled C driver (gcc -O2) on `codes`, process start included."""
    import shutil

    from export.c_export import c_identifier, compile_c, run_c, write_c

    if shutil.which("gcc") is None:
        return float("nan")
    write_c(bundle, out_dir)
    exe = compile_c(out_dir, c_identifier(bundle.name))
    n = next(iter(codes.values())).shape[0]
    t0 = time.perf_counter()
    run_c(exe, bundle, codes)
    return n / (time.perf_counter() - t0)


def row_for(label: str, source: str, ckpt: Path, work: Path, samples: int) -> dict:
    t0 = time.perf_counter()
    s = export_checkpoint(ckpt, work / label, samples=samples)
    wall = time.perf_counter() - t0
    model = GoldenModel.load(s["bundle"])
    name, err = next(iter(s["error"].items()))
    one = {it["name"]: np.zeros((1, *it["shape"]), dtype=np.int16) for it in model.bundle.inputs}
    lat = best_rate(lambda: model.run_codes(one), 1, min_time=0.3)
    # throughput and C-rate samples sized by the model's work: up to 256 (2000) samples, about
    # 2e8 (4e9) multiply-accumulates per call, so a deep planner costs seconds here, not minutes
    batch = int(min(256, max(4, 2e8 // max(s["macs"], 1))))
    big = {k: np.repeat(v, batch, axis=0) for k, v in one.items()}
    thr = best_rate(lambda: model.run_codes(big), batch, min_time=0.3, repeats=3)
    rng = np.random.default_rng(0)
    n_c = int(min(2000, max(16, 4e9 // max(s["macs"], 1))))
    codes = {it["name"]: rng.integers(-32768, 32768, (n_c, *it["shape"])) for it in model.bundle.inputs}
    row = {
        "model": label, "weights": source, "calibration": s["calibration"], "params": s["params"], "macs": s["macs"],
        "float32_bytes": s["float32_bytes"], "int16_payload_bytes": s["int16_payload_bytes"],
        "bundle_bytes": s["bundle_bytes"], "output_lsb": err["lsb"], "max_abs_error": err["max_abs_error"],
        "mean_abs_error": err["mean_abs_error"], "max_error_lsb": err["max_error_lsb"],
        "mean_error_lsb": err["mean_error_lsb"], "relative_max_error": err["relative_max_error"],
        "greedy_agreement": err.get("greedy_action_agreement", ""),
        "command_error_of_range": err.get("command_max_error_of_range", ""),
        "saturated_calib": s["saturation"]["calibration"]["total"], "saturated_eval": s["saturation"]["eval"]["total"],
        "saturated_extreme_codes": s["saturation"]["extreme_codes"]["total"],
        "c_vectors": s["c"].get("vectors", 0), "c_mismatches": s["c"].get("mismatches", ""),
        "onnx_vs_torch": s["onnx"]["vs_torch_max_abs"], "qdq_vs_golden_max_lsb": s["qdq"]["vs_golden_max_lsb"],
        "qdq_vs_golden_mean_lsb": s["qdq"]["vs_golden_mean_lsb"],
        "golden_latency_us_b1": 1e6 / lat["best_per_s"], "golden_batch": batch,
        "golden_per_s_batched": thr["best_per_s"],
        "c_per_s": c_rate(model.bundle, codes, work / f"{label}_crate"), "export_wall_s": wall,
        "notes": "; ".join(s["notes"]),
    }
    return row, s


# run in a fresh interpreter: the peak resident memory of the export alone (imports included)
MEMORY_CHILD = """
import json, resource, sys, time
import torch
torch.set_num_threads(1)
from export.pipeline import export_checkpoint
def rss_mib():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
base, t0, c0 = rss_mib(), time.perf_counter(), time.process_time()
s = export_checkpoint(sys.argv[1], sys.argv[2], samples=int(sys.argv[3]))
print(json.dumps({"peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "rss_after_imports_mib": base, "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                  "calibration_samples": s["calibration_samples"], "eval_samples": s["eval_samples"],
                  "layers": len(s["inspect"]["layers"]), "bundle_bytes": s["bundle_bytes"],
                  "c_mismatches": s["c"].get("mismatches"), "qdq_vs_golden_max_lsb": s["qdq"]["vs_golden_max_lsb"]}))
"""


def export_memory(ckpt: Path, label: str, work: Path, samples: tuple = (512,)) -> list[dict]:
    """Peak resident memory of `export_checkpoint(ckpt)` (every format) in a fresh process."""
    root = Path(__file__).resolve().parent.parent
    rows = []
    for n in samples:
        print(f"export memory: {label}, {n} samples", file=sys.stderr, flush=True)
        proc = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(ckpt), str(work / f"mem_{label}_{n}"), str(n)],
                              capture_output=True, text=True, cwd=root,
                              env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
        if proc.returncode != 0:
            raise RuntimeError(f"export of {ckpt} failed: {proc.stderr.strip().splitlines()[-1:]}")
        rows.append({"model": label, "samples": n, **json.loads(proc.stdout.strip().splitlines()[-1])})
    return rows


def write_memory(rows: list[dict]) -> None:
    path = write("export_memory", "Export: peak memory of one export (fresh process)", rows,
                 [("model", "model"), ("layers", "layers"), ("samples", "samples"),
                  ("calibration_samples", "calibration"), ("eval_samples", "evaluation"),
                  ("peak_rss_mib", "peak RSS MiB"), ("rss_after_imports_mib", "RSS after imports MiB"),
                  ("wall_s", "wall s"), ("cpu_s", "CPU s"), ("c_mismatches", "C mismatches")],
                 notes="One `export_checkpoint` (ef16, onnx, qdq, c, mem) with the default calibration (synthetic "
                       "scenarios, 80 % calibrate, 20 % evaluate) per row, each in a new Python process; peak RSS "
                       "is that process's getrusage ru_maxrss (imports of numpy, torch, onnx, onnxruntime "
                       "included; the gcc of the C check is another process). The float and golden forwards "
                       "stream: a value is dropped once its last reader ran, golden runs and the per-layer error "
                       "go in batches within export.stream's memory budget.")
    print(path.read_text())


def trained_label(ckpt: Path) -> str:
    """'trained' plus what the checkpoint says about how far (phase, seconds, steps)."""
    data = torch.load(ckpt, map_location="cpu", weights_only=True)
    meta = data.get("meta", {}) if isinstance(data, dict) else {}
    st = meta.get("state", {}) if isinstance(meta.get("state"), dict) else {}
    bits = [f"{k}={st[k]}" for k in ("phase", "round", "td3_step") if k in st]
    if "trained_for_s" in meta:
        bits.append(f"{float(meta['trained_for_s']):.0f} s")
    extended = data.get("config", {}).get("input", {}).get("extended") if isinstance(data, dict) else None
    if extended is not None:
        bits.append("42 inputs" if extended else "36 inputs")
    return "trained" + (f" ({', '.join(bits)})" if bits else "")


def closed_loop_tracker(ckpt: Path, bundle_path: Path, per_shape: int, label: str = "tracker") -> list[dict]:
    from train.checkpoint import load_checkpoint
    from train.td3 import build_actor, policy_function
    from uav.controllers import PolicyController, TrackerObservation
    from uav.references import SHAPES, test_set
    from uav.rollout import evaluate

    data = load_checkpoint(ckpt, kind="tracker_actor")
    cfg = data["config"]
    net = build_actor(cfg, data["state_dict"])
    model = GoldenModel.load(bundle_path)
    full = test_set(0)
    idx = np.concatenate([np.flatnonzero(np.asarray(full.shape) == s)[:per_shape] for s in SHAPES])
    refs = full[idx] if hasattr(full, "__getitem__") else full
    ext, dt = cfg["input"]["extended"], cfg["input"]["dt"]
    rows = []
    for name, policy in (("float32 torch", policy_function(net)),
                         ("int16 golden", lambda obs: model.predict_raw({"state": obs})["action"])):
        ctrl = PolicyController(policy, TrackerObservation(extended=ext, dt=dt), name=name)
        summary, _ = evaluate(ctrl, refs, seed=0)
        m = summary["mean"]
        rows.append({"model": f"{label} ({name})", "pos_err_l1": m["pos_err_l1"], "vel_err_l1": m["vel_err_l1"],
                     "track_time": m["track_time"], "crashed": m["crashed"], "flights": len(idx)})
    base = rows[0]["pos_err_l1"]
    rows[1]["pos_err_vs_float"] = (rows[1]["pos_err_l1"] - base) / base if base else float("nan")
    return rows


class _GoldenQ(torch.nn.Module):
    """The int16 golden planner behind the QNetwork call signature (for train.eval_planner)."""

    def __init__(self, model: GoldenModel):
        super().__init__()
        self.model = model

    def forward(self, grid, state):
        q = self.model.predict({"grid": grid.numpy()[:, None].astype(np.float64), "state": state.numpy()})["q"]
        return torch.from_numpy(q.astype(np.float32))


def closed_loop_planner(ckpt: Path, bundle_path: Path, count: int) -> list[dict]:
    from train.eval_planner import env_config_of, load_planner, rollout_dqn, summarize
    from uav.world import tier_scenarios

    net, ck = load_planner(ckpt)
    sc = tier_scenarios("thesis", count, 12345)
    env_cfg = env_config_of(ck, size=sc.size, w_max=100, on_collision="stay", max_failures=5)
    rows = []
    for name, q_net in (("float32 torch", net), ("int16 golden", _GoldenQ(GoldenModel.load(bundle_path)))):
        with torch.no_grad():
            roll = rollout_dqn(q_net, sc, env_cfg, seed=0)
        m = summarize(roll["outcome"], roll["waypoints"], roll["thrust_cost"], sc.distance)
        rows.append({"model": f"planner ({name})", "success_rate": m["success_rate"],
                     "achieve_rate": m.get("achieve_rate", ""), "avg_waypoints": m.get("avg_waypoints", ""),
                     "scenarios": count})
    rows[1]["vs_float_pp"] = 100 * (rows[1]["success_rate"] - rows[0]["success_rate"])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracker", type=Path, action="append", default=None,
                    help="trained tracker checkpoint (repeatable)")
    ap.add_argument("--planner", type=Path, default=None, help="trained planner checkpoint")
    ap.add_argument("--thesis", action="store_true", help="also the thesis-size planner (random init)")
    ap.add_argument("--samples", type=int, default=512)
    ap.add_argument("--flights-per-shape", type=int, default=25)
    ap.add_argument("--scenarios", type=int, default=300)
    ap.add_argument("--quick", action="store_true",
                    help="reduced sizes (128 samples, 2 flights per shape, 20 scenarios) into results/quick/")
    ap.add_argument("--only", choices=("memory",), default=None, help="run only this part")
    ap.add_argument("--memory-samples", default="512", help="comma-separated sample counts of the memory rows")
    args = ap.parse_args()
    if args.quick:
        _results.use_quick()
        args.samples, args.flights_per_shape, args.scenarios = 128, 2, 20
    torch.set_num_threads(1)
    rows, closed = [], []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        trackers = args.tracker or ([ARTIFACTS / "tracker.pt"] if (ARTIFACTS / "tracker.pt").is_file() else [])
        planner = args.planner or (ARTIFACTS / "planner.pt" if (ARTIFACTS / "planner.pt").is_file() else None)
        mem_ckpt = planner or random_planner(work / "pd_mem.pt", "default")
        memory = export_memory(mem_ckpt, "planner" if planner else "planner-default (random init)", work,
                               (128,) if args.quick else tuple(int(v) for v in args.memory_samples.split(",")))
        write_memory(memory)
        if args.only == "memory":
            return
        jobs = []
        for i, tracker in enumerate(trackers):
            jobs.append((f"tracker{'' if len(trackers) == 1 else f'-{i + 1}'}", trained_label(tracker), tracker))
        if not trackers:
            jobs.append(("tracker-36", "random init", random_tracker(work / "t36.pt", False)))
            jobs.append(("tracker-42", "random init", random_tracker(work / "t42.pt", True)))
        jobs.append(("planner", trained_label(planner), planner) if planner else
                    ("planner-default", "random init", random_planner(work / "pd.pt", "default")))
        if args.thesis:
            jobs.append(("planner-thesis", "random init", random_planner(work / "pt.pt", "thesis")))
        for label, source, ckpt in jobs:
            print(f"exporting {label} ({source})", file=sys.stderr)
            row, s = row_for(label, source, ckpt, work, args.samples)
            rows.append(row)
            if source.startswith("trained") and label.startswith("tracker"):
                closed += closed_loop_tracker(ckpt, Path(s["bundle"]), args.flights_per_shape, label)
            if source.startswith("trained") and label == "planner":
                closed += closed_loop_planner(ckpt, Path(s["bundle"]), args.scenarios)
    columns = [("model", "model"), ("weights", "weights"), ("params", "params"), ("macs", "MACs"),
               ("float32_bytes", "float32 B"), ("bundle_bytes", "bundle B"), ("max_error_lsb", "max err LSB"),
               ("mean_error_lsb", "mean err LSB"), ("relative_max_error", "max err / range"),
               ("greedy_agreement", "greedy agree"), ("command_error_of_range", "cmd err / range"),
               ("saturated_eval", "sat eval"), ("c_mismatches", "C mismatches"), ("c_vectors", "C vectors"),
               ("onnx_vs_torch", "ONNX-torch"), ("qdq_vs_golden_max_lsb", "QDQ-golden LSB"),
               ("golden_latency_us_b1", "golden us (B=1)"), ("golden_batch", "golden B"),
               ("golden_per_s_batched", "golden /s (batch B)"),
               ("c_per_s", "C /s")]
    notes = ("Error = int16 golden model vs the float64 evaluation of the checkpoint's network on held-out "
             "calibration-source states (20 %), in LSB of the output format. 'random init' rows use the trainers' "
             "networks with random weights (no trained checkpoint was available); they measure the arithmetic, "
             "not a flight. C vectors: extreme codes (+-32767, -32768, 0, alternating) + random codes + the "
             "held-out states. Notes: " + " | ".join(f"{r['model']}: {r['notes']}" for r in rows if r["notes"]))
    path = write("export_summary", "Export: int16 quantization loss, sizes, cross-checks", rows, columns, notes)
    print(path.read_text())
    if closed:
        cpath = write("export_closed_loop", "Export: float vs int16 in closed loop", closed,
                      [(k, k) for k in dict.fromkeys(k for r in closed for k in r)])
        print(cpath.read_text())


if __name__ == "__main__":
    main()
