"""edgeflight export side by side with hls4ml on five small user models, at 16 bits.

Models (torch modules, seeded initialisation): `mlp` (tanh/sigmoid MLP), `cnn1d` (Conv1d, max
pool), `cnn2d` (Conv2d, BatchNorm, ReLU6, max and average pooling), `planner3d` (the shipped
planner checkpoint artifacts/planner.pt: 3-D convolutions on a 10^3 grid with a residual add,
a pool, concat with the state and dense layers, its bundle's layer count in the `layers`
column; edgeflight reads it through its checkpoint path, hls4ml gets the same network as a
torch module with its two inputs), `residual` (an MLP with a residual Add).

Each is converted by
- edgeflight: `export.from_torch` (or the checkpoint path) + `export_graph` at int16, run by
  the golden model (bit-identical to the C kernel, which the export checks);
- hls4ml 1.3.0 (`convert_from_pytorch_model`, Vivado backend, io_parallel, C simulation built
  with g++): (a) its default `ap_fixed<16,6>` everywhere; (b) a per-layer 16-bit config chosen
  from the ranges observed on the calibration inputs (what hls4ml's profiling plots): each
  layer's weight, bias and result get the fewest integer bits that hold their maximum, its
  accumulator 32 bits with the same rule, everything else its default.

Error: on held-out inputs (seed 2; calibration seed 1), for every output element
|int - float| / (range of that output over the held-out set); `max_err_pct` is the largest,
`mean_err_pct` the mean over samples and outputs. The float reference is the torch module
(float32) for hls4ml and edgeflight alike (the planner: the checkpoint's float64 graph).
`convert_s`: model -> runnable integer model (edgeflight: ONNX export + import + calibration +
quantization; hls4ml: config + conversion + g++ compile). A refusal is recorded with its message.
`peak_rss_mib` in the JSON: the benchmark process's peak resident memory (getrusage) at the end.

    nice -n 10 .venv/bin/python benchmarks/bench_hls4ml.py [--quick] [--models mlp,cnn1d]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import _results  # noqa: E402
from _results import write  # noqa: E402

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"


class MLP(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1, self.fc2, self.fc3 = nn.Linear(10, 32), nn.Linear(32, 32), nn.Linear(32, 4)
        self.act1, self.act2 = nn.Tanh(), nn.Sigmoid()

    def forward(self, x):
        return self.fc3(self.act2(self.fc2(self.act1(self.fc1(x)))))


class CNN1d(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1, self.relu1, self.pool = nn.Conv1d(2, 8, 5, padding=2), nn.ReLU(), nn.MaxPool1d(2)
        self.conv2, self.relu2 = nn.Conv1d(8, 8, 3), nn.ReLU()
        self.flat, self.fc = nn.Flatten(), nn.Linear(8 * 14, 3)

    def forward(self, x):
        return self.fc(self.flat(self.relu2(self.conv2(self.pool(self.relu1(self.conv1(x)))))))


class CNN2d(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1, self.bn1, self.act1 = nn.Conv2d(1, 8, 3), nn.BatchNorm2d(8), nn.ReLU6()
        self.pool1 = nn.MaxPool2d(2)
        self.conv2, self.bn2, self.act2 = nn.Conv2d(8, 8, 3), nn.BatchNorm2d(8), nn.ReLU()
        self.pool2 = nn.AvgPool2d(2)
        self.flat, self.fc = nn.Flatten(), nn.Linear(8 * 2 * 2, 5)

    def forward(self, x):
        y = self.pool1(self.act1(self.bn1(self.conv1(x))))
        return self.fc(self.flat(self.pool2(self.act2(self.bn2(self.conv2(y))))))


class Residual(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1, self.relu1 = nn.Linear(12, 32), nn.ReLU()
        self.fc2, self.relu2 = nn.Linear(32, 32), nn.ReLU()
        self.fc3 = nn.Linear(32, 4)

    def forward(self, x):
        h = self.relu1(self.fc1(x))
        return self.fc3(self.relu2(self.fc2(h) + h))


def _bn_stats(module: nn.Module, seed: int) -> None:
    """Non-trivial BatchNorm statistics (as after training), seeded."""
    g = torch.Generator().manual_seed(seed)
    for m in module.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            with torch.no_grad():
                m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.3)
                m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.weight.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.bias.copy_(torch.randn(m.num_features, generator=g) * 0.1)


def torch_models() -> dict:
    out = {}
    for i, (name, cls, shape) in enumerate((("mlp", MLP, (10,)), ("cnn1d", CNN1d, (2, 32)),
                                            ("cnn2d", CNN2d, (1, 14, 14)), ("residual", Residual, (12,)))):
        torch.manual_seed(100 + i)
        m = cls()
        _bn_stats(m, 200 + i)
        out[name] = (m.eval(), shape)
    return out


def planner_module():
    """The shipped planner as a torch module (train.planner_net) and its checkpoint."""
    from train.planner_net import build_network

    data = torch.load(ARTIFACTS / "planner.pt", weights_only=True)
    net = build_network(data["config"])
    net.load_state_dict(data["state_dict"])
    return net.eval(), data


def inputs(shape, n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, 1, (n, *shape)).astype(np.float32)


def errors(ref: np.ndarray, got: np.ndarray) -> dict:
    ref = ref.reshape(ref.shape[0], -1).astype(np.float64)
    got = got.reshape(got.shape[0], -1).astype(np.float64)
    span = np.maximum(np.ptp(ref, axis=0), 1e-12)
    err = np.abs(got - ref) / span
    return {"max_err_pct": float(100 * err.max()), "mean_err_pct": float(100 * err.mean())}


# --- edgeflight ---------------------------------------------------------------------------
def edgeflight_run(name, module, shape, calib, test, work: Path) -> dict:
    from export.golden import GoldenModel
    from export.pipeline import export_graph
    from export.torch_import import from_torch

    t0 = time.perf_counter()
    g = from_torch(module, (torch.as_tensor(calib[:2]),), name=name)
    in_name = next(iter(g.inputs))
    summary = export_graph(g, work / f"ef_{name}", calib={in_name: calib}, formats=("ef16", "c"))
    convert_s = time.perf_counter() - t0
    model = GoldenModel.load(summary["bundle"])
    got = model.predict({in_name: test.reshape((test.shape[0], *g.inputs[in_name]))})
    out_name = model.output_names[0]
    with torch.no_grad():
        ref = module(torch.as_tensor(test)).numpy()
    return {"convert_s": convert_s, **errors(ref, got[out_name]), "layers": len(model.bundle.layers),
            "c_mismatches": summary["c"].get("mismatches"), "refused": None}


def edgeflight_planner(data, calib_n: int, test_n: int, work: Path) -> dict:
    from export import stream
    from export.calibration import synthetic_planner
    from export.checkpoint import graph_from_checkpoint
    from export.golden import GoldenModel
    from export.pipeline import export_graph

    t0 = time.perf_counter()
    g = graph_from_checkpoint({**data, "calibration": None, "path": "artifacts/planner.pt"})
    calib = synthetic_planner(g, calib_n, 1)
    summary = export_graph(g, work / "ef_planner", calib=calib, formats=("ef16", "c"))
    convert_s = time.perf_counter() - t0
    test = synthetic_planner(g, test_n, 2)
    model = GoldenModel.load(summary["bundle"])
    batch = stream.batch_size(g)  # the 1000 held-out scenarios in batches: bounded memory
    ref = stream.forward_outputs(g, test, batch)
    got = model.to_physical(stream.golden_outputs(model, model.quantize_inputs(test), batch))
    out = model.output_names[0]
    return {"convert_s": convert_s, **errors(ref[out], got[out]), "layers": len(model.bundle.layers),
            "c_mismatches": summary["c"].get("mismatches"), "refused": None}, calib, test


# --- hls4ml -------------------------------------------------------------------------------
def _int_bits(max_abs: float) -> int:
    """Integer bits (sign included) of an ap_fixed that holds +-max_abs."""
    return max(1, int(math.floor(math.log2(max_abs))) + 2) if max_abs > 0 else 1


def observed_ranges(module: nn.Module, x: np.ndarray) -> dict:
    """max |output| of every leaf module and max |weight|, |bias| on the calibration inputs."""
    ranges: dict = {}
    hooks = []
    for mname, m in module.named_modules():
        if len(list(m.children())) == 0 and mname:
            def hook(_m, _inp, out, key=mname):
                ranges.setdefault(key, {})["result"] = max(ranges.get(key, {}).get("result", 0.0),
                                                           float(out.detach().abs().max()))
            hooks.append(m.register_forward_hook(hook))
            for p in ("weight", "bias"):
                t = getattr(m, p, None)
                if isinstance(t, torch.Tensor):
                    ranges.setdefault(mname, {})[p] = float(t.detach().abs().max())
    with torch.no_grad():
        module(torch.as_tensor(x))
    for h in hooks:
        h.remove()
    return ranges


def hls4ml_run(name, module, shape, calib, test, work: Path, per_layer: bool) -> dict:
    import hls4ml

    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            cfg = hls4ml.utils.config_from_pytorch_model(module, (None, *shape), granularity="name" if per_layer
                                                         else "model", default_precision="ap_fixed<16,6>")
            if per_layer:
                ranges = observed_ranges(module, calib)
                for lname, lcfg in cfg["LayerName"].items():
                    r = ranges.get(lname)
                    if not r:
                        continue
                    prec = lcfg.setdefault("Precision", {}) if isinstance(lcfg.get("Precision"), dict) else {}
                    lcfg["Precision"] = prec
                    for key in ("weight", "bias", "result"):
                        if key in r:
                            prec[key] = f"ap_fixed<16,{_int_bits(r[key] * 1.05)}>"
                    if "result" in r:
                        prec["accum"] = f"ap_fixed<32,{_int_bits(r['result'] * 4) + 4}>"
            hmodel = hls4ml.converters.convert_from_pytorch_model(
                module, output_dir=str(work / f"hls_{name}_{'pl' if per_layer else 'def'}"), backend="Vivado",
                hls_config=cfg, io_type="io_parallel")
            hmodel.compile()
    except Exception as exc:  # noqa: BLE001 - record what hls4ml refused, whatever it raised
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return {"convert_s": time.perf_counter() - t0, "refused": f"{type(exc).__name__}: {first}"[:300]}
    convert_s = time.perf_counter() - t0
    got = hmodel.predict(np.ascontiguousarray(test))
    with torch.no_grad():
        ref = module(torch.as_tensor(test)).numpy()
    return {"convert_s": convert_s, **errors(ref, np.asarray(got).reshape(ref.shape)), "refused": None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples; results under benchmarks/results/quick/")
    ap.add_argument("--models", default="mlp,cnn1d,cnn2d,planner3d,residual")
    args = ap.parse_args()
    if args.quick:
        _results.use_quick()
    torch.set_num_threads(1)
    n_cal, n_test = (200, 200) if args.quick else (1000, 1000)
    wanted = [s.strip() for s in args.models.split(",") if s.strip()]
    models = torch_models()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name in wanted:
            print(f"[{name}]", file=sys.stderr, flush=True)
            if name == "planner3d":
                module, data = planner_module()
                ef, calib, test = edgeflight_planner(data, n_cal, n_test, work)
                shapes = None
            else:
                module, shape = models[name]
                calib, test = inputs(shape, n_cal, 1), inputs(shape, n_test, 2)
                ef = edgeflight_run(name, module, shape, calib, test, work)
                shapes = shape
            rows.append({"model": name, "tool": "edgeflight int16", **ef})
            print(f"  edgeflight: {ef}", file=sys.stderr, flush=True)
            for per_layer in (False, True):
                label = "hls4ml per-layer 16-bit" if per_layer else "hls4ml ap_fixed<16,6>"
                if shapes is None:  # the planner takes two inputs (grid, state) as the checkpoint does
                    res = hls4ml_planner(module, work, per_layer)
                else:
                    res = hls4ml_run(name, module, shapes, calib, test, work, per_layer)
                rows.append({"model": name, "tool": label, **res})
                print(f"  {label}: {res}", file=sys.stderr, flush=True)
    import hls4ml

    summary = {}
    for name in wanted:
        ef = next(r for r in rows if r["model"] == name and r["tool"] == "edgeflight int16")
        best = next(r for r in rows if r["model"] == name and r["tool"] == "hls4ml per-layer 16-bit")
        summary[name] = {"edgeflight_max_err_pct": ef.get("max_err_pct"),
                         "hls4ml_best_max_err_pct": best.get("max_err_pct"), "hls4ml_refused": best.get("refused"),
                         "edgeflight_within_0.5pct": ef.get("max_err_pct") is not None and ef["max_err_pct"] <= 0.5,
                         "edgeflight_le_hls4ml_best": None if best.get("max_err_pct") is None else (
                             ef["max_err_pct"] <= best["max_err_pct"])}
    write("byo_hls4ml", "edgeflight vs hls4ml at 16 bits on five user models", rows,
          [("model", "model"), ("tool", "tool"), ("max_err_pct", "max err % of range"),
           ("mean_err_pct", "mean err % of range"), ("convert_s", "convert s"), ("layers", "layers"),
           ("refused", "refused")],
          notes="\n\n".join(__doc__.split("\n\n")[2:4])
          + f"\n\nhls4ml {hls4ml.__version__}; {n_cal} calibration and {n_test} held-out samples.",
          extra={"summary": summary, "hls4ml_version": hls4ml.__version__,
                 "samples": {"calibration": n_cal, "test": n_test},
                 "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


def hls4ml_planner(module, work: Path, per_layer: bool) -> dict:
    """hls4ml on the planner network (two inputs: grid (1, N, N, N) and state (9,))."""
    import hls4ml

    t0 = time.perf_counter()
    size = int(round(module.config["size"])) if hasattr(module, "config") and "size" in module.config else 10
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            cfg = hls4ml.utils.config_from_pytorch_model(module, [(None, 1, size, size, size), (None, 9)],
                                                         granularity="name" if per_layer else "model",
                                                         default_precision="ap_fixed<16,6>")
            hmodel = hls4ml.converters.convert_from_pytorch_model(
                module, output_dir=str(work / f"hls_planner_{per_layer}"), backend="Vivado", hls_config=cfg,
                io_type="io_parallel")
            hmodel.compile()
    except Exception as exc:  # noqa: BLE001
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return {"convert_s": time.perf_counter() - t0, "refused": f"{type(exc).__name__}: {first}"[:300]}
    return {"convert_s": time.perf_counter() - t0, "refused": "converted, but the comparison is not implemented"}


if __name__ == "__main__":
    main()
