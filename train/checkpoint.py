"""The checkpoint contract between `train` and `export` (DESIGN.md).

A checkpoint is one file written with `torch.save` and loadable with
`torch.load(path, weights_only=True)`: a dict of plain data and tensors only, never pickled
code objects::

    {
      "format": "edgeflight-checkpoint",
      "version": 1,
      "kind": "planner_dqn" | "tracker_actor" | ...,   # which network family
      "config": {...},        # JSON-able dict: everything needed to rebuild the network
      "state_dict": {...},    # name -> tensor (BatchNorm buffers included)
      "meta": {...},          # JSON-able: training steps, seeds, metrics, wall time, ...
      "extra": {...},         # optional tensors/plain data: optimizer state, replay, RNG (resume)
      "digest": "sha256:...", # uav.integrity.tensor_digest of config + state_dict
    }

`export` reads these files with torch alone (it never imports `train`), so `config` must
spell out the architecture (layer sizes, activations, output scaling) in plain data; see
docs/checkpoint-format.md. `load_checkpoint` raises `uav.errors.InputError` (one line) on a
file that is missing, unreadable or breaks the contract, and on one whose tensors or config do
not match its digest (torch's zip reader does not check the archive's CRCs, so a flipped byte
would otherwise load as a different weight). A checkpoint without a digest (written before
digests existed) is refused unless the user allows it (`edgeflight --allow-no-digest`,
uav.integrity); it then loads with one warning line on stderr.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from uav.errors import InputError
from uav.files import atomic_write
from uav.integrity import tensor_digest, verify_digest

FORMAT = "edgeflight-checkpoint"
VERSION = 1


def _check_plain(name: str, value: Any) -> None:
    try:
        json.dumps(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"checkpoint {name} must be JSON-able plain data: {exc}") from None


def save_checkpoint(path: str | os.PathLike, kind: str, config: dict, state_dict: dict,
                    meta: dict | None = None, extra: dict | None = None) -> Path:
    """Write a checkpoint atomically (temp file + rename, so an interrupted save loses nothing)."""
    _check_plain("config", config)
    _check_plain("meta", meta or {})
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "kind": str(kind),
        "config": config,
        "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()},
        "meta": meta or {},
        "extra": extra or {},
    }
    payload["digest"] = state_digest(config, payload["state_dict"])
    path = Path(path)
    with atomic_write(path) as tmp:
        torch.save(payload, tmp)
    return path


def state_digest(config: dict, state_dict: dict) -> str:
    """The checkpoint digest (uav.integrity) of a config and a state dict of CPU tensors."""
    return tensor_digest(config, {k: v.detach().cpu().numpy() for k, v in state_dict.items()})


def load_checkpoint(path: str | os.PathLike, kind: str | None = None) -> dict:
    """Load and validate a checkpoint; InputError (one line) on anything wrong."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {path} does not exist or is not a file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise InputError(f"{path} is not a readable checkpoint ({type(exc).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path} is not an edgeflight checkpoint (missing format tag)")
    if data.get("version") != VERSION:
        raise InputError(f"{path}: unsupported checkpoint version {data.get('version')!r} (expected {VERSION})")
    if kind is not None and data.get("kind") != kind:
        raise InputError(f"{path} holds a {data.get('kind')!r} checkpoint, expected {kind!r}")
    for key in ("config", "state_dict", "meta"):
        if not isinstance(data.get(key), dict):
            raise InputError(f"{path}: checkpoint field {key!r} is missing or not a dict")
    for name, tensor in data["state_dict"].items():
        if not isinstance(tensor, torch.Tensor):
            raise InputError(f"{path}: state_dict entry {name!r} is not a tensor")
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise InputError(f"{path}: state_dict entry {name!r} contains NaN or inf")
    verify_digest(path, data.get("digest"), lambda: state_digest(data["config"], data["state_dict"]))
    return data
