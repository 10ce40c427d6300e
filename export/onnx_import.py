"""ONNX in: a user's ONNX model (opsets 13-21) -> the float `Graph` that `export` quantizes.

Owns: reading the file with onnx's protobuf API, folding initializer-only subgraphs into
constants (each such node is evaluated by `onnx.reference.ReferenceEvaluator`, QONNX `Quant`
by qonnx's own `quant`), onnx's shape inference, the map from ONNX operators to graph nodes,
the formats that QuantizeLinear/DequantizeLinear pairs or QONNX Quant nodes carry (power-of-two
scales are kept exactly as value formats, others are re-quantized and said so), and the one-line
refusal naming the first node it cannot run (`node 'Softmax_12' (Softmax) is not supported: ...`).

Layout: ONNX tensors carry a batch axis; graph values are per sample. Rank-2 tensors (B, F)
become 1-D values (F,); (B, C, L) becomes (C, 1, 1, L), (B, C, H, W) becomes (C, 1, H, W) and
(B, C, D, H, W) stays (C, D, H, W), so 1-D and 2-D convolutions and pools are conv3d /
maxpool3d / avgpool3d with unit axes. Reshape, Squeeze and Unsqueeze are accepted where they
only flatten to (B, N) or add/remove unit axes (the per-sample layout in memory is unchanged).
Must not: import torch, or hand-parse the protobuf bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from export.graph import Graph, OutputSpec
from export.onnx_ops import Builder, attrs, canon, convert_node
from export.onnx_support import QONNX_DOMAINS, SUPPORTED, WHY, fail, first_unsupported, node_name
from uav.errors import InputError

OPSET_MIN, OPSET_MAX = 13, 21


def load_onnx(path):
    """onnx.load with a one-line InputError for missing or unreadable files."""
    import onnx

    path = Path(path)
    if not path.is_file():
        raise InputError(f"ONNX file {path} does not exist")
    try:
        return onnx.load(str(path))
    except Exception as exc:  # noqa: BLE001 - protobuf raises several types for corrupt files
        raise InputError(f"{path} is not a readable ONNX model ({type(exc).__name__})") from None


def infer_shapes(model, strict: bool = True):
    """onnx's shape inference; for a model with QONNX custom ops (Quant), qonnx's InferShapes,
    which runs onnx's inference with those ops stood in for by ones onnx knows."""
    import onnx

    if any(n.domain in QONNX_DOMAINS for n in model.graph.node):
        from qonnx.core.modelwrapper import ModelWrapper
        from qonnx.transformation.infer_shapes import InferShapes

        return ModelWrapper(onnx.ModelProto.FromString(model.SerializeToString())).transform(InferShapes()).model
    return onnx.shape_inference.infer_shapes(model, strict_mode=strict)


def _fold_opset(node, opset: list) -> list:
    """The opsets a one-node model is evaluated with. The reference evaluator implements
    Quantize/DequantizeLinear from opset 19 on; their per-tensor and per-axis semantics are the
    same in 13-21, so those two are evaluated as opset 21."""
    from onnx import helper

    if node.op_type in ("QuantizeLinear", "DequantizeLinear"):
        return [o for o in opset if o.domain not in ("", "ai.onnx")] + [helper.make_opsetid("", 21)]
    return opset


def _opset(model) -> int:
    ver = None
    for imp in model.opset_import:
        if imp.domain in ("", "ai.onnx"):
            ver = int(imp.version)
    if ver is None:
        raise InputError("the ONNX model imports no default-domain opset")
    if not OPSET_MIN <= ver <= OPSET_MAX:
        raise InputError(f"ONNX opset {ver} is outside the supported range {OPSET_MIN}-{OPSET_MAX}")
    return ver


def fold_constants(model):
    """Evaluate every node whose inputs are all constants (initializers, Constant nodes or
    earlier folded outputs) and replace it by initializers; returns (model, folded count).

    Shape(x) of a graph value is folded with batch size 1 (shape inference gives the rest), so
    the shape arithmetic torch writes in front of a Reshape folds away.
    """
    import onnx
    from onnx import helper, numpy_helper
    from onnx.reference import ReferenceEvaluator

    g = model.graph
    consts = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    inferred = infer_shapes(model, strict=False)
    dims = {}
    for vi in list(inferred.graph.value_info) + list(inferred.graph.input) + list(inferred.graph.output):
        t = vi.type.tensor_type
        if t.HasField("shape"):
            dims[vi.name] = [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]
    kept, folded = [], 0
    opset = [o for o in model.opset_import]
    for node in g.node:
        ins = [s for s in node.input if s]
        if node.op_type == "Shape" and len(ins) == 1 and ins[0] not in consts:
            shp = dims.get(ins[0])
            if shp is not None and all(d is not None for d in shp[1:]):
                a = attrs(node)
                full = np.asarray([1] + [int(d) for d in shp[1:]], dtype=np.int64)
                consts[node.output[0]] = full[a.get("start", 0):a.get("end", len(full))]
                folded += 1
                continue
        if node.domain in QONNX_DOMAINS or node.op_type in ("QuantizeLinear",):
            if node.op_type == "Quant" and all(s in consts for s in ins):
                from qonnx.custom_op.general.quant import quant

                a = attrs(node)
                mode = a.get("rounding_mode", "ROUND")
                consts[node.output[0]] = quant(*(consts[s] for s in ins[:4]), a.get("signed", 1), a.get("narrow", 0),
                                               mode.decode() if isinstance(mode, bytes) else mode).astype(np.float32)
                folded += 1
                continue
            if node.op_type == "Quant" or any(s not in consts for s in ins):
                kept.append(node)
                continue
        if all(s in consts for s in ins) and (ins or node.op_type == "Constant"):
            sub = helper.make_model(helper.make_graph(
                [node], "fold", [], [helper.make_tensor_value_info(o, onnx.TensorProto.UNDEFINED, None)
                                     for o in node.output],
                initializer=[numpy_helper.from_array(np.asarray(consts[s]), s) for s in dict.fromkeys(ins)]),
                opset_imports=_fold_opset(node, opset))
            try:
                res = ReferenceEvaluator(sub).run(None, {})
            except Exception as exc:  # noqa: BLE001 - the evaluator raises what the operator raises
                raise InputError(f"node {node_name(node)!r} ({node.op_type}) could not be folded into a constant "
                                 f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
            for name, val in zip(node.output, res):
                consts[name] = np.asarray(val)
            folded += 1
            continue
        kept.append(node)
    used = {s for n in kept for s in n.input} | {o.name for o in g.output}
    new_inits = [numpy_helper.from_array(np.asarray(v), k) for k, v in consts.items() if k in used]
    graph = helper.make_graph(kept, g.name or "model", list(g.input), list(g.output), initializer=new_inits)
    out = helper.make_model(graph, opset_imports=opset, producer_name=model.producer_name,
                            producer_version=model.producer_version)
    out.ir_version = model.ir_version
    out.metadata_props.extend(model.metadata_props)
    return out, folded


def graph_from_onnx(model_or_path, name: str | None = None, scanned: bool = False) -> Graph:
    """An ONNX model (ModelProto or path) -> float Graph; InputError naming the first node that
    cannot be represented. graph.meta gets `onnx_shapes` (inputs and outputs, batch axis first),
    `value_frac` (formats imported from QDQ/Quant) and `import_notes`. scanned: the caller
    already ran `onnx_support.refuse_unsupported_onnx` on this file (the node scan is skipped)."""
    from onnx import numpy_helper

    model = model_or_path if hasattr(model_or_path, "graph") else load_onnx(model_or_path)
    if name is None:
        name = Path(str(model_or_path)).stem if not hasattr(model_or_path, "graph") else (model.graph.name or "model")
    _opset(model)
    if not scanned:
        first_unsupported(model)  # refuse fast, before any folding work
    model, n_folded = fold_constants(model)
    try:
        model = infer_shapes(model, strict=True)
    except Exception as exc:  # noqa: BLE001 - onnx raises InferenceError and friends
        raise InputError(f"ONNX shape inference failed: {str(exc).splitlines()[0] if str(exc) else exc}") from None
    b = Builder(model, name)
    g = model.graph
    b.consts = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    for vi in list(g.value_info) + list(g.input) + list(g.output):
        t = vi.type.tensor_type
        if t.HasField("shape"):
            b.shapes[vi.name] = [d.dim_value if d.HasField("dim_value") else -1 for d in t.shape.dim]
    inputs = {}
    for vi in g.input:
        if vi.name in b.consts:
            continue
        shp = b.shapes.get(vi.name)
        if shp is None or any(d < 1 for d in shp[1:]):
            raise InputError(f"input {vi.name!r} needs a static shape after its batch axis, got {shp}")
        inputs[vi.name] = canon(shp, f"input {vi.name!r}")
    if not inputs:
        raise InputError("the ONNX model has no non-constant input")
    b.values.update(inputs)
    for i, node in enumerate(g.node):
        if not node.name:
            node.name = f"{node.op_type}_{i}"
        if node.op_type not in SUPPORTED:
            raise fail(node, WHY.get(node.op_type, "the operator has no mapping to the bundle format"))
        for o in node.output:
            if o and o not in b.shapes:
                raise fail(node, "ONNX shape inference could not give its output a shape")
        convert_node(b, node)
    rename = {}
    for vi in g.output:
        src = vi.name
        while src in b.alias:
            src = b.alias[src]
        if src in inputs or src not in b.values:
            raise InputError(f"output {vi.name!r} is a graph input or a constant; nothing to compute")
        if src in rename:
            raise InputError(f"outputs {rename[src]!r} and {vi.name!r} are the same value")
        rename[src] = vi.name  # graph outputs keep their ONNX names
    for n in b.nodes:
        n.inputs = [rename.get(s, s) for s in n.inputs]
        n.output = rename.get(n.output, n.output)
    pins = {rename.get(k, k): v for k, v in b.pins.items()}
    graph = Graph(name, "onnx", inputs, b.nodes, [OutputSpec(vi.name) for vi in g.output],
                  {"onnx_shapes": {**{k: b.shapes[k] for k in inputs},
                                   **{vi.name: b.shapes[vi.name] for vi in g.output}},
                   "value_frac": pins, "import_notes": b.notes, "folded_constants": n_folded,
                   "producer": f"{model.producer_name} {model.producer_version}".strip()})
    graph.shapes()
    return graph
