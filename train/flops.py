"""Training FLOPs counted by torch, not estimated: every forward and backward of a training run.

Owns: `FlopLedger`, which runs a training step's network calls and adds their FLOPs as
`torch.utils.flop_counter.FlopCounterMode` counts them (2 FLOPs per multiply-accumulate of the
convolutions and matrix products, forward and backward; elementwise ops, as torch's counter
does, count 0).

Counting every call under FlopCounterMode costs ~8x the call itself on CPU, so the ledger
counts each distinct call once -- keyed by what the caller names it, the input shapes and the
network's parameter count (a pruned network is a new key) -- and adds that count for every
later call with the same key. Shapes are static in these loops, so this equals counting every
call; `tests/train/test_flops.py` checks the two agree.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode


def _shape_key(value) -> tuple:
    if hasattr(value, "shape"):  # torch tensors and numpy arrays
        return tuple(value.shape)
    if isinstance(value, dict):
        return tuple((k, _shape_key(v)) for k, v in sorted(value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_shape_key(v) for v in value)
    return ()


def param_count(net: torch.nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


class FlopLedger:
    """Total training FLOPs of the calls run through `count`."""

    def __init__(self):
        self.total = 0
        self.calls = 0
        self._cache: dict[tuple, int] = {}

    def count(self, name: str, net: torch.nn.Module, inputs, fn: Callable[[], Any]) -> Any:
        """Run fn() (the network calls of one step, e.g. a forward, or a loss and its backward)
        and add its FLOPs. `name`, the shapes of `inputs` and the net's size form the key."""
        key = (name, _shape_key(inputs), param_count(net))
        self.calls += 1
        if key in self._cache:
            out = fn()
            self.total += self._cache[key]
            return out
        with FlopCounterMode(display=False) as mode:
            out = fn()
        flops = int(mode.get_total_flops())
        self._cache[key] = flops
        self.total += flops
        return out


__all__ = ["FlopLedger", "param_count"]
