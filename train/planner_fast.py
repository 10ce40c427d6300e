"""The fast paths of the 'wave' / 'wave_safe' planner networks' frozen layers (`train.planner_net`).

Owns: `wave_fast` (the arithmetic of the constructed wave and readout layers in few torch ops,
compiled by TorchScript on first use), `wave_features_numpy` (the features, or the fields, of
inputs on the encoding with one UAV cell per row, in numpy int16 with an exact early stop: the
batch-1 path, and the only fast path of 'wave_safe'), the readout's feature order
(`READOUT_PERM`), the 3^3-neighbourhood shifts of the flattened grid (`offsets_27`) and the
layer layout of the 'wave_safe' steps (`safe_steps`, plain data) that the numpy path computes.
Must not: hold weights or decide when the fast path applies (`QNetwork` does, and falls back
on its layers); tests/train compare the two.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from uav.world import ACTIONS


def _wave_fast(x: torch.Tensor, enc_w: torch.Tensor, enc_b: torch.Tensor, mix_w: torch.Tensor, mix_b: torch.Tensor,
               steps: int, block: float, gate: float, scale: float, perm: torch.Tensor, offsets: torch.Tensor,
               outside: float, field_only: bool) -> torch.Tensor:
    """The frozen layers of a 'wave' network with their constructed weights (`wave_config`), in
    few torch ops: x (B, N, N, N) -> the features (B, 53), or with field_only the channels
    (free, u, D) (B, 3, N, N, N). The grid is padded by one cell of obstacle code `outside`
    (an obstacle gives free = u = V = 0 and cost -B: what the layers' zero padding gives) and
    flattened, with a margin of M = (N+2)^2 + (N+2) + 1 on both sides, so a 3^3 neighbourhood is
    a shift by one of 27 `offsets`: the max-pool of a wave step is three 1-D max-pools
    (dilation 1, N+2, (N+2)^2) and the readout's one-hot 3^3 conv is a gather. The steps skip
    the ReLU: with every cost <= 0 and V0 <= B, relu(max W + c) = relu(relu(max W) + c), so one
    ReLU at the end gives the same D (an input off the encoding that breaks this returns an
    empty tensor: the caller runs the layers). tests/train compare this with the layers."""
    b, n = x.shape[0], x.shape[1]
    p = n + 2
    m = p * p + p + 1
    length = p * p * p
    xp = torch.nn.functional.pad(x, (1, 1, 1, 1, 1, 1), value=outside).reshape(b, length, 1)
    c = torch.matmul(torch.relu(xp * enc_w + enc_b), mix_w.t()) + mix_b  # (B, L, 4): V0, free, u, cost
    if bool(c[:, :, 3].max() > 0.0) or bool(c[:, :, 0].max() > min(block, gate)):
        return torch.empty(0)  # off the encoding (a cost above 0, a start above B): the caller runs the layers
    src = torch.zeros(b, 2, length + 2 * m, dtype=x.dtype, device=x.device)  # D, free with margins
    src[:, :, m:m + length] = torch.relu(c[:, :, 0:2]).transpose(1, 2)
    u = torch.relu(c[:, :, 2])
    cost = c[:, :, 3].reshape(b, 1, length).contiguous()
    buf = src[:, 0:1]
    inner = buf[:, :, m:m + length]
    mp = torch.nn.functional.max_pool1d
    for _ in range(steps):
        torch.add(mp(mp(mp(buf, 3, 1, 0, 1), 3, 1, 0, p), 3, 1, 0, p * p), cost, out=inner)
    inner.relu_()
    if field_only:
        out = torch.stack([src[:, 1, m:m + length], u, src[:, 0, m:m + length]], dim=1).view(b, 3, p, p, p)
        return out[:, :, 1:-1, 1:-1, 1:-1].contiguous()
    h = gate - gate * u  # (B, L) G (1 - u): the gate's offset, 0 at the UAV cell
    at = torch.nonzero(u > 0)  # (n, 2): batch row, cell
    one_each = at.shape[0] == b and bool(torch.equal(at[:, 0], torch.arange(b, device=x.device)))
    if not one_each:  # no UAV cell or several: every cell counts
        win = src.as_strided((b, 2, 2 * m + 1, length), (2 * (length + 2 * m), length + 2 * m, 1, 1))
        g = torch.relu(win.index_select(2, offsets) - h.view(b, 1, 1, length)).amax(-1).reshape(b, 54)
        return scale * g.index_select(1, perm)
    # one cell with u > 0 per row (D <= V0 <= G): every other cell gives relu(R - G) = 0
    r = src.gather(2, (offsets.view(1, 27) + at[:, 1:2]).view(b, 1, 27).expand(b, 2, 27))  # (B, 2, 27)
    g = torch.relu(r - h.gather(1, at[:, 1:2]).view(b, 1, 1)).reshape(b, 54)
    return scale * g.index_select(1, perm)


def safe_steps(layers: list, steps: int) -> None:
    """Append the 'wave_safe' wave steps (`train.planner_net.wave_config`) to `layers`, which end
    with the state (V0, free, target); the convs of every step share the first step's weights
    (the last step's final conv has its own: it gives D alone)."""
    first = {}
    for k in range(steps):
        c = 3
        for init, kernel in [("safe_first", 3)] + [("safe_level", 1)] * 4 + [
                ("safe_final_last" if k == steps - 1 else "safe_final", 1)]:
            out = _level_channels(c, init)
            spec = dict(type="conv3d", in_channels=c, out_channels=out, kernel=kernel, stride=1, padding=kernel // 2,
                        init=init, frozen=True)
            if (init, c) in first:
                spec["share"] = first[(init, c)]
            else:
                first[(init, c)] = len(layers)
            layers += [spec, dict(type="relu")]
            c = out


def _groups(c: int) -> tuple[int, int]:
    """A tree level's input of c channels: (triples, couples) before the 2 ride-along channels."""
    rest = c - 2
    return (rest // 3, 0) if rest % 3 == 0 else ((rest - 2) // 3, 1)


def _level_channels(c: int, init: str) -> int:
    """Output channels of a 'wave_safe' conv with c input channels."""
    if init == "safe_first":
        values = 27
    elif init == "safe_final":
        return 3
    elif init == "safe_final_last":
        return 1
    else:
        t, u = _groups(c)
        values = t + u
    return 3 * (values // 2) + 2 * (values % 2) + 2


def safe_level_init(w: torch.Tensor, b: torch.Tensor, init: str, block: float) -> None:
    """The constructed weights of a 'wave_safe' conv (`safe_steps`; w, b zeroed): the values of
    the level (each a linear map of the input) paired into (z - y, y, -y) triples (a last odd
    value into (y, -y)), then free and target."""
    from uav.moves import MOVE_BOXES

    cin = w.shape[1]
    if init == "safe_first":  # values: the 27 candidates from the state (V, free, target), kernel 3^3
        values = []
        for j, a in enumerate(ACTIONS):
            v = torch.zeros(cin, 3, 3, 3, dtype=w.dtype)
            v[0, int(a[0]) + 1, int(a[1]) + 1, int(a[2]) + 1] = 1.0
            for o in MOVE_BOXES[j]:
                v[1, o[0] + 1, o[1] + 1, o[2] + 1] += block
            values.append((v, -block * len(MOVE_BOXES[j])))
        v = torch.zeros(cin, 3, 3, 3, dtype=w.dtype)
        v[0, 1, 1, 1] = 1.0
        values.append((v, 0.0))
        ride = [(1, (1, 1, 1)), (2, (1, 1, 1))]
    else:  # values from the previous level's triples (sum r1 + r2 - r3) and couple (r1 - r2), kernel 1
        t, u = _groups(cin)
        values = []
        for i in range(t):
            v = torch.zeros(cin, 1, 1, 1, dtype=w.dtype)
            v[3 * i], v[3 * i + 1], v[3 * i + 2] = 1.0, 1.0, -1.0
            values.append((v, 0.0))
        if u:
            v = torch.zeros(cin, 1, 1, 1, dtype=w.dtype)
            v[3 * t], v[3 * t + 1] = 1.0, -1.0
            values.append((v, 0.0))
        ride = [(cin - 2, (0, 0, 0)), (cin - 1, (0, 0, 0))]
    if init in ("safe_final", "safe_final_last"):  # relu(max + cost), cost = -B + (B - 1) free + target
        (v, _), = values
        w[0] = v
        w[0, ride[0][0]][ride[0][1]] += block - 1.0
        w[0, ride[1][0]][ride[1][1]] += 1.0
        b[0] = -block
        if init == "safe_final":
            w[1, ride[0][0]][ride[0][1]] = 1.0
            w[2, ride[1][0]][ride[1][1]] = 1.0
        return
    o = 0
    for i in range(0, len(values) - 1, 2):
        (y, by), (z, bz) = values[i], values[i + 1]
        w[o], b[o] = z - y, bz - by
        w[o + 1], b[o + 1] = y, by
        w[o + 2], b[o + 2] = -y, -by
        o += 3
    if len(values) % 2:
        y, by = values[-1]
        w[o], b[o] = y, by
        w[o + 1], b[o + 1] = -y, -by
        o += 2
    w[o, ride[0][0]][ride[0][1]] = 1.0
    w[o + 1, ride[1][0]][ride[1][1]] = 1.0


_WAVE_FAST = None


def wave_fast(*args):
    """`_wave_fast`, compiled by TorchScript on first use (fewer interpreter overheads)."""
    global _WAVE_FAST
    if _WAVE_FAST is None:
        _WAVE_FAST = torch.jit.script(_wave_fast)
    return _WAVE_FAST(*args)


def _readout_perm() -> torch.Tensor:
    """Readout feature j (PLAN_FEATURES order) -> its index in the fast path's (D, free) x 3^3
    kernel-cell order (`_wave_fast`)."""
    cell = [(int(a[0]) + 1) * 9 + (int(a[1]) + 1) * 3 + int(a[2]) + 1 for a in ACTIONS]
    return torch.tensor(cell + [13] + [27 + k for k in cell], dtype=torch.long)


READOUT_PERM = _readout_perm()


def offsets_27(size: int) -> torch.Tensor:
    """Shifts of the 27 cells of a 3^3 neighbourhood (kernel order) in `_wave_fast`'s flattened
    padded grid, from its first cell."""
    p = size + 2
    return torch.tensor([i * p * p + j * p + k for i in range(3) for j in range(3) for k in range(3)])



_ON_ENCODING = np.zeros(21, dtype=bool)  # code + 10 for the §3.2.1 codes -10, 0, 1, 10
_ON_ENCODING[[0, 10, 11, 20]] = True


@functools.lru_cache(maxsize=8)
def _safe_tables(n: int) -> tuple:
    """For the flattened n^3 grid (C order): per move (ACTIONS order) its shift, the bit set of
    the cells from which it stays in the grid (then so does every cell of its box) and the
    indices (into the moves) of its box cells (`uav.moves.MOVE_BOXES`, the destination
    included); per cell its 3^3 neighbourhood in kernel order (-1 outside the grid); and the
    order and parts in which `_safe_wave_row` builds the moves' legality: per move (smaller
    boxes first) the moves whose boxes, all inside its own, cover its box but its destination
    (a corner diagonal: its three edge diagonals; an edge diagonal: its two faces; a face: none)."""
    from uav.moves import MOVE_BOXES

    flat = lambda o: int(o[0]) * n * n + int(o[1]) * n + int(o[2])  # noqa: E731
    moves = tuple(flat(a) for a in ACTIONS)
    cells = np.indices((n, n, n)).reshape(3, -1).T
    inside = tuple(_to_bits(((cells + a >= 0) & (cells + a < n)).all(axis=1)) for a in ACTIONS)
    boxes = tuple(tuple(moves.index(flat(o)) for o in box) for box in MOVE_BOXES)
    kernel = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])
    nb = cells[:, None, :] + kernel[None]
    hood = np.where(((nb >= 0) & (nb < n)).all(axis=2), (nb * [n * n, n, 1]).sum(axis=2), -1)
    order = sorted(range(len(boxes)), key=lambda j: len(boxes[j]))
    parts = []
    for j in order:
        rest = set(boxes[j]) - {j}
        subs = [i for i in rest if set(boxes[i]) <= set(boxes[j])]
        cover = [i for i in subs if not any(i != k and set(boxes[i]) < set(boxes[k]) for k in subs)]
        if set().union(*(set(boxes[i]) for i in cover)) != rest:  # no cover by smaller boxes: the cells one by one
            cover = []
        parts.append((j, tuple(cover)))
    return moves, inside, boxes, hood, tuple(parts)


def _to_bits(mask: np.ndarray) -> int:
    return int.from_bytes(np.packbits(mask, bitorder="little").tobytes(), "little")


def _from_bits(bits: int, length: int) -> np.ndarray:
    raw = np.frombuffer(bits.to_bytes((length + 7) // 8, "little"), dtype=np.uint8)
    return np.unpackbits(raw, bitorder="little")[:length].astype(bool)


def _safe_wave_row(free_bits: int, target_bits: int, n: int, steps: int, want: list | None):
    """The 'wave_safe' wave of one world as a breadth-first search from the target cells over
    the legal moves, on bit sets (Python ints, bit c = cell c of the flattened n^3 grid): a free
    cell joins at step t when a legal move (in the grid, its box free: `uav.moves`) leads from
    it to a cell that joined at step t - 1, which is when the wave step's max first gives it a
    positive value, K + 1 - t; it keeps that value (a longer walk gives less). want None:
    every free cell, up to K steps -> {t: bit set of the cells joining at step t}; want (the
    cells the readout reads): stop once each of them has joined or is not free, or after K
    steps -> {cell: t} for those that joined (targets: 0)."""
    moves, inside, boxes, _, parts = _safe_tables(n)
    legal = [0] * len(moves)  # per move: the cells from which it is legal (in the grid, its box free)
    for j, cover in parts:
        o = moves[j]
        m = inside[j] & (free_bits >> o if o >= 0 else free_bits << -o)  # bit c: cell c + o free (c + o inside)
        if not cover:  # a face (or no cover): 'free here' and the box's cells one by one
            m &= free_bits
            for i in boxes[j]:
                m &= free_bits >> moves[i] if moves[i] >= 0 else free_bits << -moves[i]
        else:  # the legal sets of smaller boxes covering the rest of the box (each includes 'free here')
            for i in cover:
                m &= legal[i]
        legal[j] = m
    up = [(o, m) for o, m in zip(moves, legal) if o >= 0]  # (shift, cells from which the move is legal)
    down = [(-o, m) for o, m in zip(moves, legal) if o < 0]
    reached = target_bits
    joined = {0: reached} if want is None else {c: 0 for c in want if (reached >> c) & 1}
    pending = -1 if want is None else sum(1 << c for c in want if (free_bits >> c) & 1 and c not in joined)
    front, t = reached, 0
    while t < steps and front and pending:
        t += 1
        new = 0
        for o, m in up:
            new |= (front >> o) & m
        for o, m in down:
            new |= (front << o) & m
        new &= ~reached
        reached |= new
        front = new
        hit = new & pending
        if hit and want is None:
            joined[t] = hit
        elif hit:
            pending &= ~hit
            joined.update((c, t) for c in want if (hit >> c) & 1)
    return joined


def wave_features_numpy(x: np.ndarray, steps: int, block: float, scale: float, perm: np.ndarray,
                        offsets: np.ndarray, safe: bool = False, field_only: bool = False) -> np.ndarray | None:
    """`_wave_fast`'s features (B, 53), or with field_only the channels (free, u, D)
    (B, 3, N, N, N), in numpy for the common case, or None where it does not apply (the caller
    then runs `wave_fast` or the layers): x (B, N, N, N) float32 holds only the §3.2.1 codes
    (-10, 0, 1, 10) with one UAV cell (1) per row, so the constructed encoding gives cost -1 on
    free cells, 0 at a target and -B on obstacles (and outside the grid) and V0 = K + 1 at a
    target: small integers, so the wave runs exactly in int16. safe: the 'wave_safe' step (max
    over the legal moves and the cell itself, `wave_config`), else the 3^3 max-pool. The steps
    skip the ReLU (one at the end gives the same D: a positive value comes only from a walk from
    the target over legal moves). A cell's value is final from the step the wave first reaches
    it (positive), so the features' wave stops once each of the 27 cells the readout reads is
    reached or an obstacle (or after K steps); cells further away may then differ from all K
    steps. The readout's gate is 0 at the UAV cell, so the features are the scaled D and free of
    its 27 cells. At batch 1 a numpy call costs a few microseconds where a torch op costs tens."""
    if safe:
        return safe_features_numpy(x, steps, scale, perm, field_only)
    b, n = x.shape[0], x.shape[1]
    p = n + 2
    m = p * p + p + 1
    length = p * p * p
    flat = x.reshape(b, n * n * n)
    xi = flat.astype(np.int16)
    if not np.array_equal(xi, flat):
        return None
    code = np.clip(xi + 10, 0, 20)  # -10 -> 0 (obstacle), 0 -> 10, 1 -> 11 (UAV), 10 -> 20 (target)
    if not _ON_ENCODING[code].all():
        return None
    uav_cell = code == 11
    if not (uav_cell.sum(axis=1) == 1).all():
        return None
    blk = -int(block)
    cost = np.full((b, p, p, p), blk, dtype=np.int16)  # outside the grid: an obstacle
    cost[:, 1:-1, 1:-1, 1:-1] = np.where(code == 0, np.int16(blk), np.where(code == 20, np.int16(0), np.int16(-1))
                                         ).reshape(b, n, n, n)
    cost = cost.reshape(b, length)
    v = np.zeros((b, length + 2 * m), dtype=np.int16)
    v[:, m:m + length].reshape(b, p, p, p)[:, 1:-1, 1:-1, 1:-1] = (code == 20).reshape(b, n, n, n) * (steps + 1)
    f = uav_cell.argmax(axis=1)
    uav = (f // (n * n) + 1) * p * p + (f // n % n + 1) * p + f % n + 1  # the UAV cells in the padded grid
    rows = np.arange(b)
    cells = uav[:, None] + offsets[None, :] - m  # (B, 27) padded-grid cells around the UAV (kernel order)
    obstacle27 = cost[rows[:, None], cells] == blk
    k = 0
    while k < steps:
        a = v
        for d in (1, p, p * p):  # the 3^3 max-pool as three 1-D max-pools (dilation 1, p, p^2)
            w = a.shape[1] - 2 * d
            o = np.maximum(a[:, :w], a[:, d:d + w])
            a = np.maximum(o, a[:, 2 * d:2 * d + w], out=o)
        np.add(a, cost, out=v[:, m:m + length])
        k += 1
        if not field_only and k < steps and ((v[rows[:, None], cells + m] > 0) | obstacle27).all():
            break
    if field_only:
        d = np.maximum(v[:, m:m + length], 0).reshape(b, p, p, p)[:, 1:-1, 1:-1, 1:-1]
        out = np.stack([(code != 0).reshape(b, n, n, n), uav_cell.reshape(b, n, n, n), d], axis=1)
        return out.astype(np.float32)
    d27 = np.maximum(v[rows[:, None], cells + m], 0).astype(np.float32)
    return np.float32(scale) * np.concatenate([d27, (~obstacle27).astype(np.float32)], axis=1)[:, perm]




def safe_features_numpy(x: np.ndarray, steps: int, scale: float, perm: np.ndarray, field_only: bool = False
                        ) -> np.ndarray | None:
    """`wave_features_numpy` of the 'wave_safe' / 'wave_far' waves: the breadth-first search of
    `_safe_wave_row` per world (the features' search stops once the 27 cells the readout reads
    are final, or after K steps); None off the encoding (codes other than -10, 0, 1, 10, or not
    one UAV cell per row): the caller then runs the layers."""
    b, n = x.shape[0], x.shape[1]
    flat = x.reshape(b, n * n * n)
    uav_cell = flat == 1.0
    if not ((flat == 0.0) | uav_cell | (flat == -10.0) | (flat == 10.0)).all() or not (uav_cell.sum(1) == 1).all():
        return None
    free, target = flat != -10.0, flat == 10.0
    if field_only:
        d = np.zeros((b, n ** 3), dtype=np.float32)
        for r in range(b):
            for t, bits in _safe_wave_row(_to_bits(free[r]), _to_bits(target[r]), n, steps, None).items():
                d[r, _from_bits(bits, n ** 3)] = steps + 1 - t
        return np.stack([free, uav_cell, d], axis=1).reshape(b, 3, n, n, n).astype(np.float32)
    hood = _safe_tables(n)[3][uav_cell.argmax(axis=1)].tolist()  # (B, 27) cells around the UAV, -1 outside
    out = np.empty((b, 54), dtype=np.float32)
    for r in range(b):
        free_bits, cells = _to_bits(free[r]), hood[r]
        joined = _safe_wave_row(free_bits, _to_bits(target[r]), n, steps, [c for c in cells if c >= 0])
        out[r, :27] = [steps + 1 - joined[c] if c in joined else 0 for c in cells]
        out[r, 27:] = [c >= 0 and (free_bits >> c) & 1 for c in cells]
    return np.float32(scale) * out[:, perm]
