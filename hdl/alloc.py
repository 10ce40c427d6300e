"""Activation-memory allocation of a compiled program: liveness-based slot reuse.

Owns: placing every computed value of a layer program in the activation memory so that a
value's slots are reused once no later pass reads it. A value is live from the first pass
that references it (graph inputs: from the start) to the last pass that reads it (graph
outputs: to the end); values whose live ranges overlap never share a slot, so a pass never
writes where its own inputs are, and a pass's output may take the slots of values the
previous passes read for the last time (the drain between passes has written every result
before the next pass reads). Bases are multiples of N (every value's slot count is).
Must not: import amaranth or torch; change a value's internal layout (only its base).
"""

from __future__ import annotations


def _refs(item) -> list:
    """The ValueLayouts named in one init / stride entry of a compiler op."""
    if isinstance(item, tuple):
        return [v for v in item if hasattr(v, "nslots")]
    return []


def live_ranges(values: dict, ops: list, inputs: list, outputs: list) -> dict:
    """Root value name -> (first pass, last pass) it must hold its slots over; ops are the
    compiler's (kind, name, counts, strides, init, kw) tuples. Graph inputs start at -1,
    graph outputs end after the last pass."""
    end = len(ops)
    rng: dict = {}

    def root(v):
        return v.alias_of or v.name

    def touch(name, i):
        lo, hi = rng.get(name, (i, i))
        rng[name] = (min(lo, i), max(hi, i))

    for name in inputs:
        touch(root(values[name]), -1)
    for i, (_, _, _, strides, init, _) in enumerate(ops):
        for item in list(init.values()) + [s for vs in strides.values() for s in vs]:
            for v in _refs(item):
                touch(root(v), i)
    for name in outputs:
        touch(root(values[name]), end)
    return rng


def allocate(values: dict, ops: list, inputs: list, outputs: list) -> tuple:
    """Set every value's base (first fit in order of first use, slots freed after their last
    reader); aliases share their root's slots. Returns (slots used: the high-water mark,
    the live ranges)."""
    rng = live_ranges(values, ops, inputs, outputs)
    roots = [v for v in values.values() if v.alias_of is None]
    order = sorted(roots, key=lambda v: (rng.get(v.name, (len(ops) + 1,))[0], list(values).index(v.name)))
    placed: list = []  # (base, end, last pass)
    top = 0
    for v in order:
        first, last = rng.get(v.name, (len(ops) + 1, len(ops) + 1))  # never referenced: placed, never read
        live = sorted((b, e) for b, e, hi in placed if hi >= first)
        base = 0
        for b, e in live:
            if base + v.nslots <= b:
                break
            base = max(base, e)
        v.base = base
        placed.append((base, base + v.nslots, last))
        top = max(top, base + v.nslots)
    for v in values.values():
        if v.alias_of is not None:
            v.base = values[v.alias_of].base
    return top, rng
