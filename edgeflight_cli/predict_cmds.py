"""`edgeflight predict`: run a bundle on named inputs, as a user would (like hls4ml's predict).

Owns: the options of the command and its one-line summary.
Must not: import export or hdl at module level (they load inside the command); import torch.
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

from edgeflight_cli.common import (
    InputError,
    atomic_write,
    emit_json,
    input_file,
    npz_input,
    output_path,
    stderr,
    user_errors,
)
from uav import limits


def predict(
    bundle: Path = typer.Argument(..., help="A .ef16 bundle."),
    inputs: Path = typer.Argument(..., help="An .npz with one array per model input, named as the model's inputs "
                                            "(batch axis first)."),
    out: Path = typer.Option(..., "--out", help="Output .npz (one array per model output)."),
    engine: str = typer.Option("golden", "--engine", help="golden (numpy), c (generated C kernel, gcc) or rtl "
                                                          "(the MAC array's cycle-accurate simulation)."),
    raw: bool = typer.Option(False, "--raw", help="int16 codes in and out instead of physical values."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Run BUNDLE on INPUTS.npz and write OUTPUTS.npz; the three engines give identical codes."""
    import numpy as np

    from export.bundle import read_bundle
    from export.predict import ENGINES, load_npz
    from export.predict import predict as run

    if engine not in ENGINES:
        raise InputError(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    output_path(out, "--out", (".npz",))
    b = read_bundle(input_file(bundle, "bundle"))
    arrays = load_npz(npz_input(inputs, "inputs"))
    if not arrays:
        names = ", ".join(it["name"] for it in b.inputs)
        raise InputError(f"inputs {inputs} holds no arrays (it needs one per model input: {names})")
    for name, a in arrays.items():
        if a.ndim == 0 or a.shape[0] == 0:
            raise InputError(f"inputs {inputs}: array {name!r} holds no samples (shape {a.shape})")
    widest = max(math.prod(v["shape"]) for v in b.values.values())
    limits.check("batch_elements", max(a.shape[0] for a in arrays.values()) * widest,
                 f"{inputs}: samples x {widest} elements of the largest value")
    if engine == "rtl":
        stderr.print("simulating the RTL cycle by cycle (slow for large batches)", highlight=False)
    outputs, info = run(b, arrays, engine=engine, raw=raw, runner=rtl_runner)
    with atomic_write(out) as tmp:
        np.savez(tmp, **outputs)
    info["out"] = str(out)
    if json_out:
        emit_json(info)
        return
    shapes = ", ".join(f"{k} {tuple(v)}" for k, v in info["outputs"].items())
    stderr.print(f"{info['samples']} samples on {engine}: {shapes}", highlight=False)
    typer.echo(str(out))


def rtl_runner(bundle, codes: dict) -> dict:
    """int16 codes through the MAC array: hdl's compiler and its cycle-accurate simulation (the
    program `edgeflight rtl verify` checks against the golden model). InputError naming the first
    layer the array does not run."""
    import numpy as np

    from hdl.compiler import SUPPORTED_OPS, compile_bundle
    from hdl.params import ArrayConfig
    from hdl.sim import simulate

    for layer in bundle.layers:
        if layer["op"] not in SUPPORTED_OPS:
            raise InputError(f"layer {layer['name']!r} ({layer['op']}) is not supported by the RTL MAC array; "
                             "use --engine golden or c")
    program = compile_bundle(bundle, ArrayConfig())
    res = simulate(program, codes)
    return {name: np.asarray(res.outputs[name]).astype(np.int16) for name in program.outputs}


def register(app: typer.Typer, groups: dict) -> None:
    app.command("predict")(user_errors(predict))
