"""Placement of a channel concat of 4-D maps on the MAC array's lanes.

Owns: which parts (and which N-channel chunk of each) a pass of the concat reads for every
group of N output channels, and the refusal of placements the bank rotation cannot do.
`hdl.compiler` builds the passes from it.
Must not: import amaranth or torch.
"""

from __future__ import annotations

from uav.errors import InputError


def concat_items(layer, parts, n: int) -> dict:
    """Channel concat of 4-D maps, per group of N output channels: [(part, e offset, shift)].
    Lane l of group g reads its part's chunk row rotated by the part's channel offset r
    (split N: bank (e + l) % N, e = chunk + (N - r) % N), so every lane outside the part reads
    one of the part's padding slots (zeros); a part is whole chunks from an aligned offset, or
    fits the rest of one group."""
    items, off = {}, 0
    for src, sh in parts:
        c = src.shape[0]
        g, r = divmod(off, n)
        if src.cs % n or (r and r + c > n):
            raise InputError(f"layer {layer['name']!r}: op 'concat' of 4-D maps: part {src.name!r} ({c} channels "
                             f"at channel {off}) straddles a group of the {n} lanes, which the array cannot place")
        for j in range(-(-c // n) if not r else 1):
            items.setdefault(g + j, []).append((src, j * n + (n - r) % n, sh))
        off += c
    if any(len(v) > 2 or (len(v) == 2 and v[0][0].cs != v[1][0].cs) for v in items.values()):
        raise InputError(f"layer {layer['name']!r}: op 'concat' of 4-D maps with more than two parts (or two of "
                         f"different channel strides) in one group of {n} lanes is not supported by the MAC array")
    return items
