"""Commands of the export stage: `edgeflight export` (checkpoint, ONNX model or torch.export
program -> int16 bundle, ONNX, C, memory images, loss report) and `edgeflight inspect` (a
bundle's layer table).

Owns: the options of these two commands and their human-readable tables.
Must not: import export/ (or torch, for reading checkpoints) at module level: they load
inside the commands; import train.
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

from edgeflight_cli.common import (
    InputError,
    count_option,
    emit_json,
    input_file,
    npz_input,
    output_dir,
    stderr,
    user_errors,
)


def export(
    checkpoint: Path = typer.Argument(..., help="Model: an edgeflight checkpoint (planner_dqn, tracker_actor), "
                                                "an ONNX file (.onnx, opsets 13-21) or a torch.export program (.pt2)."),
    out: Path = typer.Option(..., "--out", help="Output folder for the bundle and the other files."),
    calib: Path = typer.Option(None, "--calib",
                               help="Recorded states (.npz, one array per model input) for calibration."),
    formats: str = typer.Option("ef16,onnx,qdq,c,mem", "--formats",
                                help="Comma-separated: ef16 (always), onnx, qdq, c, mem."),
    headroom: float = typer.Option(1.5, "--headroom", help="Range kept above the calibration maximum of every value."),
    samples: int = count_option(512, "--samples", limit="samples",
                                help="Synthetic calibration samples when no states are given."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of synthetic calibration data and random check vectors."),
    precision: Path = typer.Option(None, "--precision",
                                   help="Per-layer precision config (YAML or JSON: default + per-layer weight/bias/"
                                        "activation bits 2..16 and rounding)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Quantize a model to an int16 .ef16 bundle (+ ONNX, C kernel, $readmemh images) and report what was lost."""
    scanned = None
    if checkpoint.suffix.lower() == ".onnx" and checkpoint.is_file():
        from export.onnx_support import refuse_unsupported_onnx

        # before numpy, onnx and the pipeline load: refused at once; the stamp spares the pipeline a second scan
        scanned = refuse_unsupported_onnx(checkpoint)
    from export.pipeline import export_checkpoint, parse_formats

    fmts = parse_formats(formats)
    if not (math.isfinite(headroom) and headroom >= 1.0):
        raise InputError(f"--headroom must be a finite number >= 1, got {headroom}")
    output_dir(out, "--out")
    input_file(checkpoint, "model file")
    if calib is not None:
        _check_calibration_arrays(npz_input(calib, "calibration file"))
    prec = None
    if precision is not None:
        from export.precision import load_precision

        prec = load_precision(input_file(precision, "precision config"))
    summary = export_checkpoint(checkpoint, out, calib=calib, formats=fmts, headroom=headroom, samples=samples,
                                seed=seed, log=None if json_out else (lambda m: stderr.print(m, highlight=False)),
                                precision=prec, scanned=scanned)
    if json_out:
        summary = dict(summary)
        summary.pop("inspect", None)
        emit_json(summary)
        return
    _print_summary(summary)


def _check_calibration_arrays(path: Path) -> None:
    """The calibration file's arrays are numbers, finite, with samples: checked before the
    model (and torch) loads, so such a file is refused at once; the shapes are checked
    against the model's inputs later (export.calibration)."""
    import numpy as np

    from export.predict import load_npz

    for name, a in load_npz(path).items():
        if a.dtype.kind not in "biuf":
            raise InputError(f"calibration file {path}: array {name!r} must hold real numbers, got {a.dtype}")
        if a.ndim == 0 or a.shape[0] == 0:
            raise InputError(f"calibration file {path}: array {name!r} holds no samples (shape {a.shape})")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise InputError(f"calibration file {path}: array {name!r} contains NaN or inf")


def _print_summary(s: dict) -> None:
    from rich.table import Table

    table = Table(title=f"export {s['name']} ({s['kind']}), calibration: {s['calibration']}")
    for col in ("output", "max |err|", "mean |err|", "max err LSB", "LSB", "agreement"):
        table.add_column(col, justify="right")
    for name, e in s["error"].items():
        agree = e.get("greedy_action_agreement")
        table.add_row(name, f"{e['max_abs_error']:.3g}", f"{e['mean_abs_error']:.3g}", f"{e['max_error_lsb']:.2f}",
                      f"2^-{e['frac_bits']}", "-" if agree is None else f"{100 * agree:.1f} %")
    stderr.print(table)
    sat = s["saturation"]
    stderr.print(f"params {s['params']:,}  MACs {s['macs']:,}  float32 {s['float32_bytes']:,} B -> int16 payload "
                 f"{s['int16_payload_bytes']:,} B, bundle {s['bundle_bytes']:,} B", highlight=False)
    stderr.print(f"saturated codes: calibration {sat['calibration']['total']}, evaluation {sat['eval']['total']}",
                 highlight=False)
    if "onnx" in s:
        stderr.print(f"ONNX vs torch: max |diff| {s['onnx']['vs_torch_max_abs']:.3g}", highlight=False)
    if "qdq" in s:
        stderr.print(f"QDQ ONNX vs golden: max {s['qdq']['vs_golden_max_lsb']:.0f} LSB", highlight=False)
    if s.get("c", {}).get("checked"):
        stderr.print(f"C kernel vs golden: {s['c']['mismatches']} mismatches on {s['c']['vectors']} vectors",
                     highlight=False)
    elif "c" in s:
        stderr.print(f"C kernel: {s['c'].get('note', 'not checked')}", highlight=False)
    for note in s.get("notes", []):
        stderr.print(f"note: {note}", highlight=False)
    typer.echo(s["bundle"])


def inspect(
    bundle: Path = typer.Argument(..., help="A .ef16 bundle."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Layer table of a bundle: shapes, fixed-point formats, MACs, bytes, sparsity."""
    from export.bundle import read_bundle
    from export.pipeline import inspect_bundle

    info = inspect_bundle(read_bundle(input_file(bundle, "bundle")))
    if json_out:
        emit_json(info)
        return
    from rich.table import Table

    table = Table(title=f"{bundle.name}: {info['name']} ({info['kind']})")
    for col in ("layer", "op", "out shape", "frac", "shift", "act", "MACs", "bytes", "sparsity"):
        table.add_column(col, justify="right")
    for r in info["layers"]:
        table.add_row(r["name"], r["op"], "x".join(map(str, r["out_shape"])), str(r["out_frac_bits"]),
                      "" if r["shift"] is None else str(r["shift"]), r.get("leaky_slope", r["activation"] or ""),
                      f"{r['macs']:,}", f"{r['bytes']:,}",
                      "" if r["sparsity"] is None else f"{100 * r['sparsity']:.1f} %")
    stderr.print(table)
    typer.echo(f"{info['params']:,} parameters, {info['macs']:,} MACs, {info['payload_bytes']:,} payload bytes")


def register(app: typer.Typer, groups: dict) -> None:
    app.command("export")(user_errors(export))
    app.command("inspect")(user_errors(inspect))
