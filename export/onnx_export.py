"""ONNX exports and their checks: the float model (checked with onnxruntime against torch)
and an int16 QDQ model (opset 21 QuantizeLinear/DequantizeLinear; checked against golden).

Owns: writing ONNX graphs with `onnx.helper` straight from the float `Graph` / the `Bundle`
(no tracing, so the files are deterministic), running them with onnxruntime, and
`torch_forward`, an independent torch.nn.functional evaluation of the float graph.
onnx, onnxruntime and torch are imported lazily, inside the functions.
Must not: import train; be imported by golden/bundle (the flight side has no onnx).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from export.bundle import Bundle, validate
from export.graph import Graph
from uav.errors import InputError
from uav.files import atomic_write

FLOAT_OPSET = 17
QDQ_OPSET = 21


def _init(name: str, arr: np.ndarray, dtype=np.float32):
    from onnx import numpy_helper

    return numpy_helper.from_array(np.ascontiguousarray(arr, dtype=dtype), name)


def onnx_pads(padding) -> list:
    """Bundle padding (three symmetric ints or six: begin D, H, W then end) -> ONNX pads."""
    p = [int(v) for v in padding]
    return p * 2 if len(p) == 3 else p


def float_model(graph: Graph):
    """The float network (BatchNorm, input scalings and all) as an onnx.ModelProto."""
    from onnx import TensorProto, helper

    shapes = graph.shapes()
    nodes, inits = [], []
    for n in graph.nodes:
        a, p = n.attrs, n.arrays
        if n.op == "dense":
            inits += [_init(f"{n.name}.weight", p["weight"]), _init(f"{n.name}.bias", p["bias"])]
            nodes.append(helper.make_node("Gemm", [n.inputs[0], f"{n.name}.weight", f"{n.name}.bias"], [n.output],
                                          name=n.name, transB=1))
        elif n.op == "conv3d":
            inits += [_init(f"{n.name}.weight", p["weight"]), _init(f"{n.name}.bias", p["bias"])]
            nodes.append(helper.make_node("Conv", [n.inputs[0], f"{n.name}.weight", f"{n.name}.bias"], [n.output],
                                          name=n.name, kernel_shape=list(p["weight"].shape[2:]),
                                          strides=list(a["stride"]), pads=onnx_pads(a["padding"])))
        elif n.op == "avgpool3d":
            nodes.append(helper.make_node("AveragePool", n.inputs, [n.output], name=n.name,
                                          kernel_shape=list(a["kernel"]), strides=list(a["stride"])))
        elif n.op == "add":
            nodes.append(helper.make_node("Add", n.inputs, [n.output], name=n.name))
        elif n.op == "lut":
            nodes.append(helper.make_node(a["function"].capitalize(), n.inputs, [n.output], name=n.name))
        elif n.op == "clip":
            inits += [_init(f"{n.name}.min", np.asarray(a["min"])), _init(f"{n.name}.max", np.asarray(a["max"]))]
            nodes.append(helper.make_node("Clip", [n.inputs[0], f"{n.name}.min", f"{n.name}.max"], [n.output],
                                          name=n.name))
        elif n.op == "batchnorm":
            names = [f"{n.name}.{k}" for k in ("gamma", "beta", "mean", "var")]
            inits += [_init(nm, p[k]) for nm, k in zip(names, ("gamma", "beta", "mean", "var"))]
            nodes.append(helper.make_node("BatchNormalization", [n.inputs[0], *names], [n.output], name=n.name,
                                          epsilon=float(a["eps"])))
        elif n.op == "relu":
            nodes.append(helper.make_node("Relu", n.inputs, [n.output], name=n.name))
        elif n.op == "leaky_relu":
            nodes.append(helper.make_node("LeakyRelu", n.inputs, [n.output], name=n.name, alpha=float(a["slope"])))
        elif n.op == "maxpool3d":
            nodes.append(helper.make_node("MaxPool", n.inputs, [n.output], name=n.name, kernel_shape=list(a["kernel"]),
                                          strides=list(a["stride"]), ceil_mode=int(a.get("ceil_mode", False))))
        elif n.op == "flatten":
            nodes.append(helper.make_node("Flatten", n.inputs, [n.output], name=n.name, axis=1))
        elif n.op == "concat":
            nodes.append(helper.make_node("Concat", n.inputs, [n.output], name=n.name, axis=1))
        elif n.op == "mul":
            inits.append(_init(f"{n.name}.value", np.asarray(a["value"])))
            nodes.append(helper.make_node("Mul", [n.inputs[0], f"{n.name}.value"], [n.output], name=n.name))
        else:  # pragma: no cover - Graph admits only the ops above
            raise InputError(f"op {n.op!r} has no ONNX mapping")
    inputs = [helper.make_tensor_value_info(k, TensorProto.FLOAT, ["batch", *shapes[k]]) for k in graph.inputs]
    outputs = [helper.make_tensor_value_info(o.name, TensorProto.FLOAT, ["batch", *shapes[o.name]])
               for o in graph.outputs]
    g = helper.make_graph(nodes, graph.name, inputs, outputs, initializer=inits)
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", FLOAT_OPSET)], producer_name="edgeflight",
                              producer_version=_version())
    model.ir_version = 8
    return model


def qdq_model(bundle: Bundle, version: str | None = None):
    """The int16 model as QDQ ONNX (opset 21): every value is QuantizeLinear -> DequantizeLinear
    with scale 2^-frac_bits and an int16 zero point; weights int16 and biases int32 initializers
    behind DequantizeLinear; compute in float. onnxruntime rounds half to even and accumulates
    in float32, so it differs from the golden model by a few LSB (reported, not bit-exact).

    Inputs have the bundle's input names (as the float model), with a symbolic batch axis
    "batch". Every Q/DQ pair shares one scale tensor, per-axis where an input has per-element
    bits (then a constant Mul by 2^k follows the pair), so QONNX's QCDQToQuant converts every
    pair. metadata_props: producer version, each output's physical `scale`/`offset` (JSON).
    """
    import json

    from onnx import TensorProto, helper

    shapes = validate(bundle)
    nodes, inits = [], []
    have = set()

    def init(name: str, arr, dtype=np.float32) -> str:
        if name not in have:
            have.add(name)
            inits.append(_init(name, np.asarray(arr), dtype))
        return name

    def scale(frac: int) -> str:
        return init(f"scale_2^-{frac}", 2.0 ** -frac)

    init("zp16", 0, np.int16)
    init("zp32", 0, np.int32)
    ref = {it["name"]: f"{it['name']}.in" for it in bundle.inputs}  # the dequantized input inside the graph
    r = lambda v: ref.get(v, v)  # noqa: E731

    def qdq(src: str, value: str) -> None:
        f = int(bundle.values[value]["frac_bits"])
        nodes.append(helper.make_node("QuantizeLinear", [src, scale(f), "zp16"], [f"{value}.q"]))
        nodes.append(helper.make_node("DequantizeLinear", [f"{value}.q", scale(f), "zp16"], [r(value)]))

    for it in bundle.inputs:
        name, f = it["name"], int(it["frac_bits"])
        if "element_shift" in it:  # per-element input bits: a per-axis pair, then x 2^k (the weights hold 2^-k)
            k = np.asarray(it["element_shift"], dtype=np.int64)
            init(f"{name}.qscale", np.ldexp(1.0, -(f + k)))
            init(f"{name}.qzp", np.zeros(k.size), np.int16)
            init(f"{name}.gain", np.ldexp(1.0, k))
            nodes.append(helper.make_node("QuantizeLinear", [name, f"{name}.qscale", f"{name}.qzp"], [f"{name}.q"],
                                          axis=1))
            nodes.append(helper.make_node("DequantizeLinear", [f"{name}.q", f"{name}.qscale", f"{name}.qzp"],
                                          [f"{name}.dq"], axis=1))
            nodes.append(helper.make_node("Mul", [f"{name}.dq", f"{name}.gain"], [r(name)]))
        else:
            qdq(name, name)

    def activation(layer: dict, pre: str, out: str) -> None:
        act = layer["activation"]
        if act == "relu":
            nodes.append(helper.make_node("Relu", [pre], [f"{out}.act"]))
        elif act == "leaky_relu":
            nodes.append(helper.make_node("LeakyRelu", [pre], [f"{out}.act"],
                                          alpha=float(2.0 ** -layer["leaky_shift"])))
        elif act == "clip":
            f = bundle.values[out]["frac_bits"]
            lo = init(f"{out}.clip_min", layer["clip_min"] * 2.0**-f)
            hi = init(f"{out}.clip_max", layer["clip_max"] * 2.0**-f)
            nodes.append(helper.make_node("Clip", [pre, lo, hi], [f"{out}.act"]))
        else:
            nodes.append(helper.make_node("Identity", [pre], [f"{out}.act"]))
        qdq(f"{out}.act", out)

    for layer in bundle.layers:
        op, out = layer["op"], layer["output"]
        src = [r(v) for v in layer["inputs"]]
        if op in ("dense", "conv3d"):
            w, b = layer["weight"], layer["bias"]
            init(f"{w}.int16", bundle.tensors[w], np.int16)
            init(f"{b}.int32", bundle.tensors[b], np.int32)
            nodes.append(helper.make_node("DequantizeLinear", [f"{w}.int16", scale(bundle.tensor_frac[w]), "zp16"],
                                          [f"{w}.dq"]))
            nodes.append(helper.make_node("DequantizeLinear", [f"{b}.int32", scale(bundle.tensor_frac[b]), "zp32"],
                                          [f"{b}.dq"]))
            if op == "dense":
                nodes.append(helper.make_node("Gemm", [src[0], f"{w}.dq", f"{b}.dq"], [f"{out}.pre"], transB=1))
            else:
                nodes.append(helper.make_node("Conv", [src[0], f"{w}.dq", f"{b}.dq"], [f"{out}.pre"],
                                              kernel_shape=list(bundle.tensors[w].shape[2:]),
                                              strides=list(layer["stride"]), pads=onnx_pads(layer["padding"])))
            activation(layer, f"{out}.pre", out)
        elif op == "add":
            nodes.append(helper.make_node("Add", src, [f"{out}.pre"]))
            activation(layer, f"{out}.pre", out)
        elif op == "avgpool3d":
            nodes.append(helper.make_node("AveragePool", src, [f"{out}.avg"], kernel_shape=list(layer["kernel"]),
                                          strides=list(layer["stride"])))
            qdq(f"{out}.avg", out)
        elif op == "lut":
            nodes.append(helper.make_node(layer["function"].capitalize(), src, [f"{out}.f"]))
            qdq(f"{out}.f", out)
        elif op == "maxpool3d":
            nodes.append(helper.make_node("MaxPool", src, [out], kernel_shape=list(layer["kernel"]),
                                          strides=list(layer["stride"]), ceil_mode=int(layer["ceil_mode"])))
        elif op == "flatten":
            nodes.append(helper.make_node("Flatten", src, [out], axis=1))
        elif op == "concat":
            nodes.append(helper.make_node("Concat", src, [f"{out}.cat"], axis=1))
            qdq(f"{out}.cat", out)
    inputs = [helper.make_tensor_value_info(it["name"], TensorProto.FLOAT, ["batch", *shapes[it["name"]]])
              for it in bundle.inputs]
    outputs = [helper.make_tensor_value_info(it["name"], TensorProto.FLOAT, ["batch", *shapes[it["name"]]])
               for it in bundle.outputs]
    g = helper.make_graph(nodes, f"{bundle.name}_int16_qdq", inputs, outputs, initializer=inits)
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", QDQ_OPSET)], producer_name="edgeflight",
                              producer_version=version or _version())
    model.ir_version = 10
    meta = {"edgeflight.bundle": bundle.name, "edgeflight.kind": bundle.kind,
            "edgeflight.outputs": json.dumps({it["name"]: {"frac_bits": it["frac_bits"], "scale": it["scale"],
                                                           "offset": it["offset"]} for it in bundle.outputs})}
    helper.set_model_props(model, meta)
    return model


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("edgeflight")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree without metadata
        return "0+unknown"


def save(model, path) -> Path:
    import onnx

    onnx.checker.check_model(model)
    path = Path(path)
    with atomic_write(path) as tmp:
        onnx.save(model, str(tmp))
    return path


def run_onnx(model_or_path, feeds: dict, batch: int | None = None) -> dict:
    """Run with onnxruntime (CPU, one thread); feeds: input name -> array. Returns outputs.
    batch: run that many samples at a time (one session; outputs concatenated)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    src = model_or_path.SerializeToString() if hasattr(model_or_path, "SerializeToString") else str(model_or_path)
    sess = ort.InferenceSession(src, opts, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    n = int(np.asarray(next(iter(feeds.values()))).shape[0])
    step = batch or max(n, 1)
    parts = [sess.run(names, {k: np.asarray(v[i:i + step], dtype=np.float32) for k, v in feeds.items()})
             for i in range(0, max(n, 1), step)]
    return {name: np.concatenate([p[j] for p in parts]) for j, name in enumerate(names)}


def torch_forward(graph: Graph, feeds: dict, dtype: str = "float32", batch: int | None = None) -> dict:
    """Evaluate the float graph with torch.nn.functional (an implementation independent of
    the numpy reference: torch's conv3d, batch_norm, max_pool3d); `batch` samples at a time,
    each value dropped once its last reader ran."""
    n = int(np.asarray(next(iter(feeds.values()))).shape[0])
    if batch and n > batch:
        parts = [torch_forward(graph, {k: np.asarray(v)[i:i + batch] for k, v in feeds.items()}, dtype)
                 for i in range(0, n, batch)]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    import torch
    import torch.nn.functional as F

    last = graph.last_reads()
    dt = getattr(torch, dtype)
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=dt)  # noqa: E731
    env = {k: t(feeds[k]) for k in graph.inputs}
    with torch.no_grad():
        for i, n in enumerate(graph.nodes):
            a, p = n.attrs, n.arrays
            xs = [env[s] for s in n.inputs]
            x = xs[0]
            if n.op == "dense":
                y = F.linear(x, t(p["weight"]), t(p["bias"]))
                y = F.relu(y) if a.get("activation") == "relu" else (
                    F.leaky_relu(y, a["slope"]) if a.get("activation") == "leaky_relu" else y)
            elif n.op == "conv3d":
                pb = onnx_pads(a["padding"])
                xp = F.pad(x, (pb[2], pb[5], pb[1], pb[4], pb[0], pb[3]))
                y = F.conv3d(xp, t(p["weight"]), t(p["bias"]), stride=tuple(a["stride"]))
                y = F.relu(y) if a.get("activation") == "relu" else (
                    F.leaky_relu(y, a["slope"]) if a.get("activation") == "leaky_relu" else y)
            elif n.op == "avgpool3d":
                y = F.avg_pool3d(x, tuple(a["kernel"]), tuple(a["stride"]))
            elif n.op == "add":
                y = xs[0] + xs[1]
            elif n.op == "lut":
                y = torch.sigmoid(x) if a["function"] == "sigmoid" else torch.tanh(x)
            elif n.op == "clip":
                y = torch.clamp(x, a["min"], a["max"])
            elif n.op == "batchnorm":
                y = F.batch_norm(x, t(p["mean"]), t(p["var"]), t(p["gamma"]), t(p["beta"]), False, 0.0, a["eps"])
            elif n.op == "relu":
                y = F.relu(x)
            elif n.op == "leaky_relu":
                y = F.leaky_relu(x, a["slope"])
            elif n.op == "maxpool3d":
                y = F.max_pool3d(x, tuple(a["kernel"]), tuple(a["stride"]), ceil_mode=bool(a.get("ceil_mode", False)))
            elif n.op == "flatten":
                y = torch.flatten(x, 1)
            elif n.op == "concat":
                y = torch.cat(xs, dim=1)
            elif n.op == "mul":
                y = x * a["value"]
            else:  # pragma: no cover
                raise InputError(f"op {n.op!r} has no torch mapping")
            for src in n.inputs:
                if last.get(src) == i:
                    env.pop(src, None)
            env[n.output] = y
            del x, xs, y
    return {o.name: env[o.name].double().numpy() for o in graph.outputs}
