"""Width-exact building blocks, so the generated Verilog lints clean under Verilator.

Owns: the few idioms whose direct Amaranth spelling makes yosys' Verilog writer emit mixed
operand widths or incompletely covered `case` statements: `select` (an index into a list of
values, padded to every value the index can take), `equals` (comparison with a constant of
the operand's own width), `is_zero`, and `widen` (a value sign- or zero-extended to a
given width through an assignment, which the writer spells as an explicit concatenation).
Must not: change any value: each helper computes exactly what the plain expression does.
"""

from __future__ import annotations

from amaranth.hdl import Array, Const, Signal, Value, signed, unsigned


def select(items, index: Value):
    """items[index] with the list padded (repeating its last element) to 2**len(index)
    entries: every case of the generated `case` is covered. Indices past the end take the
    last item, which the callers never index (their index is bounded by the list length)."""
    items = list(items)
    full = 1 << len(index)
    if len(items) > full:
        raise ValueError(f"{len(items)} items cannot be indexed by {len(index)} bits")
    return Array(items + [items[-1]] * (full - len(items)))[index]


def equals(x, value: int) -> Value:
    """x == value with the constant at x's own width and signedness."""
    x = Value.cast(x)
    if value == 0:
        return ~x.any()
    return x == Const(value, x.shape())


def is_zero(x) -> Value:
    return ~Value.cast(x).any()


def widen(m, x, width: int, name: str | None = None, is_signed: bool | None = None) -> Signal:
    """A comb signal of `width` bits holding x (sign-extended when x is signed)."""
    x = Value.cast(x)
    sgn = x.shape().signed if is_signed is None else is_signed
    s = Signal(signed(width) if sgn else unsigned(width), name=name)
    m.d.comb += s.eq(x)
    return s
