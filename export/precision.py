"""Per-layer precision: a config (YAML or JSON, hls4ml-like `default` + per-layer entries) that
narrows weights, biases and activations below the bundle's int16/int32 words.

Owns: reading and checking the config (`load_precision`, `check_precision`) and the per-layer
lookup (`layer_precision`). The quantizer applies it (export.quantize); the bundle arithmetic
is unchanged: narrower codes are still int16/int32 words, so golden, C, RTL and the QDQ ONNX
all honour a config without knowing it exists.

Config::

    default: {weight_bits: 16, bias_bits: 32, activation_bits: 16, rounding: half_up}
    layers:
      fc1: {weight_bits: 8}
      conv2: {activation_bits: 10, rounding: floor}

- weight_bits (2..16): weight codes lie in +-(2^(b-1) - 1); the format is the finest that fits.
- bias_bits (2..32): bias codes (at accumulator scale) lie in +-(2^(b-1) - 1); the weight format
  is coarsened until they fit.
- activation_bits (2..16): the layer's output format is chosen so that its calibrated range
  (times the headroom) fits +-(2^(b-1) - 1), and its codes are clipped to that range (a clip
  activation; after a LeakyReLU the clip is not applied and the report says so).
- rounding: how weights and biases are quantized: `half_up` (nearest, ties up; default) or
  `floor` (truncation toward minus infinity). Every right shift inside the arithmetic stays
  round half up (docs/bundle-format.md 4.1).
Layer names are the bundle's (`edgeflight inspect`), i.e. the conv/dense/add a BatchNorm or
activation was folded into.
Must not: import torch.
"""

from __future__ import annotations

import json
from pathlib import Path

from uav.errors import InputError

FIELDS = {"weight_bits": (2, 16), "bias_bits": (2, 32), "activation_bits": (2, 16)}
ROUNDING = ("half_up", "floor")
DEFAULT = {"weight_bits": 16, "bias_bits": 32, "activation_bits": 16, "rounding": "half_up"}


def _check_entry(entry, where: str) -> dict:
    if not isinstance(entry, dict):
        raise InputError(f"precision {where} must be a mapping, got {type(entry).__name__}")
    out = {}
    for k, v in entry.items():
        if k in FIELDS:
            lo, hi = FIELDS[k]
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise InputError(f"precision {where}.{k} must be an integer in {lo}..{hi}, got {v!r}")
            out[k] = int(v)
        elif k == "rounding":
            if v not in ROUNDING:
                raise InputError(f"precision {where}.rounding must be one of {', '.join(ROUNDING)}, got {v!r}")
            out[k] = v
        else:
            raise InputError(f"precision {where}: unknown field {k!r} (known: {', '.join([*FIELDS, 'rounding'])})")
    return out


def check_precision(cfg) -> dict:
    """A parsed config -> {"default": {...}, "layers": {name: {...}}} with defaults filled in."""
    if not isinstance(cfg, dict):
        raise InputError("precision config must be a mapping with 'default' and/or 'layers'")
    unknown = set(cfg) - {"default", "layers"}
    if unknown:
        raise InputError(f"precision config: unknown top-level key(s) {sorted(unknown)}; use 'default' and 'layers'")
    default = {**DEFAULT, **_check_entry(cfg.get("default", {}), "default")}
    layers = cfg.get("layers", {}) or {}
    if not isinstance(layers, dict):
        raise InputError("precision 'layers' must map layer names to entries")
    return {"default": default, "layers": {str(k): _check_entry(v, f"layers.{k}") for k, v in layers.items()}}


def load_precision(path) -> dict:
    """Read a YAML (.yaml/.yml) or JSON config file; InputError (one line) on any defect."""
    path = Path(path)
    text = path.read_text()
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            cfg = yaml.safe_load(text)
        else:
            cfg = json.loads(text)
    except Exception as exc:  # noqa: BLE001 - yaml and json raise their own error types
        raise InputError(f"{path} is not valid {'YAML' if path.suffix.lower() in ('.yaml', '.yml') else 'JSON'} "
                         f"({type(exc).__name__})") from None
    return check_precision(cfg)


def layer_precision(cfg: dict | None, name: str) -> dict:
    """The effective entry of layer `name` (the default where the config says nothing)."""
    if cfg is None:
        return dict(DEFAULT)
    return {**cfg["default"], **cfg["layers"].get(name, {})}


def unknown_layers(cfg: dict | None, names) -> list:
    """Config layer names that are not layers of the bundle (a typo would otherwise be silent)."""
    if cfg is None:
        return []
    return sorted(set(cfg["layers"]) - set(names))
