"""The export job end to end: checkpoint -> bundle + ONNX + C + memory images + a report of
what quantization lost (the `edgeflight export` command calls `export_checkpoint`).

Owns: choosing calibration inputs (file > checkpoint > synthetic) and a held-out evaluation
split, the loss report (float vs int16 output error in real units and LSB, greedy-action
agreement for the planner, saturation counts), the cross-checks (ONNX vs torch, QDQ vs
golden, C kernel vs golden bit for bit), and the per-layer `inspect` table.
Must not: import train; import torch/onnx at module level (they load inside the steps).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np

from export import calibration, stream
from export.bundle import Bundle, read_bundle, write_bundle
from export.golden import GoldenModel
from export.graph import Graph
from export.quantize import DEFAULT_HEADROOM, quantize_graph
from uav.errors import InputError
from uav.files import atomic_write

FORMATS = ("ef16", "onnx", "qdq", "c", "mem")
C_EVAL_BIG = 32  # evaluation inputs in the C check of a model with >= 1e6 MACs (all of them below)


def parse_formats(text: str | None) -> tuple:
    """'ef16,onnx' -> ('ef16', 'onnx'); the bundle is always written. InputError on unknown names."""
    if not text:
        return FORMATS
    items = tuple(dict.fromkeys(s.strip() for s in text.split(",") if s.strip()))
    bad = [s for s in items if s not in FORMATS]
    if bad:
        raise InputError(f"unknown export format(s) {bad}; choose from {', '.join(FORMATS)}")
    return tuple(dict.fromkeys(("ef16",) + items))


def _split(feeds: dict) -> tuple[dict, dict]:
    n = next(iter(feeds.values())).shape[0]
    if n < 20:
        return feeds, feeds
    cut = int(round(0.8 * n))
    return {k: v[:cut] for k, v in feeds.items()}, {k: v[cut:] for k, v in feeds.items()}


def extreme_codes(bundle: Bundle, n_random: int = 64, seed: int = 0) -> dict:
    """Input codes for bit-exact checks: all +32767, all -32767, all -32768, all 0, alternating
    signs, then uniform random int16 codes (n_random samples)."""
    rng = np.random.default_rng(seed)
    out = {}
    for it in bundle.inputs:
        shape = tuple(it["shape"])
        fixed = [np.full(shape, v) for v in (32767, -32767, -32768, 0)]
        alt = np.where(np.arange(int(np.prod(shape))).reshape(shape) % 2 == 0, 32767, -32768)
        rand = rng.integers(-32768, 32768, (n_random, *shape))
        out[it["name"]] = np.concatenate([np.stack(fixed + [alt]), rand]).astype(np.int16)
    return out


def loss_report(graph: Graph, bundle: Bundle, feeds: dict, ref: dict | None = None, golden=None) -> dict:
    """Float (numpy float64 of the checkpoint's network) vs the golden int16 model on `feeds`.
    ref: the float outputs on `feeds` when already computed (else one streamed forward of the
    whole set); golden: (output codes, saturation counts) of the golden model on `feeds` when
    already computed (`export.stream.golden_pass`), else one batched run."""
    model = GoldenModel(bundle)
    ref = ref if ref is not None else stream.forward_outputs(graph, feeds, stream.samples(feeds))
    if golden is None:
        stats: dict = {}
        codes = stream.golden_outputs(model, model.quantize_inputs(feeds, stats), stream.batch_size(graph), stats)
    else:
        codes, stats = golden
    rep = {"samples": int(next(iter(feeds.values())).shape[0]), "outputs": {}}
    for it in bundle.outputs:
        name = it["name"]
        lsb = 2.0 ** -it["frac_bits"]
        scale = np.asarray(it["scale"])
        f = ref[name].reshape(ref[name].shape[0], -1)
        g = model.dequantize(name, codes[name]).reshape(f.shape[0], -1)  # raw output units
        err = np.abs(g - f)
        out = {"frac_bits": it["frac_bits"], "lsb": lsb, "max_abs_error": float(err.max()),
               "mean_abs_error": float(err.mean()), "max_error_lsb": float(err.max() / lsb),
               "mean_error_lsb": float(err.mean() / lsb), "float_max_abs": float(np.abs(f).max()),
               "relative_max_error": float(err.max() / max(np.abs(f).max(), 1e-30))}
        if f.shape[1] <= 8:  # per output (the tracker's thrust and torques), raw and physical units
            out["max_abs_error_per_output"] = [float(v) for v in err.max(axis=0)]
            out["max_abs_error_physical"] = [float(v) for v in (err * np.abs(scale)).max(axis=0)]
        limits = bundle.meta.get("output_limits")
        if limits and len(limits["low"]) == f.shape[1]:
            # the command actually applied: clip(offset + scale * y, low, high) (tracker thrust/torques)
            off = np.asarray(it["offset"])
            lo, hi = np.asarray(limits["low"]), np.asarray(limits["high"])
            cf, cg = np.clip(off + scale * f, lo, hi), np.clip(off + scale * g, lo, hi)
            cerr = np.abs(cg - cf).max(axis=0)
            out["command_max_abs_error"] = [float(v) for v in cerr]
            out["command_max_error_of_range"] = float(np.max(cerr / np.maximum(hi - lo, 1e-30)))
            out["command_names"] = limits.get("names")
        if bundle.kind == "planner_dqn" or f.shape[1] > 4:
            out["greedy_action_agreement"] = float(np.mean(f.argmax(axis=1) == g.argmax(axis=1)))
        rep["outputs"][name] = out
    rep["saturated"] = {k: int(v) for k, v in stats.items()}
    rep["saturated_total"] = int(sum(stats.values()))
    return rep


def saturation_on(bundle: Bundle, feeds: dict, batch: int = 16) -> dict:
    model = GoldenModel(bundle)
    stats: dict = {}
    stream.golden_outputs(model, model.quantize_inputs(feeds, stats), batch, stats)
    return {"per_layer": {k: int(v) for k, v in stats.items()}, "total": int(sum(stats.values()))}


def inspect_bundle(bundle: Bundle) -> dict:
    """Layer table: op, shapes, formats, MACs, bytes, weight sparsity (fraction of zero codes)."""
    rows = []
    for layer in bundle.layers:
        out = bundle.values[layer["output"]]
        row = {"name": layer["name"], "op": layer["op"],
               "in_shape": [bundle.values[s]["shape"] for s in layer["inputs"]],
               "out_shape": out["shape"], "out_frac_bits": out["frac_bits"], "macs": 0, "bytes": 0,
               "sparsity": None, "activation": layer.get("activation"), "shift": layer.get("shift")}
        if layer["op"] in ("dense", "conv3d"):
            w, b = bundle.tensors[layer["weight"]], bundle.tensors[layer["bias"]]
            row.update(macs=int(np.prod(out["shape"])) * int(np.prod(w.shape[1:])), bytes=int(w.nbytes + b.nbytes),
                       sparsity=float(np.mean(w == 0)), weight_shape=list(w.shape),
                       weight_frac_bits=bundle.tensor_frac[layer["weight"]],
                       bias_frac_bits=bundle.tensor_frac[layer["bias"]])
            if layer.get("activation") == "leaky_relu":
                row["leaky_slope"] = f"2^-{layer['leaky_shift']}"
        elif layer["op"] == "concat":
            row["shifts"] = layer["shifts"]
        rows.append(row)
    return {"name": bundle.name, "kind": bundle.kind, "inputs": bundle.inputs,
            "outputs": [{k: v for k, v in o.items() if k not in ("scale", "offset")} for o in bundle.outputs],
            "layers": rows, "params": bundle.params(), "macs": bundle.macs(), "payload_bytes": bundle.payload_bytes()}


def _check_c(bundle: Bundle, out_dir: Path, feeds_codes: dict, golden: dict) -> dict:
    """Compile the C kernel and compare its codes on `feeds_codes` with `golden` (the golden
    model's codes on the same inputs)."""
    from export.c_export import c_identifier, compile_c, run_c, write_c

    paths = write_c(bundle, out_dir)
    res = {"files": [str(p) for p in paths]}
    if shutil.which("gcc") is None:
        res["checked"] = False
        res["note"] = "gcc not found; C kernel written but not compiled"
        return res
    prefix = c_identifier(bundle.name)
    build = out_dir / "build"
    build.mkdir(exist_ok=True)
    for p in paths:
        shutil.copyfile(p, build / p.name)
    try:
        exe = compile_c(build, prefix)
        got = run_c(exe, bundle, feeds_codes)
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:  # report, do not hide
        cause = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        res.update(checked=False, note=f"C check failed: {cause}")
        return res
    mism = int(sum(np.count_nonzero(got[k] != golden[k]) for k in golden))
    shutil.rmtree(build, ignore_errors=True)
    res.update(checked=True, compiler="gcc", vectors=int(next(iter(feeds_codes.values())).shape[0]),
               mismatches=mism)
    return res


def load_model(path, scanned=None) -> tuple[Graph, dict]:
    """Any model file `edgeflight export` reads -> (float Graph, frontend info).

    `.onnx`: `export.onnx_import`; `.pt2`: a `torch.export` program (`export.torch_import`);
    anything else: an edgeflight checkpoint. info: {"frontend", "calibration" (recorded states
    or None), "reference" (an ONNX model to check the import against, or None)}. scanned: the
    `onnx_support.Scanned` stamp of an `.onnx` file the caller already checked (not scanned again
    while the file is unchanged).
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".onnx":
        from export.onnx_import import graph_from_onnx, load_onnx
        from export.onnx_support import refuse_unsupported_onnx

        if scanned is None or not scanned.matches(path):
            scanned = refuse_unsupported_onnx(path)  # before onnx itself loads (seconds): a refusal is immediate
        model = load_onnx(path)
        graph = graph_from_onnx(model, name=_model_name(path), scanned=scanned is not None)
        return graph, {"frontend": "onnx", "calibration": None, "reference": model}
    if suffix == ".pt2":
        from export.torch_import import graph_from_pt2

        graph, model = graph_from_pt2(path)
        return graph, {"frontend": "torch.export", "calibration": None, "reference": model}
    _refuse_non_archive(path)  # before torch loads (seconds): a file of another kind is refused at once
    from export.checkpoint import graph_from_checkpoint, load_checkpoint_file

    data = load_checkpoint_file(path)
    return graph_from_checkpoint(data), {"frontend": "checkpoint", "calibration": data["calibration"] or None,
                                         "reference": None}


def _refuse_non_archive(path) -> None:
    """InputError unless the file starts like the zip archive torch.save writes (a bundle, a
    truncated or an empty file given as a checkpoint); a missing file is left to the loader."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError:
        return
    if head != b"PK\x03\x04":
        raise InputError(f"{path} is not a readable checkpoint (not the zip archive torch.save writes)")


def _model_name(path) -> str:
    import re

    return re.sub(r"[^0-9A-Za-z_]", "_", Path(path).stem) or "model"


def export_checkpoint(ckpt, out_dir, calib=None, formats=FORMATS, headroom: float = DEFAULT_HEADROOM,
                      samples: int = 512, seed: int = 0, log=None, precision=None, scanned=None) -> dict:
    """Run the export job on a model file (checkpoint, .onnx or .pt2, see `load_model`); returns
    the summary (also written to <out>/export_report.json).

    ckpt: model path; out_dir: output folder; calib: optional .npz of recorded inputs;
    scanned: the stamp of an `.onnx` file the caller checked already (`load_model`).
    InputError (one line) for bad models, calibration files or formats; nothing is written then.
    """
    if Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise InputError(f"--out {out_dir} exists and is not a folder")
    graph, info = load_model(ckpt, scanned)
    return export_graph(graph, out_dir, calib=calib, formats=formats, headroom=headroom, samples=samples, seed=seed,
                        log=log, recorded=info["calibration"], reference=info["reference"], source_file=ckpt,
                        frontend=info["frontend"], precision=precision)


def export_graph(graph: Graph, out_dir, calib=None, formats=FORMATS, headroom: float = DEFAULT_HEADROOM,
                 samples: int = 512, seed: int = 0, log=None, recorded: dict | None = None, reference=None,
                 source_file=None, frontend: str = "graph", precision=None) -> dict:
    """The export job on a float Graph: calibrate, quantize, write the bundle and the formats,
    check them; returns the summary. calib: .npz path (or a dict of arrays) of recorded inputs;
    recorded: inputs stored with the model; reference: the source ONNX model, checked against
    the graph's float forward with onnxruntime."""
    say = log or (lambda msg: None)
    formats = tuple(formats)
    reference = reference if reference is not None else getattr(graph, "source_onnx", None)
    if Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise InputError(f"--out {out_dir} exists and is not a folder")
    if isinstance(calib, dict):
        feeds, source = calibration.check_feeds(graph, calib, "calibration arrays"), "arrays"
    elif calib is not None:
        feeds, source = calibration.load_npz(calib, graph), f"file:{calib}"
    elif recorded:
        feeds, source = calibration.check_feeds(graph, recorded, "checkpoint extra['calibration']"), "checkpoint"
    else:
        feeds, source = calibration.synthetic(graph, samples, seed)
    ckpt = source_file
    calib_feeds, eval_feeds = _split(feeds)
    say(f"calibrating on {next(iter(calib_feeds.values())).shape[0]} {source} samples")
    bundle = quantize_graph(graph, calib_feeds, headroom, precision=precision)
    bundle.meta["calibration_source"] = source
    bundle.meta["frontend"] = frontend
    batch = stream.batch_size(graph)  # samples per batch within export.stream's memory budget
    # the output error reaches the bundle (meta export_error): one float forward of the whole
    # evaluation set, as always (export.stream.CALIB_BATCH says why), streamed
    float_eval = stream.forward_outputs(graph, eval_feeds, stream.samples(eval_feeds))
    # one golden run over the evaluation set: its output codes (loss report, QDQ and C checks),
    # saturation counts and per-layer error
    eval_codes, eval_stats, layer_error = stream.golden_pass(graph, bundle, eval_feeds, batch)
    report = loss_report(graph, bundle, eval_feeds, ref=float_eval, golden=(eval_codes, eval_stats))
    sat_calib = saturation_on(bundle, calib_feeds, batch)
    codes = extreme_codes(bundle, n_random=256 if bundle.macs() < 10**6 else 32, seed=seed)
    extreme_stats: dict = {}
    extreme_out = stream.golden_outputs(GoldenModel(bundle), codes, batch, extreme_stats)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "checkpoint": None if ckpt is None else str(ckpt), "frontend": frontend, "kind": bundle.kind,
        "name": bundle.name, "calibration": source,
        "calibration_samples": int(next(iter(calib_feeds.values())).shape[0]),
        "eval_samples": report["samples"], "headroom": headroom,
        "params": bundle.params(), "macs": bundle.macs(),
        "float32_bytes": int(graph.params() * 4), "int16_payload_bytes": bundle.payload_bytes(),
        "notes": list(bundle.meta.get("notes", [])),
        "error": report["outputs"], "per_layer_error": layer_error,
        "saturation": {"calibration": sat_calib, "eval": {
            "per_layer": report["saturated"], "total": report["saturated_total"]},
            "extreme_codes": {"per_layer": extreme_stats, "total": int(sum(extreme_stats.values()))}},
        "files": [],
    }
    bundle.meta["export_error"] = {k: {kk: v[kk] for kk in ("max_abs_error", "mean_abs_error", "max_error_lsb")}
                                   for k, v in report["outputs"].items()}
    path = write_bundle(bundle, out / f"{bundle.name}.ef16")
    read_bundle(path)  # what we wrote must read back
    summary["bundle"] = str(path)
    summary["bundle_bytes"] = path.stat().st_size
    summary["files"].append(str(path))
    say(f"wrote {path} ({summary['bundle_bytes']} bytes)")
    if "onnx" in formats:
        from export import onnx_export as ox

        p = ox.save(ox.float_model(graph), out / f"{bundle.name}.onnx")
        ort = ox.run_onnx(p, eval_feeds, batch)
        ref = ox.torch_forward(graph, eval_feeds, batch=batch)
        summary["onnx"] = {"file": str(p), "vs_torch_max_abs": float(max(np.abs(ort[k] - ref[k]).max() for k in ref)),
                           "vs_numpy_float64_max_abs": float(max(np.abs(ort[k] - v).max()
                                                                 for k, v in float_eval.items()))}
        if reference is not None:  # the user's own ONNX file vs the imported graph (float64 numpy)
            shapes = graph.meta.get("onnx_shapes", {})
            src = ox.run_onnx(reference, {k: v.reshape((v.shape[0], *shapes[k][1:])) if k in shapes else v
                                          for k, v in eval_feeds.items()}, batch)
            fl = float_eval
            summary["onnx"]["source_vs_import_max_abs"] = float(max(
                np.abs(src[k].reshape(fl[k].shape) - fl[k]).max() for k in fl))
        summary["files"].append(str(p))
        say(f"wrote {p}")
    if "qdq" in formats:
        from export import onnx_export as ox

        p = ox.save(ox.qdq_model(bundle), out / f"{bundle.name}_int16_qdq.onnx")
        model = GoldenModel(bundle)
        ort = ox.run_onnx(p, eval_feeds, batch)
        diffs = [np.abs(ort[k] * 2.0 ** model.fracs[k] - eval_codes[k].astype(np.float64)) for k in eval_codes]
        summary["qdq"] = {"file": str(p), "vs_golden_max_lsb": float(max(d.max() for d in diffs)),
                          "vs_golden_mean_lsb": float(np.mean([d.mean() for d in diffs]))}
        summary["files"].append(str(p))
        say(f"wrote {p}")
    if "c" in formats:
        # a model of a million MACs or more: the first C_EVAL_BIG evaluation inputs (besides the
        # extreme and random codes), so its C run takes seconds rather than minutes
        n_eval = stream.samples(eval_feeds) if bundle.macs() < 10**6 else C_EVAL_BIG
        eval_in = GoldenModel(bundle).quantize_inputs({k: v[:n_eval] for k, v in eval_feeds.items()})
        vec = {k: np.concatenate([codes[k], eval_in[k]]) for k in codes}
        want = {k: np.concatenate([extreme_out[k], eval_codes[k][:n_eval]]) for k in extreme_out}
        summary["c"] = _check_c(bundle, out / "c", vec, want)
        summary["files"] += summary["c"]["files"]
        say(f"wrote C kernel under {out / 'c'}")
    if "mem" in formats:
        from export.memimage import write_memory_images

        paths = write_memory_images(bundle, out / "mem")
        summary["mem"] = {"dir": str(out / "mem"), "files": len(paths)}
        summary["files"] += [str(p) for p in paths]
        say(f"wrote {len(paths)} memory image files under {out / 'mem'}")
    summary["inspect"] = inspect_bundle(bundle)
    rp = out / "export_report.json"
    summary["files"].append(str(rp))
    with atomic_write(rp) as tmp:
        tmp.write_text(json.dumps(summary, indent=1, default=float) + "\n")
    return summary
