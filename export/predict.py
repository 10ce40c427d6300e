"""Run a bundle as a user would: named inputs in, named outputs out, on one of three engines
that compute identical codes: the golden model, the generated C kernel (compiled with the host
gcc) or the RTL of the MAC array (a `runner` the caller passes: export never imports hdl;
`edgeflight predict` passes hdl's compiler and cycle-accurate simulator, the path
`edgeflight rtl verify` checks).

Owns: matching an .npz of inputs to the bundle (by input name; the bundle's per-sample shape
or, for models imported from ONNX/torch, the source model's shape, batch axis first; a single
sample may omit the batch axis), physical values in/out (or int16 codes with raw=True), and
the float <-> code boundary.
Must not: import torch or hdl.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from export.bundle import Bundle
from export.golden import GoldenModel
from uav.errors import InputError

ENGINES = ("golden", "c", "rtl")


def _source_shape(bundle: Bundle, name: str) -> tuple | None:
    shp = bundle.meta.get("onnx_shapes", {}).get(name)
    return None if shp is None else tuple(int(d) for d in shp[1:])


def match_inputs(bundle: Bundle, arrays: dict, raw: bool) -> dict:
    """Arrays by input name -> (B, *bundle shape); InputError naming what does not fit."""
    names = [it["name"] for it in bundle.inputs]
    missing = [n for n in names if n not in arrays]
    if missing:
        raise InputError(f"inputs lack {missing} (the model's inputs are {names}; given {sorted(arrays)})")
    out, batch = {}, None
    for it in bundle.inputs:
        name, shape = it["name"], tuple(it["shape"])
        a = np.asarray(arrays[name])
        src = _source_shape(bundle, name)
        if a.shape in (shape, src):
            a = a[None]
        if a.shape[1:] != shape:
            if src is not None and a.shape[1:] == src:
                a = a.reshape((a.shape[0], *shape))
            else:
                want = f"(B, {', '.join(map(str, src or shape))})"
                raise InputError(f"input {name!r} must have shape {want}, got {a.shape}")
        if raw:
            if not np.issubdtype(a.dtype, np.integer):
                raise InputError(f"--raw: input {name!r} must hold int16 codes, got {a.dtype}")
            if a.size and (a.min() < -32768 or a.max() > 32767):
                raise InputError(f"--raw: input {name!r} has codes outside int16")
        elif not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
            raise InputError(f"input {name!r} must be real numbers, got {a.dtype}")
        if batch is not None and a.shape[0] != batch:
            raise InputError(f"inputs have different batch sizes ({batch} and {a.shape[0]})")
        batch = a.shape[0]
        out[name] = a.astype(np.int16) if raw else a.astype(np.float64)
    return out


def run_engine(bundle: Bundle, codes: dict, engine: str, runner=None) -> dict:
    """int16 input codes -> int16 output codes on `engine`; runner(bundle, codes) runs "rtl"."""
    if engine not in ENGINES:
        raise InputError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "golden":
        return GoldenModel(bundle).run_codes(codes)
    if engine == "c":
        from export.c_export import c_identifier, compile_c, run_c, write_c

        if shutil.which("gcc") is None:
            raise InputError("the c engine needs gcc, which is not installed")
        with tempfile.TemporaryDirectory() as tmp:
            write_c(bundle, tmp)
            try:
                exe = compile_c(tmp, c_identifier(bundle.name))
                return run_c(exe, bundle, codes)
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                raise RuntimeError(f"C engine failed: {exc}") from None
    if runner is None:
        raise InputError("the rtl engine runs from `edgeflight predict` (hdl is not a dependency of export)")
    return runner(bundle, codes)


def predict(bundle: Bundle, arrays: dict, engine: str = "golden", raw: bool = False,
            runner=None) -> tuple[dict, dict]:
    """Inputs by name -> (outputs by name, info). Physical values (docs/bundle-format.md 4.7:
    quantize, run, dequantize, scale/offset) unless raw (int16 codes in and out). Outputs take the
    source model's shape when the bundle came from ONNX/torch."""
    feeds = match_inputs(bundle, arrays, raw)
    model = GoldenModel(bundle)
    stats: dict = {}
    codes = feeds if raw else model.quantize_inputs(feeds, stats)
    out = run_engine(bundle, codes, engine, runner)
    res = out if raw else model.to_physical(out)
    final = {}
    for it in bundle.outputs:
        v = np.asarray(res[it["name"]])
        src = _source_shape(bundle, it["name"])
        final[it["name"]] = v.reshape((v.shape[0], *src)) if src is not None else v
    info = {"engine": engine, "samples": int(next(iter(codes.values())).shape[0]), "raw": raw,
            "inputs_saturated": {k.split(":", 1)[1]: int(v) for k, v in stats.items()},
            "outputs": {k: list(v.shape) for k, v in final.items()}}
    return final, info


def load_npz(path) -> dict:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise InputError(f"{path} is an .npy array; give an .npz with one array per input name")
            return {k: data[k] for k in data.files}
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - numpy raises many types for bad files
        raise InputError(f"{path} is not a readable .npz file ({type(exc).__name__})") from None
