"""The DQN waypoint planner's Q-network (§3.2.2, Table 5.1) from plain data.

Owns the architectures: 'default' / 'thesis' (Conv3d + batch norm + pooling on the grid, the
9-vector joined before the FC layers) and 'plan' (a value-propagation stack at full grid
resolution, see `plan_layers` and docs/planner-training.md), all with 26 Q outputs in
`uav.world.ACTIONS` order; their plain-data description (the checkpoint `config`,
`network_config`), the module rebuilt from that data (`QNetwork`, `build_network`: torch alone,
no other train code, so export/ can do the same; the tied Q head is `train.planner_head`), and their
size (`count_params`, `count_flops`).
Must not: train, act or know the environment beyond its state and action sizes.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn

from train.planner_env import N_ACTIONS, STATE_DIM
from train.planner_fast import READOUT_PERM, offsets_27, safe_level_init, safe_steps, wave_fast, wave_features_numpy
from train.planner_head import (  # noqa: F401 (TiedPlanHead: the head's home, imported from here too)
    PLAN_FEATURE_SCALE,
    PLAN_FEATURES,
    PLAN_HIDDEN,
    TiedPlanHead,
)
from uav.errors import InputError
from uav.world import ACTIONS

BN_EPS = 1e-3  # batch-norm epsilon: bounds the gain on features that are nearly constant
BN_MOMENTUM = 0.01  # running-statistics momentum: smooth statistics, slowly moving Q targets
BN_GAMMA_INIT = 0.1  # initial BN scale (see QNetwork)
SMALL_BATCH = 4  # up to this many rows (no autograd) the head runs in numpy (`QNetwork._numpy_head`)


def network_config(preset: str, size: int) -> dict:
    """Plain-data architecture of the Q-network for a preset and grid size N.

    Layers run in order on the grid tensor (B, 1, N, N, N); 'concat_state' flattens nothing
    itself: it joins the scaled 9-vector to the flattened features (B, C) -> (B, C + 9).
    The first conv is unpadded; the second is padded only when the map left after pooling is
    smaller than its kernel; the third conv's kernel covers the whole remaining map (2^3 for
    N = 10, as Table 5.1), so the features are (B, C3, 1, 1, 1).
    """
    if preset == "plan":
        return plan_config(size)
    if preset == "wave":
        return wave_config(size)
    if preset == "wave_safe":
        return wave_config(size, safe=True)
    if preset == "wave_far":
        return wave_config(size, steps=FAR_STEPS, safe=True)
    if preset == "wave_dist":  # 'wave_far' whose head reads the moves left, not arrival times
        return {**wave_config(size, steps=FAR_STEPS, safe=True), "preset": "wave_dist", "head_inputs": "distance"}
    if preset == "default":
        c1, c2, c3, fc = 16, 32, 64, (128, 128)
    elif preset == "thesis":
        c1, c2, c3, fc = 128, 256, 256, (512,)
    else:
        raise InputError(f"unknown preset {preset!r}; choose 'default', 'thesis', 'plan', 'wave', 'wave_safe', "
                         "'wave_far' or 'wave_dist'")
    if size < 3:
        raise InputError(f"the Q-network needs grids of at least 3 cells per axis, got {size}")
    layers = []
    s = size - 2  # conv1 3^3, no padding
    layers.append(dict(type="conv3d", in_channels=1, out_channels=c1, kernel=3, stride=1, padding=0))
    if s >= 2:  # pool before batch norm: the same features, 8x cheaper BN on CPU
        layers.append(dict(type="maxpool3d", kernel=2, stride=2, ceil_mode=True))
        s = math.ceil(s / 2)
    layers += [dict(type="batchnorm3d", features=c1, eps=BN_EPS, momentum=BN_MOMENTUM), dict(type="relu")]
    pad2 = 0 if s >= 3 else 1
    s = s + 2 * pad2 - 2
    layers += [dict(type="conv3d", in_channels=c1, out_channels=c2, kernel=3, stride=1, padding=pad2),
               dict(type="batchnorm3d", features=c2, eps=BN_EPS, momentum=BN_MOMENTUM), dict(type="relu")]
    layers += [dict(type="conv3d", in_channels=c2, out_channels=c3, kernel=s, stride=1, padding=0),
               dict(type="batchnorm3d", features=c3, eps=BN_EPS, momentum=BN_MOMENTUM), dict(type="relu")]
    layers += [dict(type="flatten"), dict(type="concat_state", features=STATE_DIM)]
    width = c3 + STATE_DIM
    for hidden in fc:
        layers += [dict(type="linear", in_features=width, out_features=hidden), dict(type="relu")]
        width = hidden
    layers.append(dict(type="linear", in_features=width, out_features=N_ACTIONS))
    return {
        "preset": preset,
        "grid_size": size,
        "inputs": {"grid": [1, size, size, size], "state": [STATE_DIM]},
        "input_scale": {"grid": 0.1, "state": 1.0},
        "layers": layers,
        "outputs": N_ACTIONS,
        "output": "Q values of the 26 actions (uav.world.ACTIONS order)",
    }


# ---------------------------------------------------------------------------------------
# 'plan': value propagation at full grid resolution
# ---------------------------------------------------------------------------------------
PLAN_STEPS = 16  # wave steps K: arrival times are exact up to K moves from the target
PLAN_BLOCK = 27  # obstacle weight of the wave step: more than the 27 cells a wave can count
PLAN_GATE = 32.0  # gate offset: larger than every readout feature (arrival times <= K + 1)


def plan_config(size: int, steps: int = PLAN_STEPS) -> dict:
    """'plan' preset: the Table 5.1 grid (unscaled: obstacle -10, target 10, UAV 1, free 0) ->

    encode (1x1x1 convs + ReLU, integer weights): channels r (wave front, starts at the
    target), free (1 in free in-grid cells; zero padding reads as blocked), u (the UAV cell
    indicator relu(x) - 2 relu(x - 1) + relu(x - 2)), D (arrival time);
    K wave steps (one 3^3 conv + ReLU and one 1x1x1 conv + ReLU each, weights shared across
    the steps): a free cell joins the front one step after a cell of its 3^3 neighbourhood,
    and D counts the steps it has been in it, so D = K + 1 - (moves to the target) within K
    moves and 0 beyond (and on obstacles);
    readout: a 3^3 conv brings D of the 27 cells around each cell and 'free' of its 26
    neighbours into channels, a 1x1x1 conv gates them with the UAV indicator
    (relu(f + G u - G): zero everywhere but at the UAV cell) and a max-pool over the whole
    grid picks the UAV cell's features without indexing;
    Q head: the features joined with the 9-vector, one hidden ReLU layer of PLAN_HIDDEN units
    per move and one Q value per move, all 26 moves with the same weights on the same kind of
    inputs (`TiedPlanHead`; plain dense layers once trained, block-structured).
    The layers up to the pool are 'frozen' (weights set by construction, `plan_init`); the
    trainer learns the head.
    """
    if size < 3:
        raise InputError(f"the Q-network needs grids of at least 3 cells per axis, got {size}")
    if int(steps) < 1:
        raise InputError(f"the plan network needs at least one wave step, got {steps}")
    conv = lambda cin, cout, k, init, **kw: dict(type="conv3d", in_channels=cin, out_channels=cout, kernel=k,  # noqa: E731
                                                  stride=1, padding=k // 2, init=init, frozen=True, **kw)
    layers = [conv(1, 5, 1, "plan_encode"), dict(type="relu"), conv(5, 4, 1, "plan_channels"), dict(type="relu")]
    wave_at = step_at = None
    for k in range(int(steps)):
        last = k == steps - 1
        wave = conv(4, 4, 3, "plan_wave")
        if wave_at is not None:
            wave["share"] = wave_at
        else:
            wave_at = len(layers)
        layers += [wave, dict(type="relu")]
        if last:
            layers += [conv(4, 3, 1, "plan_last_step"), dict(type="relu")]
        else:
            step = conv(4, 4, 1, "plan_step")
            if step_at is not None:
                step["share"] = step_at
            else:
                step_at = len(layers)
            layers += [step, dict(type="relu")]
    layers += [conv(3, PLAN_FEATURES + 1, 3, "plan_readout"), dict(type="relu"),
               conv(PLAN_FEATURES + 1, PLAN_FEATURES, 1, "plan_gate"), dict(type="relu"),
               dict(type="maxpool3d", kernel=size, stride=size, ceil_mode=False, frozen=True),
               dict(type="flatten"), dict(type="concat_state", features=STATE_DIM)]
    return _with_tied_head("plan", size, int(steps), layers)


def _with_tied_head(preset: str, size: int, steps: int, layers: list) -> dict:
    """The config of a 'plan' / 'wave' network: its frozen layers (ending at the state join),
    then the per-move Q head's two dense layers (`TiedPlanHead`)."""
    width = PLAN_FEATURES + STATE_DIM
    layers = layers + [
        dict(type="linear", in_features=width, out_features=N_ACTIONS * PLAN_HIDDEN, tied="plan_moves_1"),
        dict(type="relu"),
        dict(type="linear", in_features=N_ACTIONS * PLAN_HIDDEN, out_features=N_ACTIONS, tied="plan_moves_2")]
    return {
        "preset": preset,
        "grid_size": size,
        "steps": steps,
        "inputs": {"grid": [1, size, size, size], "state": [STATE_DIM]},
        "input_scale": {"grid": 1.0, "state": 1.0},
        "layers": layers,
        "outputs": N_ACTIONS,
        "output": "Q values of the 26 actions (uav.world.ACTIONS order)",
    }


# ---------------------------------------------------------------------------------------
# 'wave': value propagation by max-pooling (one max-pool, one add per wave step)
# ---------------------------------------------------------------------------------------
WAVE_STEPS = 20  # wave steps K of the 'wave' preset: arrival times exact up to K moves
WAVE_BLOCK = 32.0  # cost of entering an obstacle cell: more than any arrival time (K + 1 < 32)
FAR_STEPS = 40  # wave steps of 'wave_far': 6 K + 12 RTL passes (at most 256); the families' legal paths to the target
# frozen value-propagation features and the tied Q head
PLAN_PRESETS = ("plan", "wave", "wave_safe", "wave_far", "wave_dist")
WAVE_PRESETS = ("wave", "wave_safe", "wave_far", "wave_dist")  # the presets of `wave_config`
SAFE_PRESETS = ("wave_safe", "wave_far", "wave_dist")  # waves over the legal moves only


def wave_limits(steps: int) -> tuple[float, float]:
    """(obstacle cost B, gate offset G) of a wave of K steps: WAVE_BLOCK and PLAN_GATE up to
    K = PLAN_GATE - 2, else twice both (each must exceed every arrival time K + 1)."""
    return (WAVE_BLOCK, PLAN_GATE) if int(steps) <= int(PLAN_GATE) - 2 else (2 * WAVE_BLOCK, 2 * PLAN_GATE)


def wave_config(size: int, steps: int = WAVE_STEPS, safe: bool = False) -> dict:
    """'wave' preset: the 'plan' network's readout and Q head on a cheaper wave. Encode (1x1x1
    convs, integer weights) into 'fu' (free, u as in 'plan'), 'cost' (-1 on free cells, 0 at
    the target, -WAVE_BLOCK on obstacles) and V0 = (K + 1) at the target, zero-padded by one
    cell; then K wave steps of value iteration V <- relu(max over the 3^3 neighbourhood of V +
    cost): a max-pool (kernel 3, stride 1) of the padded V, the add of 'cost' (+ ReLU) and, but
    after the last step, a 1x1x1 identity conv with padding 1 (the zero border: outside the
    grid is never reached). After K steps V = K + 1 - (moves to the target) within K moves
    (26-connected through free cells) and 0 beyond and on obstacles: the 'plan' network's D.
    The readout is the 'plan' readout on (free, u, D), split in two 3^3 convs (one on D, one on
    fu) whose outputs are added (the RTL adds feature maps; it joins only flat vectors). Layers with a 'name'
    store their value under it; 'input' / 'inputs' name the values a layer reads (default: the
    previous layer's output). The layers up to the pool are frozen (`plan_init`).
    safe=True ('wave_safe'): the wave moves only along the legal moves (`uav.moves`' safe rule,
    no corner cutting), so D counts the moves the planner may fly. Its state is (V, free,
    target). A step takes the max over 27 candidates x_a = V(c + a) - B x (blocked cells of
    move a's box; outside the grid counts as blocked) and x = V(c) as a tree of pairwise maxima,
    max(y, z) = relu(z - y) + relu(y) - relu(-y): a 3^3 conv (zero padding) + ReLU forms the
    first level's (z - y, y, -y) triples from the state, four 1x1x1 convs + ReLU the next
    levels (each reads the triples' sums and pairs them again; free and target ride along), and
    a last 1x1x1 conv + ReLU gives relu(max + cost) (cost = -1 free, 0 target, -B obstacle) with
    free and target, or, after the last step, D alone. Only conv3d and ReLU (`safe_steps`).
    With more than PLAN_GATE - 2 steps (safe waves only; 'wave_far') the obstacle cost B and
    the gate offset G double (`wave_limits`; the layers then name them, 'block' / 'gate')."""
    if size < 3:
        raise InputError(f"the Q-network needs grids of at least 3 cells per axis, got {size}")
    most = 2 * int(PLAN_GATE) - 2 if safe else int(PLAN_GATE) - 2
    if not 1 <= int(steps) <= most:
        raise InputError(f"the wave network needs 1 to {most} wave steps, got {steps}")
    steps = int(steps)
    block, gate = wave_limits(steps)
    conv = lambda cin, cout, init, pad=0, **kw: dict(type="conv3d", in_channels=cin, out_channels=cout,  # noqa: E731
                                                     kernel=1, stride=1, padding=pad, init=init, frozen=True, **kw)
    layers = [conv(1, 5, "plan_encode"), dict(type="relu", name="enc"),
              conv(5, 2, "wave_fu", input="enc"), dict(type="relu", name="fu")]
    if safe:  # the state (V, free, target) of the wave, then its steps
        layers += [conv(5, 3, "safe_state", input="enc", steps=steps), dict(type="relu")]
        safe_steps(layers, steps)
        if block != WAVE_BLOCK:
            for spec in layers:
                if spec.get("init", "").startswith("safe_"):
                    spec["block"] = block
    else:
        layers += [conv(5, 1, "wave_cost", input="enc", name="cost"),
                   conv(5, 1, "wave_start", pad=1, input="enc", steps=steps), dict(type="relu")]
    pad_at = None
    for k in range(0 if safe else steps):
        layers += [dict(type="maxpool3d", kernel=3, stride=1, ceil_mode=False, frozen=True),
                   dict(type="add", inputs=[None, "cost"]), dict(type="relu", name=f"wave{k}")]
        if k < steps - 1:
            pad = conv(1, 1, "wave_pad", pad=1)
            if pad_at is not None:
                pad["share"] = pad_at
            else:
                pad_at = len(layers)
            layers.append(pad)
    readout = lambda cin, init, **kw: dict(type="conv3d", in_channels=cin, out_channels=PLAN_FEATURES + 1,  # noqa: E731
                                           kernel=3, stride=1, padding=1, init=init, frozen=True, **kw)
    layers += [readout(1, "wave_readout_d", name="read_d"), readout(2, "wave_readout_fu", input="fu", name="read_fu"),
               dict(type="add", inputs=["read_d", "read_fu"]), dict(type="relu"),
               dict(type="conv3d", in_channels=PLAN_FEATURES + 1, out_channels=PLAN_FEATURES, kernel=1, stride=1,
                    padding=0, init="plan_gate", frozen=True, **({"gate": gate} if gate != PLAN_GATE else {})),
               dict(type="relu"),
               dict(type="maxpool3d", kernel=size, stride=size, ceil_mode=False, frozen=True),
               dict(type="flatten"), dict(type="concat_state", features=STATE_DIM)]
    for i, spec in enumerate(layers):  # a wave step's 'add' reads the previous layer's output and 'cost'
        if spec["type"] == "add" and spec["inputs"][0] is None:
            spec["inputs"] = [f"v{i - 1}", "cost"]
            layers[i - 1]["name"] = f"v{i - 1}"
    name = ("wave_safe" if steps <= WAVE_STEPS else "wave_far") if safe else "wave"
    return _with_tied_head(name, size, steps, layers)


@torch.no_grad()
def plan_init(conv: nn.Conv3d, init: str, steps: int | None = None, block: float = WAVE_BLOCK,
              gate: float = PLAN_GATE) -> None:
    """Set a 'plan' or 'wave' conv's weights by construction (see `plan_config`, `wave_config`;
    'wave_start' needs the wave steps K; block and gate: `wave_limits`)."""
    w, b = conv.weight, conv.bias
    w.zero_()
    b.zero_()
    c = (0, 0, 0) if w.shape[2] == 1 else (1, 1, 1)
    if init == "plan_encode":  # x -> relu(x + 1), relu(x), relu(x - 1), relu(x - 2), relu(x - 9)
        w[:, 0, 0, 0, 0] = 1.0
        b.copy_(torch.tensor([1.0, 0.0, -1.0, -2.0, -9.0]))
    elif init == "plan_channels":
        w[0, 4, 0, 0, 0] = 1.0  # r = target
        w[1, 0, 0, 0, 0], w[1, 1, 0, 0, 0] = 1.0, -1.0  # free = relu(x + 1) - relu(x)
        w[2, 1, 0, 0, 0], w[2, 2, 0, 0, 0], w[2, 3, 0, 0, 0] = 1.0, -2.0, 1.0  # u: the hat at x = 1
        w[3, 4, 0, 0, 0] = 1.0  # D = target
    elif init == "plan_wave":  # z = relu(1 + B (1 - free) - sum of r over the 3^3 cells): 0 = reached
        w[0, 0] = -1.0
        w[0, 1][c] = -PLAN_BLOCK
        b[0] = 1.0 + PLAN_BLOCK
        for ch in (1, 2, 3):
            w[ch, ch][c] = 1.0
    elif init == "plan_step":  # r = relu(1 - z), D = relu(D + 1 - z); free, u carried
        w[0, 0][c], b[0] = -1.0, 1.0
        w[1, 1][c] = w[2, 2][c] = 1.0
        w[3, 3][c], w[3, 0][c], b[3] = 1.0, -1.0, 1.0
    elif init == "plan_last_step":  # free, u, D (the front is not needed any more)
        w[0, 1][c] = w[1, 2][c] = 1.0
        w[2, 3][c], w[2, 0][c], b[2] = 1.0, -1.0, 1.0
    elif init == "plan_readout":  # in: free, u, D
        for j, a in enumerate(ACTIONS):
            i, k, m = (int(v) + 1 for v in a)
            w[j, 2, i, k, m] = 1.0  # D of neighbour j
            w[N_ACTIONS + 1 + j, 0, i, k, m] = 1.0  # free of neighbour j
        w[N_ACTIONS, 2][c] = 1.0  # D of the cell itself
        w[PLAN_FEATURES, 1][c] = 1.0  # u
    elif init == "wave_fu":  # free = relu(x + 1) - relu(x), u: the hat at x = 1
        w[0, 0, 0, 0, 0], w[0, 1, 0, 0, 0] = 1.0, -1.0
        w[1, 1, 0, 0, 0], w[1, 2, 0, 0, 0], w[1, 3, 0, 0, 0] = 1.0, -2.0, 1.0
    elif init == "wave_cost":  # -1 + target - (B - 1) (1 - free): -1 free, 0 target, -B obstacle
        w[0, 0, 0, 0, 0], w[0, 1, 0, 0, 0], w[0, 4, 0, 0, 0] = WAVE_BLOCK - 1.0, 1.0 - WAVE_BLOCK, 1.0
        b[0] = -WAVE_BLOCK
    elif init == "wave_start":  # V0 = (K + 1) target
        if steps is None:
            raise InputError("the 'wave_start' init needs the wave steps")
        w[0, 4, 0, 0, 0] = float(steps) + 1.0
    elif init == "safe_state":  # (V0, free, target) = ((K + 1) target, relu(x + 1) - relu(x), relu(x - 9))
        if steps is None:
            raise InputError("the 'safe_state' init needs the wave steps")
        w[0, 4, 0, 0, 0] = float(steps) + 1.0
        w[1, 0, 0, 0, 0], w[1, 1, 0, 0, 0] = 1.0, -1.0
        w[2, 4, 0, 0, 0] = 1.0
    elif init in ("safe_first", "safe_level", "safe_final", "safe_final_last"):
        safe_level_init(w, b, init, block)
    elif init == "wave_pad":  # identity (the conv's padding adds the zero border)
        w[0, 0, 0, 0, 0] = 1.0
    elif init in ("wave_readout_d", "wave_readout_fu"):  # the 'plan' readout's weights on D, or on (free, u)
        full = nn.Conv3d(3, w.shape[0], 3, padding=1)
        plan_init(full, "plan_readout")
        w.copy_(full.weight[:, 2:3] if init == "wave_readout_d" else full.weight[:, 0:2])
    elif init == "plan_gate":
        s = PLAN_FEATURE_SCALE
        for j in range(PLAN_FEATURES):
            w[j, j][c], w[j, PLAN_FEATURES][c] = s, s * gate
        b.fill_(-s * gate)
    else:
        raise InputError(f"unknown layer init {init!r} in the network config")


def _init_from_spec(conv: nn.Conv3d, spec: dict) -> None:
    """`plan_init` with a layer spec's init, steps, block and gate."""
    plan_init(conv, spec["init"], spec.get("steps"), spec.get("block", WAVE_BLOCK), spec.get("gate", PLAN_GATE))


class QNetwork(nn.Module):
    """Q-network rebuilt from `network_config` data; state-dict keys 'layers.<i>.<param>'.

    Layers run in order; a layer with 'input' / 'inputs' reads the values of those names (a
    layer's 'name' keeps its output under that name), otherwise the previous layer's output.
    'wave' networks whose frozen layers hold their constructed weights run those layers by
    `wave_fast` (the same arithmetic in fewer torch ops); `reference=True` forces the
    layer-by-layer path."""

    def __init__(self, config: dict):
        super().__init__()
        self.config = config
        self.grid_scale = float(config["input_scale"]["grid"])
        self.state_scale = float(config["input_scale"]["state"])
        self.reference = False
        self._fast = self._args = None
        mods = []
        for spec in config["layers"]:
            t = spec["type"]
            if "share" in spec:  # the same module (weights shared across steps; unrolled in the state dict)
                mods.append(mods[int(spec["share"])])
            elif t == "conv3d":
                mods.append(nn.Conv3d(spec["in_channels"], spec["out_channels"], spec["kernel"], spec["stride"],
                                      spec["padding"]))
            elif t == "batchnorm3d":
                mods.append(nn.BatchNorm3d(spec["features"], eps=spec["eps"], momentum=spec.get("momentum", 0.1)))
            elif t == "relu":
                mods.append(nn.ReLU())
            elif t == "maxpool3d":
                mods.append(nn.MaxPool3d(spec["kernel"], spec["stride"], ceil_mode=spec["ceil_mode"]))
            elif t == "flatten":
                mods.append(nn.Flatten())
            elif t in ("concat_state", "add", "concat"):
                mods.append(nn.Identity())
            elif t == "linear":
                mods.append(nn.Linear(spec["in_features"], spec["out_features"]))
            else:
                raise InputError(f"unknown layer type {t!r} in the network config")
        self.layers = nn.ModuleList(mods)
        self.kinds = [spec["type"] for spec in config["layers"]]
        for m in self.modules():  # normal weight init (He-scaled), zero biases
            if isinstance(m, (nn.Conv3d, nn.Linear)):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm3d):
                # small BN gain: grid features start small next to the 9-vector, as without BN
                nn.init.constant_(m.weight, BN_GAMMA_INIT)
        for spec, mod in zip(config["layers"], mods):
            if "init" in spec:
                _init_from_spec(mod, spec)
            if spec.get("frozen"):
                mod.requires_grad_(False)
        self.split = self.kinds.index("concat_state") if "concat_state" in self.kinds else len(self.kinds)

    def frozen_features(self) -> bool:
        """True when every layer before the state join is frozen (the trainer may then store features)."""
        return all(not p.requires_grad for m in self.layers[:self.split] for p in m.parameters())

    def _load_from_state_dict(self, *args, **kwargs):
        self._fast = self._args = None  # new weights: check again whether the fast path applies
        return super()._load_from_state_dict(*args, **kwargs)

    def fast_path(self) -> bool:
        """True for a 'wave' network whose frozen layers hold exactly their constructed weights
        (then `wave_fast` computes them); checked once per set of weights."""
        if self.reference or self.config.get("preset") not in WAVE_PRESETS:
            return False
        if self._fast is None:
            ok = True
            for spec, mod in zip(self.config["layers"], self.layers):
                if "init" in spec:
                    ref = nn.Conv3d(mod.in_channels, mod.out_channels, mod.kernel_size, mod.stride, mod.padding)
                    _init_from_spec(ref, spec)
                    ok = ok and torch.equal(ref.weight, mod.weight) and torch.equal(ref.bias, mod.bias)
            self._fast = ok
        return self._fast

    def _fast_args(self):
        """`wave_fast`'s arguments after the input (built once per set of weights)."""
        if self._args is None:
            by_init = {spec["init"]: mod for spec, mod in zip(self.config["layers"], self.layers) if "init" in spec}
            enc, mix = by_init["plan_encode"], [by_init.get(k) for k in ("wave_start", "wave_fu", "wave_cost")]
            mix = [c if c is not None else nn.Conv3d(5, 1, 1) for c in mix]  # 'wave_safe': only its numpy path
            self._args = (enc.weight.detach().reshape(5), enc.bias.detach(),
                          torch.cat([c.weight.detach().reshape(-1, 5) for c in mix]),
                          torch.cat([c.bias.detach() for c in mix]), int(self.config["steps"]), WAVE_BLOCK,
                          PLAN_GATE, PLAN_FEATURE_SCALE, READOUT_PERM, offsets_27(int(self.config["grid_size"])),
                          -10.0 * self.grid_scale)
            self._perm_np, self._offsets_np = self._args[8].numpy(), self._args[9].numpy()
        return self._args

    def run(self, x: torch.Tensor, stop: int, keep: tuple = ()):
        """The layers before index `stop` on x (named values as in the class docstring); with
        `keep`, also the values of those names."""
        values = {}
        for spec, layer in zip(self.config["layers"][:stop], self.layers[:stop]):
            src = values[spec["input"]] if "input" in spec else x
            if spec["type"] == "add":
                x = values[spec["inputs"][0]] + values[spec["inputs"][1]]
            elif spec["type"] == "concat":
                x = torch.cat([values[k] for k in spec["inputs"]], dim=1)
            else:
                x = layer(src)
            if "name" in spec:
                values[spec["name"]] = x
        return (x, *(values[k] for k in keep)) if keep else x

    def plan_field(self, grid: torch.Tensor) -> torch.Tensor:
        """'plan' / 'wave' networks: grid (B, N, N, N) -> the channels (free, u, D) (B, 3, N, N, N)
        that the readout reads. free and D do not depend on where the UAV is (u only rides along)."""
        if self.fast_path() and self.config["preset"] in SAFE_PRESETS:
            out = self._numpy_path(grid, True)
            if out is not None:
                return out
        elif self.fast_path():
            out = wave_fast(grid * self.grid_scale, *self._fast_args(), True)
            if out.numel():
                return out
        if self.config.get("preset") in WAVE_PRESETS:  # the readout reads fu and the last wave step
            layers = self.config["layers"]
            stop = next(i for i, spec in enumerate(layers) if spec.get("init") == "wave_readout_d")
            d, fu = self.run(grid.unsqueeze(1) * self.grid_scale, stop, keep=("fu",))
            return torch.cat([fu, d], dim=1)
        stop = next(i for i, spec in enumerate(self.config["layers"]) if spec.get("init") == "plan_readout")
        return self.run(grid.unsqueeze(1) * self.grid_scale, stop)

    def features(self, grid: torch.Tensor) -> torch.Tensor:
        """grid (B, N, N, N) -> the flattened grid features the 9-vector is joined to."""
        if self.fast_path():
            out = self._numpy_path(grid, False)
            if out is not None:
                return out
            if self.config["preset"] == "wave":
                out = wave_fast(grid * self.grid_scale, *self._fast_args(), False)
                if out.numel():
                    return out
        return self.run(grid.unsqueeze(1) * self.grid_scale, self.split)

    def _numpy_path(self, grid: torch.Tensor, field_only: bool):
        """`wave_features_numpy` on this network's input when it applies, else None."""
        x = grid
        if self.grid_scale != 1.0 or x.dtype != torch.float32 or x.requires_grad or x.device.type != "cpu":
            return None
        a = self._fast_args()
        out = wave_features_numpy(x.numpy(), a[4], a[5], a[7], self._perm_np, self._offsets_np,
                                  safe=self.config["preset"] in SAFE_PRESETS, field_only=field_only)
        return None if out is None else torch.from_numpy(out)

    def head(self, features: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """(features, state (B, 9)) -> Q (B, 26): the layers from the state join on."""
        if (not self.reference and features.shape[0] <= SMALL_BATCH and not torch.is_grad_enabled()
                and features.dtype == state.dtype == torch.float32 and features.device.type == "cpu"):
            q = self._numpy_head(features.numpy(), state.numpy())
            if q is not None:
                return torch.from_numpy(q)
        x = torch.cat([features, state if self.state_scale == 1.0 else state * self.state_scale], dim=1)
        # module calls, not their functional forms: structured pruning (Torch-Pruning) traces the
        # modules' calls to link the grid features to the first linear layer's input columns
        for k in range(self.split + 1, len(self.layers)):  # (slicing the ModuleList would build a new module per call)
            x = self.layers[k](x)
        return x

    def _numpy_head(self, features: np.ndarray, state: np.ndarray) -> np.ndarray | None:
        """The head's layers in numpy float32 (the same weights; only the summation order of the
        dense products may differ from torch's, tests/train bound it) for a few rows, where
        torch's per-op overhead costs more than the arithmetic; None when a layer after the
        state join is neither linear nor ReLU."""
        program = self._head_program()
        if program is None:
            return None
        x = np.concatenate([features, state if self.state_scale == 1.0 else state * np.float32(self.state_scale)],
                           axis=1)
        for op in program:
            x = np.maximum(x, np.float32(0.0)) if op is None else np.add(x @ op[0], op[1])
        return x

    def _head_program(self) -> list | None:
        """The head's layers as numpy operands, [(W^T contiguous, b) per linear layer, None per
        ReLU], rebuilt whenever a weight tensor is replaced or changed in place (its identity
        and version counter are the cache key); None when another layer type follows the join."""
        layers = list(self.layers._modules.values())[self.split + 1:]
        key = []
        for layer in layers:
            if type(layer) is nn.Linear:
                w, b = layer._parameters["weight"], layer._parameters["bias"]
                if b is None:
                    return None
                key += (id(w), w._version, id(b), b._version)
            elif type(layer) is not nn.ReLU:
                return None
            key.append(type(layer))
        key = tuple(key)
        if getattr(self, "_head_key", None) != key:
            self._head_np = [(np.ascontiguousarray(layer.weight.detach().numpy().T), layer.bias.detach().numpy().copy())
                             if type(layer) is nn.Linear else None for layer in layers]
            self._head_key = key
        return self._head_np

    def forward(self, grid: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """grid (B, N, N, N) §3.2.1 encoding, state (B, 9) -> Q (B, 26)."""
        return self.head(self.features(grid), state)


def build_network(config: dict) -> QNetwork:
    return QNetwork(config)


def count_params(config: dict, trainable_only: bool = False) -> int:
    """Distinct parameters (shared weights counted once); trainable_only leaves frozen ones out."""
    return sum(p.numel() for p in QNetwork(config).parameters() if p.requires_grad or not trainable_only)


def count_flops(config: dict) -> int:
    """FLOPs of one forward pass (batch 1): 2 per multiply-accumulate, 1 per bias add, 2 per
    batch-norm output (scale and shift, folded at inference), 1 per ReLU output, 1 per add
    output and kernel^3 - 1 comparisons per max-pool output. The input scaling is not counted."""
    s = config["grid_size"]
    ch, elems, flops = 1, config["grid_size"] ** 3, 0
    shapes = {}  # named values -> (channels, size, elements)
    for spec in config["layers"]:
        t = spec["type"]
        if "input" in spec:
            ch, s, elems = shapes[spec["input"]]
        if t == "conv3d":
            k, p = spec["kernel"], spec["padding"]
            s = (s + 2 * p - k) // spec["stride"] + 1
            ch = spec["out_channels"]
            elems = ch * s ** 3
            flops += 2 * elems * spec["in_channels"] * k ** 3 + elems
        elif t == "batchnorm3d":
            flops += 2 * elems
        elif t in ("relu", "add"):
            flops += elems
        elif t == "concat":
            parts = [shapes[k] for k in spec["inputs"]]
            ch, s = sum(v[0] for v in parts), parts[0][1]
            elems = ch * s ** 3
        elif t == "maxpool3d":
            k, st = spec["kernel"], spec["stride"]
            s = (math.ceil((s - k) / st) if spec["ceil_mode"] else (s - k) // st) + 1
            elems = ch * s ** 3
            flops += elems * (k ** 3 - 1)
        elif t == "concat_state":
            elems += spec["features"]
        elif t == "linear":
            elems = spec["out_features"]
            flops += 2 * spec["in_features"] * elems + elems
        if "name" in spec:
            shapes[spec["name"]] = (ch, s, elems)
    return int(flops)
