"""Resource limits: how large an input may be before any work or allocation starts.

Owns: the one table of limits (`DEFAULTS`) that the readers (the `.ef16` bundle reader) and the
command-line count options check, the override rule, and `check`, which refuses in one line
(InputError) naming the limit and how to raise it. docs/limits.md lists them for users.

A limit is raised for one run by the `edgeflight --limit NAME=VALUE` option (repeatable) or,
for every process started from a shell, by the environment variable
``EDGEFLIGHT_LIMITS="NAME=VALUE,NAME=VALUE"``; an override given in the process (`override`)
wins over the environment. Limits exist so that a hostile or mistaken file or option is
refused in well under a second and a gigabyte, not after minutes of work or a MemoryError.
Must not: import anything beyond the standard library and uav.errors.
"""

from __future__ import annotations

import os

from uav.errors import InputError

ENV = "EDGEFLIGHT_LIMITS"

#: name -> (default, what it bounds). Defaults leave ample room above the shipped and the
#: dissertation-size models (the full-size planner: 1.6 M parameters, 9.5 M MACs per sample).
DEFAULTS: dict[str, tuple[int, str]] = {
    "value_elements": (1 << 22, "elements of one value (a layer's input or output) per sample"),
    "bundle_elements": (1 << 24, "elements of all values of a bundle together per sample"),
    "tensor_elements": (1 << 22, "elements of one weight, bias or table tensor"),
    "bundle_params": (1 << 24, "elements of all tensors of a bundle together"),
    "layers": (4096, "layers of a bundle"),
    "work": (1 << 31, "multiply-accumulates and pooling/elementwise operations per sample"),
    "json_depth": (64, "nesting depth of a bundle's JSON header"),
    "scenarios": (1_000_000, "scenarios a command generates or evaluates"),
    "world_size": (64, "cells per axis N of an N^3 grid world"),
    "world_cells": (1 << 24, "grid cells of all generated scenarios together (scenarios x N^3)"),
    "decisions": (100_000, "planner decisions per episode (eval planner --w-max)"),
    "population": (10_000, "GA population"),
    "generations": (10_000, "GA generations"),
    "ga_evaluations": (1_000_000, "GA fitness evaluations (population x generations)"),
    "samples": (1_000_000, "synthetic calibration samples"),
    "batch_elements": (1 << 26, "samples of a batch x elements of the model's largest value"),
    "npz_bytes": (1 << 28, "bytes of the arrays of an input .npz file once decompressed"),
}

_overrides: dict[str, int] = {}


def _parse(text: str, source: str) -> dict[str, int]:
    out = {}
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        name, sep, value = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in DEFAULTS:
            raise InputError(f"{source}: {item!r} is not NAME=VALUE with NAME one of {', '.join(DEFAULTS)}")
        number = _positive_int(value)
        if number is None or number < 1:
            raise InputError(f"{source}: limit {name} must be a positive integer, got {value!r}")
        out[name] = number
    return out


def _positive_int(text: str) -> int | None:
    """'1000' or '1e6' -> int; None for anything that is not a whole number."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        f = float(text)
    except ValueError:
        return None
    return int(f) if f == f and abs(f) != float("inf") and f == int(f) else None


def override(text: str, source: str = "--limit") -> None:
    """Raise (or lower) limits for this process: 'NAME=VALUE[,NAME=VALUE]'. InputError on a
    name that is not a limit or a value that is not a positive integer."""
    _overrides.update(_parse(text, source))


def reset() -> None:
    """Forget the in-process overrides (the environment still applies)."""
    _overrides.clear()


def limit(name: str) -> int:
    """The limit `name` in force: in-process override > EDGEFLIGHT_LIMITS > default."""
    if name in _overrides:
        return _overrides[name]
    env = os.environ.get(ENV)
    if env:
        value = _parse(env, ENV).get(name)
        if value is not None:
            return value
    return DEFAULTS[name][0]


def check(name: str, value: int, what: str) -> int:
    """`value` if it is within the limit `name`, else InputError (one line) naming `what`, the
    limit and how to raise it. Python ints: products of huge shapes do not overflow."""
    bound = limit(name)
    if value > bound:
        raise InputError(f"{what} = {value:,} exceeds the limit {name} = {bound:,} "
                         f"(raise it with --limit {name}=N; see docs/limits.md)")
    return value


__all__ = ["DEFAULTS", "ENV", "check", "limit", "override", "reset"]
