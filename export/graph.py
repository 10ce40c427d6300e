"""The float graph IR that `export` quantizes, with a numpy float64 reference forward.

Owns: the `Graph` of named values and `Node`s (dense, conv3d, batchnorm, relu, leaky_relu,
clip, maxpool3d, avgpool3d, flatten, concat, add, lut, mul), building one from a plain-data layer list + a state dict of
numpy arrays, shape inference, the float forward (batched, leading axis B), and the
rewrites that precede quantization: BatchNorm folding into the preceding conv/dense and
fusing activations into it.
Must not: import torch (checkpoint reading lives in `export.checkpoint`) or quantize.

Layer list (plain data, one dict per layer, in execution order)::

    {"op": "dense",  "param": "net.0", "name": "fc1"}              # weight [M, K], bias [M]
    {"op": "conv3d", "param": "conv1", "stride": 1, "padding": 1}   # weight [M, C, k, k, k]
    {"op": "batchnorm", "param": "bn1", "eps": 1e-5}               # weight/bias/running_*
    {"op": "relu"}  {"op": "leaky_relu", "slope": 0.0078125}
    {"op": "maxpool3d", "kernel": 2, "stride": 2, "ceil_mode": false}  {"op": "flatten"}
    {"op": "mul", "value": 0.1}                                    # constant input scaling
    {"op": "concat", "inputs": ["features", "vec"]}                # along the channel axis
    {"op": "clip", "min": 0.0, "max": 6.0}                        # ReLU6 and friends
    {"op": "avgpool3d", "kernel": 2, "stride": 2}                  # no padding
    {"op": "add", "inputs": ["a", "b"]}                            # residual add, same shapes
    {"op": "lut", "function": "sigmoid"}                           # or "tanh"
    {"op": "dropout"} / {"op": "identity"}                         # dropped (eval mode)

Each layer reads `input` (default: the previous layer's output, or the first graph input)
and writes `output` (default: its `name`, default `<op><index>`). `param` is the state-dict
prefix of the layer's tensors.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from export import ndops
from export.ndops import LUT_FUNCTIONS  # noqa: F401 - part of this module's vocabulary
from uav.errors import InputError

COMPUTE_OPS = ("dense", "conv3d")
ACTIVATIONS = ("none", "relu", "leaky_relu", "clip")
ACTIVATION_OPS = ("relu", "leaky_relu", "clip")  # standalone nodes that fuse into the layer before them
FUSE_TARGETS = COMPUTE_OPS + ("add",)  # layers whose post-processing applies an activation
OPS = ("dense", "conv3d", "batchnorm", "relu", "leaky_relu", "clip", "maxpool3d", "avgpool3d", "flatten", "concat",
       "add", "lut", "mul")


@dataclass
class Node:
    """One operation: reads `inputs` (value names), writes `output`.

    arrays: float64 numpy parameters (dense/conv3d: weight, bias; batchnorm: gamma, beta,
    mean, var). attrs: plain data (stride, padding, kernel, eps, slope, activation).
    """

    op: str
    name: str
    inputs: list[str]
    output: str
    arrays: dict = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)


@dataclass
class OutputSpec:
    """A graph output and its map to physical units: offset + scale * value (per element)."""

    name: str
    scale: np.ndarray | None = None
    offset: np.ndarray | None = None


@dataclass
class Graph:
    """A float network: ordered inputs (name -> per-sample shape), nodes, outputs."""

    name: str
    kind: str
    inputs: dict
    nodes: list[Node]
    outputs: list[OutputSpec]
    meta: dict = field(default_factory=dict)

    def copy(self) -> Graph:
        return copy.deepcopy(self)

    # --- shapes ----------------------------------------------------------------------
    def shapes(self) -> dict:
        """Per-sample shape of every value; InputError naming the first inconsistency."""
        shapes = {k: tuple(int(d) for d in v) for k, v in self.inputs.items()}
        for node in self.nodes:
            for src in node.inputs:
                if src not in shapes:
                    raise InputError(f"layer {node.name!r} reads {src!r}, which no earlier layer writes")
            if node.output in shapes:
                raise InputError(f"value {node.output!r} is written twice (layer {node.name!r})")
            shapes[node.output] = _node_shape(node, [shapes[s] for s in node.inputs])
        for out in self.outputs:
            if out.name not in shapes:
                raise InputError(f"graph output {out.name!r} is not a value of the graph")
        return shapes

    # --- float forward ---------------------------------------------------------------
    def forward(self, feeds: dict, keep_all: bool = False) -> dict:
        """Float64 forward. feeds: input name -> (B, *shape). Returns outputs (or all values)."""
        want = {o.name for o in self.outputs}
        env = {k: v for k, v in self.stream(feeds) if keep_all or k in want}
        return env if keep_all else {o.name: env[o.name] for o in self.outputs}

    def stream(self, feeds: dict):
        """The float64 forward as a stream: yields (value name, (B, *shape) array) for every input
        and then every layer output in order; each value is dropped as soon as the last layer
        that reads it (`last_reads`) ran, so memory holds only the live values."""
        shapes, last = self.shapes(), self.last_reads()
        env = {}
        for name, shape in self.inputs.items():
            if name not in feeds:
                raise InputError(f"missing input {name!r}")
            x = np.asarray(feeds[name], dtype=np.float64)
            if x.shape[1:] != tuple(shape):
                raise InputError(f"input {name!r} must have shape (B, {', '.join(map(str, shape))}), got {x.shape}")
            env[name] = x
        for name in self.inputs:
            yield name, env[name]
        for i, node in enumerate(self.nodes):
            y = _node_forward(node, [env[s] for s in node.inputs])
            assert y.shape[1:] == shapes[node.output]
            for s in node.inputs:
                if last.get(s) == i:
                    env.pop(s, None)
            if node.output in last:
                env[node.output] = y
            yield node.output, y
            del y

    def last_reads(self) -> dict:
        """value name -> index of the last layer that reads it (len(nodes) for graph outputs)."""
        last = {s: i for i, node in enumerate(self.nodes) for s in node.inputs}
        last.update({o.name: len(self.nodes) for o in self.outputs})
        return last

    def consumers(self) -> dict:
        """value name -> number of layers (and graph outputs) that read it."""
        count: dict = {}
        for s in [s for node in self.nodes for s in node.inputs] + [o.name for o in self.outputs]:
            count[s] = count.get(s, 0) + 1
        return count

    def params(self) -> int:
        """Number of weights and biases (BatchNorm affine included, running stats not)."""
        return sum(int(n.arrays[k].size) for n in self.nodes for k in ("weight", "bias", "gamma", "beta")
                   if k in n.arrays)

    def macs(self) -> int:
        """Multiply-accumulates per sample of the dense/conv3d layers."""
        shapes = self.shapes()
        return sum(int(np.prod(shapes[n.output])) * int(np.prod(n.arrays["weight"].shape[1:]))
                   for n in self.nodes if n.op in COMPUTE_OPS)


def _triple(v, name: str) -> tuple[int, int, int]:
    if isinstance(v, (int, np.integer)):
        return (int(v),) * 3
    t = tuple(int(x) for x in v)
    if len(t) != 3:
        raise InputError(f"{name} must be an int or three ints, got {v!r}")
    return t


def _padding(v) -> tuple:
    """Three ints (symmetric, or one int for all) or six (D, H, W begin, then end)."""
    if isinstance(v, (list, tuple)) and len(v) == 6:
        p = tuple(int(x) for x in v)
        return p[:3] if p[:3] == p[3:] else p
    return _triple(v, "padding")


def _node_shape(node: Node, in_shapes: list) -> tuple:
    op, a = node.op, node.attrs
    if op not in OPS:
        raise InputError(f"layer {node.name!r}: unsupported op {op!r}")
    if op == "concat":
        if len(in_shapes) < 2 or any(tuple(s[1:]) != tuple(in_shapes[0][1:]) for s in in_shapes):
            raise InputError(f"layer {node.name!r}: concat needs two or more values that differ only in their "
                             f"first (channel) axis, got {in_shapes}")
        return (sum(s[0] for s in in_shapes),) + tuple(in_shapes[0][1:])
    if op == "add":
        if len(in_shapes) != 2 or in_shapes[0] != in_shapes[1]:
            raise InputError(f"layer {node.name!r}: add needs two values of the same shape, got {in_shapes}")
        return tuple(in_shapes[0])
    if len(in_shapes) != 1:
        raise InputError(f"layer {node.name!r}: {op} takes exactly one input")
    s = in_shapes[0]
    if op == "dense":
        w = node.arrays["weight"]
        if len(s) != 1 or w.ndim != 2 or w.shape[1] != s[0]:
            raise InputError(f"layer {node.name!r}: dense weight {w.shape} does not fit input {s}")
        return (w.shape[0],)
    if op == "conv3d":
        w = node.arrays["weight"]
        if len(s) != 4 or w.ndim != 5 or w.shape[1] != s[0]:
            raise InputError(f"layer {node.name!r}: conv3d weight {w.shape} does not fit input {s}")
        return (w.shape[0],) + ndops.conv3d_out_shape(s[1:], w.shape[2:], a["stride"], a["padding"])
    if op in ("maxpool3d", "avgpool3d"):
        if len(s) != 4:
            raise InputError(f"layer {node.name!r}: {op} needs a (C, D, H, W) input, got {s}")
        return (s[0],) + ndops.pool3d_out_shape(s[1:], a["kernel"], a["stride"], a.get("ceil_mode", False))
    if op == "flatten":
        return (int(np.prod(s)),)
    if op == "batchnorm":
        if node.arrays["gamma"].shape != (s[0],):
            raise InputError(f"layer {node.name!r}: batchnorm has {node.arrays['gamma'].shape[0]} channels, "
                             f"input has {s[0]}")
        return s
    return s  # relu, leaky_relu, clip, mul, lut


def _node_forward(node: Node, xs: list) -> np.ndarray:
    op, a, p = node.op, node.attrs, node.arrays
    x = xs[0]
    act = (a.get("activation", "none"), a.get("slope", 0.0), a.get("min", 0.0), a.get("max", np.inf))
    if op == "dense":
        y = x @ p["weight"].T + p["bias"]
        return ndops.activate(y, *act)
    if op == "conv3d":
        w = p["weight"]
        cols = ndops.im2col3d(x, w.shape[2:], a["stride"], a["padding"])
        y = cols @ w.reshape(w.shape[0], -1).T + p["bias"]  # (B, OD, OH, OW, M)
        y = np.moveaxis(y, 4, 1)
        return ndops.activate(y, *act)
    if op == "batchnorm":
        shape = (1, -1) + (1,) * (x.ndim - 2)
        g = p["gamma"] / np.sqrt(p["var"] + a["eps"])
        return (x - p["mean"].reshape(shape)) * g.reshape(shape) + p["beta"].reshape(shape)
    if op == "relu":
        return np.maximum(x, 0.0)
    if op == "leaky_relu":
        return np.where(x >= 0, x, x * a["slope"])
    if op == "clip":
        return np.clip(x, a["min"], a["max"])
    if op == "maxpool3d":
        return ndops.maxpool3d(x, a["kernel"], a["stride"], a.get("ceil_mode", False))
    if op == "avgpool3d":
        return ndops.sumpool3d(x, a["kernel"], a["stride"]) / float(np.prod(a["kernel"]))
    if op == "add":
        return ndops.activate(xs[0] + xs[1], *act)
    if op == "lut":
        return ndops.lut_function(a["function"])(x)
    if op == "flatten":
        return x.reshape(x.shape[0], -1)
    if op == "concat":
        return np.concatenate(xs, axis=1)
    if op == "mul":
        return x * a["value"]
    raise InputError(f"unsupported op {op!r}")


# --- building from plain data ------------------------------------------------------------
def _param(state: dict, key: str, layer: str) -> np.ndarray:
    if key not in state:
        raise InputError(f"layer {layer!r}: state_dict has no tensor {key!r}")
    arr = np.asarray(state[key], dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"layer {layer!r}: tensor {key!r} contains NaN or inf")
    return arr


def graph_from_layers(name: str, kind: str, inputs: dict, layers: list, state: dict,
                      outputs: list | None = None, meta: dict | None = None) -> Graph:
    """Build a Graph from a plain-data layer list (module docstring) and numpy tensors.

    inputs: ordered {name: shape}; outputs: list of {"name", "scale", "offset"} (default: the
    last layer's output, identity scaling). InputError on anything missing or inconsistent.
    """
    if not isinstance(layers, list) or not layers:
        raise InputError("layer list must be a non-empty list")
    if not inputs:
        raise InputError("graph needs at least one input")
    nodes: list[Node] = []
    prev = next(iter(inputs))
    for i, spec in enumerate(layers):
        if not isinstance(spec, dict) or "op" not in spec:
            raise InputError(f"layer {i} must be a dict with an 'op' field, got {spec!r}")
        op = spec["op"]
        if op in ("dropout", "identity"):
            continue
        lname = str(spec.get("name", f"{op}{i}"))
        srcs = [str(s) for s in spec["inputs"]] if "inputs" in spec else [str(spec.get("input", prev))]
        out = str(spec.get("output", lname))
        arrays, attrs = {}, {}
        pre = spec.get("param")
        if op in ("dense", "linear"):
            op = "dense"
            arrays["weight"] = _param(state, f"{pre}.weight", lname)
            b = state.get(f"{pre}.bias")
            arrays["bias"] = (_param(state, f"{pre}.bias", lname) if b is not None
                              else np.zeros(arrays["weight"].shape[0]))
            attrs["activation"] = "none"
        elif op == "conv3d":
            arrays["weight"] = _param(state, f"{pre}.weight", lname)
            b = state.get(f"{pre}.bias")
            arrays["bias"] = (_param(state, f"{pre}.bias", lname) if b is not None
                              else np.zeros(arrays["weight"].shape[0]))
            attrs.update(stride=_triple(spec.get("stride", 1), "stride"),
                         padding=_padding(spec.get("padding", 0)), activation="none")
            for k in ("dilation", "groups"):
                if spec.get(k, 1) not in (1, [1, 1, 1], (1, 1, 1)):
                    raise InputError(f"layer {lname!r}: conv3d {k} != 1 is not supported by the bundle format")
        elif op == "batchnorm":
            arrays.update(gamma=_param(state, f"{pre}.weight", lname), beta=_param(state, f"{pre}.bias", lname),
                          mean=_param(state, f"{pre}.running_mean", lname),
                          var=_param(state, f"{pre}.running_var", lname))
            attrs["eps"] = float(spec.get("eps", 1e-5))
        elif op == "leaky_relu":
            attrs["slope"] = float(spec.get("slope", 0.01))
        elif op in ("maxpool3d", "avgpool3d"):
            k = _triple(spec.get("kernel", 2), "kernel")
            attrs.update(kernel=k, stride=_triple(spec.get("stride", k), "stride"),
                         ceil_mode=bool(spec.get("ceil_mode", False)))
            if spec.get("padding", 0) not in (0, [0, 0, 0], (0, 0, 0)):
                raise InputError(f"layer {lname!r}: {op} padding is not supported by the bundle format")
            if op == "avgpool3d" and attrs["ceil_mode"]:
                raise InputError(f"layer {lname!r}: avgpool3d ceil_mode is not supported by the bundle format")
        elif op == "clip":
            attrs.update(min=float(spec.get("min", 0.0)), max=float(spec.get("max", np.inf)))
            if not attrs["min"] <= attrs["max"]:
                raise InputError(f"layer {lname!r}: clip needs min <= max")
        elif op == "lut":
            attrs["function"] = str(spec.get("function"))
            ndops.lut_function(attrs["function"])
        elif op == "mul":
            attrs["value"] = float(spec["value"])
            if not np.isfinite(attrs["value"]):
                raise InputError(f"layer {lname!r}: mul value must be finite")
        elif op == "add":
            attrs["activation"] = "none"
        elif op not in ("relu", "flatten", "concat"):
            raise InputError(f"layer {lname!r}: unsupported op {op!r}")
        nodes.append(Node(op, lname, srcs, out, arrays, attrs))
        prev = out
    outs = []
    for o in outputs or [{"name": prev}]:
        scale = None if o.get("scale") is None else np.asarray(o["scale"], dtype=np.float64)
        offset = None if o.get("offset") is None else np.asarray(o["offset"], dtype=np.float64)
        outs.append(OutputSpec(str(o.get("name", prev)), scale, offset))
    g = Graph(name, kind, {k: tuple(int(d) for d in v) for k, v in inputs.items()}, nodes, outs, dict(meta or {}))
    shapes = g.shapes()
    for o in g.outputs:
        n = int(np.prod(shapes[o.name]))
        for label in ("scale", "offset"):
            v = getattr(o, label)
            if v is not None and v.size not in (1, n):
                raise InputError(f"output {o.name!r}: {label} has {v.size} entries, output has {n}")
            if v is not None and v.size == 1:
                setattr(o, label, np.full(n, float(v.reshape(-1)[0])))
    return g


# --- rewrites before quantization --------------------------------------------------------
def fold_batchnorm(graph: Graph) -> Graph:
    """Fold every BatchNorm into the conv3d/dense that produces its input (eval statistics).

    Per output channel g = gamma / sqrt(var + eps): W' = g W, b' = g (b - mean) + beta.
    A BatchNorm behind a max pool folds through it when every scale is >= 0; otherwise it
    stays where it is as an exact per-channel 1x1x1 conv3d (see the comment below).
    InputError if a BatchNorm does not directly follow a conv/dense with no activation whose
    output nothing else reads (folding would then change the network).
    """
    g = graph.copy()
    producer = {n.output: n for n in g.nodes}
    uses = g.consumers()
    kept = []
    for node in g.nodes:
        if node.op != "batchnorm":
            kept.append(node)
            continue
        src = producer.get(node.inputs[0])
        chain = []  # max pools between the conv and the BatchNorm
        while src is not None and src.op == "maxpool3d" and uses.get(src.output, 0) == 1:
            chain.append(src)
            src = producer.get(src.inputs[0])
        if src is None or src.op not in COMPUTE_OPS or src.attrs.get("activation", "none") != "none" \
                or uses.get(src.output, 0) != 1 or uses.get(node.inputs[0], 0) != 1:
            raise InputError(f"batchnorm {node.name!r} does not follow a conv3d/dense layer (directly or "
                             "through max pooling), so it cannot be folded into the preceding layer")
        p = node.arrays
        scale = p["gamma"] / np.sqrt(p["var"] + node.attrs["eps"])
        if chain and np.any(scale < 0):
            # max(a x + c) = a max(x) + c only for a >= 0, so the BatchNorm cannot move before the
            # pool. Keep it exact instead: after the pool it becomes a 1x1x1 conv3d whose weight
            # is the diagonal of the per-channel scale (y_c = a_c x_c + b_c), a layer type every
            # backend (golden, C, RTL) already runs; a following ReLU then fuses into it.
            if len(p["gamma"]) != graph_channels(g, node.inputs[0]):
                raise InputError(f"batchnorm {node.name!r}: {len(p['gamma'])} features do not match its input")
            node = affine_node(node.name, node.inputs[0], node.output, (len(scale), 1, 1, 1),
                               scale, p["beta"] - p["mean"] * scale)
            node.attrs["from_batchnorm"] = node.name
            kept.append(node)
            continue
        w = src.arrays["weight"]
        src.arrays["weight"] = w * scale.reshape((-1,) + (1,) * (w.ndim - 1))
        src.arrays["bias"] = (src.arrays["bias"] - p["mean"]) * scale + p["beta"]
        last = chain[0] if chain else src
        last.output = node.output  # the folded layer (or the pool after it) writes the BN's value
        producer[last.output] = last
        src.attrs.setdefault("folded", []).append(node.name)
    g.nodes = kept
    g.shapes()
    return g


def graph_channels(graph: Graph, value: str) -> int:
    """Channel count (first axis of the per-sample shape) of a value of `graph`."""
    return int(graph.shapes()[value][0])


def _through_pools(node: Node, producer: dict, uses: dict) -> tuple:
    """(the layer before `node`, skipping single-use max pools; the pools skipped)."""
    src = producer.get(node.inputs[0])
    chain = []
    while src is not None and src.op == "maxpool3d" and uses.get(src.output, 0) == 1:
        chain.append(src)
        src = producer.get(src.inputs[0])
    return src, chain


def _fusable(node: Node, producer: dict, uses: dict) -> bool:
    src, _ = _through_pools(node, producer, uses)
    return (src is not None and src.op in FUSE_TARGETS and src.attrs.get("activation", "none") == "none"
            and uses.get(src.output, 0) == 1 and uses.get(node.inputs[0], 0) == 1)


def fuse_activations(graph: Graph) -> Graph:
    """Move each relu/leaky_relu/clip into the conv3d/dense/add before it (also across a
    maxpool3d, since max commutes with monotone activations). InputError where that is impossible."""
    g = graph.copy()
    producer = {n.output: n for n in g.nodes}
    uses = g.consumers()
    kept = []
    for node in g.nodes:
        if node.op not in ACTIVATION_OPS:
            kept.append(node)
            continue
        src, chain = _through_pools(node, producer, uses)
        if not _fusable(node, producer, uses):
            raise InputError(f"{node.op} {node.name!r} does not follow a conv3d/dense/add layer; the bundle "
                             "format applies activations inside those layers only")
        src.attrs["activation"] = node.op
        if node.op == "leaky_relu":
            src.attrs["slope"] = float(node.attrs["slope"])
        if node.op == "clip":
            src.attrs.update(min=float(node.attrs["min"]), max=float(node.attrs["max"]))
        last = chain[0] if chain else src  # the node whose value the activation read
        last.output = node.output  # ... now writes the activation's value directly
        producer[last.output] = last
    g.nodes = kept
    g.shapes()
    return g


def affine_node(name: str, src: str, out: str, shape: tuple, scale, bias) -> Node:
    """y_c = scale_c x_c + bias_c as a layer every backend runs: a diagonal dense layer for a
    1-D value, a diagonal 1x1x1 conv3d for a (C, D, H, W) value. Exact in float."""
    c = int(shape[0])
    scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (c,))
    bias = np.broadcast_to(np.asarray(bias, dtype=np.float64), (c,)).copy()
    if len(shape) == 1:
        return Node("dense", name, [src], out, {"weight": np.diag(scale), "bias": bias}, {"activation": "none"})
    return Node("conv3d", name, [src], out, {"weight": np.diag(scale).reshape(c, c, 1, 1, 1), "bias": bias},
                {"stride": [1, 1, 1], "padding": [0, 0, 0], "activation": "none"})


def isolate_affine(graph: Graph) -> Graph:
    """Make every constant `mul` and BatchNorm foldable: a mul that no conv3d/dense reads is
    folded into the conv3d/dense that writes its input (W' = c W, b' = c b) or else becomes a
    diagonal layer (`affine_node`); a BatchNorm that follows no conv3d/dense becomes one too."""
    g = graph.copy()
    shapes = g.shapes()
    producer = {n.output: n for n in g.nodes}
    uses = g.consumers()
    readers: dict = {}
    for node in g.nodes:
        for s in node.inputs:
            readers.setdefault(s, []).append(node)
    kept = []
    for node in g.nodes:
        if node.op == "mul" and not _mul_folds_forward(node, readers, uses, shapes):
            src = producer.get(node.inputs[0])
            if src is not None and src.op in COMPUTE_OPS and uses.get(src.output, 0) == 1:
                src.arrays["weight"] = src.arrays["weight"] * node.attrs["value"]
                src.arrays["bias"] = src.arrays["bias"] * node.attrs["value"]
                src.output = node.output
                producer[src.output] = src
                continue
            node = affine_node(node.name, node.inputs[0], node.output, shapes[node.inputs[0]], node.attrs["value"], 0)
        elif node.op == "batchnorm":
            src, _ = _through_pools(node, producer, uses)
            while src is not None and src.op == "batchnorm" and uses.get(src.output, 0) == 1:
                src, _ = _through_pools(src, producer, uses)  # a BatchNorm after a BatchNorm folds after it
            if not (src is not None and src.op in COMPUTE_OPS and uses.get(src.output, 0) == 1
                    and uses.get(node.inputs[0], 0) == 1):
                p = node.arrays
                scale = p["gamma"] / np.sqrt(p["var"] + node.attrs["eps"])
                node = affine_node(node.name, node.inputs[0], node.output, shapes[node.inputs[0]], scale,
                                   p["beta"] - p["mean"] * scale)
                node.attrs["from_batchnorm"] = node.name
        producer[node.output] = node
        kept.append(node)
    g.nodes = kept
    g.shapes()
    return g


def isolate_activations(graph: Graph) -> Graph:
    """Give every activation that follows no conv3d/dense/add (a graph input, a concat, an
    average pool, a second activation) an identity layer (`affine_node`) to fuse into."""
    g = graph.copy()
    shapes = g.shapes()
    producer = {n.output: n for n in g.nodes}
    uses = g.consumers()
    kept = []
    for node in g.nodes:
        if node.op in ACTIVATION_OPS and not _fusable(node, producer, uses):
            pre = f"{node.name}.pre"
            ident = affine_node(f"{node.name}.identity", node.inputs[0], pre, shapes[node.inputs[0]], 1.0, 0.0)
            kept.append(ident)
            producer[pre] = ident
            node.inputs = [pre]
            uses[pre] = 1
        producer[node.output] = node
        kept.append(node)
    g.nodes = kept
    g.shapes()
    return g


def _mul_folds_forward(node: Node, readers: dict, uses: dict, shapes: dict) -> bool:
    rs = readers.get(node.output, [])
    if uses.get(node.output, 0) != 1 or len(rs) != 1:
        return False
    r = rs[0]
    if r.op in COMPUTE_OPS:
        return True
    nxt = readers.get(r.output, [])
    return (r.op == "concat" and len(nxt) == 1 and uses.get(r.output, 0) == 1 and nxt[0].op == "dense"
            and all(len(shapes[s]) == 1 for s in r.inputs))


def fold_scales(graph: Graph) -> Graph:
    """Fold every constant `mul` into the weights of the conv3d/dense that reads it, directly
    or through a concat (then only the columns of that segment are scaled).

    conv3d(c x) = conv3d'(x) with W' = c W (zero padding commutes with scaling);
    dense(concat(a, c b)) = dense'(concat(a, b)) with W'[:, seg_b] = c W[:, seg_b].
    """
    g = graph.copy()
    uses = g.consumers()
    by_input: dict = {}
    for node in g.nodes:
        for s in node.inputs:
            by_input.setdefault(s, []).append(node)
    kept = []
    shapes = g.shapes()
    for node in g.nodes:
        if node.op != "mul":
            kept.append(node)
            continue
        c = node.attrs["value"]
        readers = by_input.get(node.output, [])
        if uses.get(node.output, 0) != 1 or len(readers) != 1:
            raise InputError(f"mul {node.name!r} must feed exactly one layer to be folded")
        r = readers[0]
        if r.op in COMPUTE_OPS:
            r.arrays["weight"] = r.arrays["weight"] * c
        elif r.op == "concat" and len(by_input.get(r.output, [])) == 1 and uses.get(r.output, 0) == 1 \
                and by_input[r.output][0].op == "dense":
            dense = by_input[r.output][0]
            start = 0
            for s in r.inputs:
                n = shapes[s][0]
                if s == node.output:
                    dense.arrays["weight"] = dense.arrays["weight"].copy()
                    dense.arrays["weight"][:, start:start + n] *= c
                start += n
        else:
            raise InputError(f"mul {node.name!r} feeds {r.op} {r.name!r}; only conv3d/dense (or a concat read by "
                             "one dense) can absorb a constant scale")
        r.inputs = [node.inputs[0] if s == node.output else s for s in r.inputs]
    g.nodes = kept
    g.shapes()
    return g


def prepare(graph: Graph) -> Graph:
    """The rewrites quantization needs: constant scalings and BatchNorms that cannot fold made
    explicit, input-scale folding, BatchNorm folding, activation fusion (with identity layers
    for activations that follow no layer)."""
    return fuse_activations(isolate_activations(fold_batchnorm(fold_scales(isolate_affine(graph)))))
