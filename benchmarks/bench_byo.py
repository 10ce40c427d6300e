"""How fast `edgeflight export` refuses a model it cannot run: a 20-node ONNX model (Gemm/Relu
with a Softmax as node 12), refused by name before anything is written.

Measures (best of 5) the in-process refusal (`export.onnx_import.graph_from_onnx` on the file,
onnx already imported) and the whole command (`edgeflight export bad.onnx --out DIR`, a fresh
Python process: interpreter start, CLI, the node-list check that refuses before onnx loads),
its wall time and its CPU time (user + system). Writes
benchmarks/results/byo_refusal.{json,md}.

    .venv/bin/python benchmarks/bench_byo.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _results import write  # noqa: E402


def unsupported_20(path: Path) -> None:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    r = np.random.default_rng(0)
    nodes, inits, prev = [], [], "x"
    for i in range(20):
        out = f"v{i}"
        if i == 12:
            nodes.append(helper.make_node("Softmax", [prev], [out], name=f"Softmax_{i}", axis=1))
        elif i % 2 == 0:
            inits += [numpy_helper.from_array(r.normal(0, .3, (8, 8)).astype(np.float32), f"w{i}"),
                      numpy_helper.from_array(np.zeros(8, np.float32), f"b{i}")]
            nodes.append(helper.make_node("Gemm", [prev, f"w{i}", f"b{i}"], [out], name=f"Gemm_{i}"))
        else:
            nodes.append(helper.make_node("Relu", [prev], [out], name=f"Relu_{i}"))
        prev = out
    g = helper.make_graph(nodes, "bad", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", 8])],
                          [helper.make_tensor_value_info(prev, TensorProto.FLOAT, ["batch", 8])], initializer=inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), str(path))


def _children_cpu() -> float:
    """CPU seconds (user + system) of the finished child processes so far: a new process's own
    cost, apart from the time it waited for a core on a shared machine."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    from export.onnx_import import graph_from_onnx
    from uav.errors import InputError

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bad.onnx"
        unsupported_20(path)
        inproc, message = [], None
        for _ in range(5):
            t0 = time.perf_counter()
            try:
                graph_from_onnx(path)
            except InputError as exc:
                message = str(exc)
            inproc.append(time.perf_counter() - t0)
        cli, cli_cpu, stderr, rc, written = [], [], "", None, False
        exe = Path(sys.executable).with_name("edgeflight")
        for _ in range(5):
            out = Path(tmp) / "out"
            t0, c0 = time.perf_counter(), _children_cpu()
            proc = subprocess.run([str(exe), "export", str(path), "--out", str(out)], capture_output=True, text=True)
            cli.append(time.perf_counter() - t0)
            cli_cpu.append(_children_cpu() - c0)
            stderr, rc, written = proc.stderr.strip(), proc.returncode, written or out.exists()
    rows = [{"what": "graph_from_onnx (in process)", "best_s": min(inproc), "median_s": float(np.median(inproc))},
            {"what": "edgeflight export (new process)", "best_s": min(cli), "median_s": float(np.median(cli)),
             "cpu_best_s": min(cli_cpu), "cpu_median_s": float(np.median(cli_cpu))}]
    write("byo_refusal", "Refusing a 20-node ONNX model with an unsupported node", rows,
          [("what", "what"), ("best_s", "best s"), ("median_s", "median s"), ("cpu_best_s", "CPU best s"),
           ("cpu_median_s", "CPU median s")],
          notes=f"Message: `{message}`. CLI exit status {rc}, stderr lines "
                f"{len(stderr.splitlines())}, output folder written: {written}.",
          extra={"message": message, "cli_exit_status": rc, "cli_stderr": stderr, "output_written": written,
                 "target_s": 1.0, "in_process_within_target": min(inproc) < 1.0,
                 "cli_within_target": min(cli) < 1.0})


if __name__ == "__main__":
    main()
