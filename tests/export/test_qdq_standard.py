"""The QDQ ONNX is a standard file: QONNX's QCDQToQuant converts every Q/DQ pair (including the
per-axis pair of an input with per-element bits), the float and QDQ files share input names,
the output scale/offset and producer version are in the metadata, and the batch axis stays
symbolic through QONNX."""

import json

import numpy as np
import onnx

from export.onnx_export import float_model, qdq_model, run_onnx


def _qonnx(model):
    from qonnx.core.modelwrapper import ModelWrapper
    from qonnx.transformation.infer_shapes import InferShapes
    from qonnx.transformation.qcdq_to_qonnx import QCDQToQuant

    return ModelWrapper(model).transform(InferShapes()).transform(QCDQToQuant()).model


def _shifted_bundle():
    from export.graph import graph_from_layers
    from export.quantize import quantize_graph

    rng = np.random.default_rng(0)
    g = graph_from_layers("t", "test", {"x": (4,)}, [{"op": "dense", "param": "fc", "name": "fc"}, {"op": "relu"},
                                                    {"op": "dense", "param": "fc2", "name": "fc2"}],
                          {"fc.weight": rng.normal(size=(6, 4)), "fc.bias": np.zeros(6),
                           "fc2.weight": rng.normal(size=(2, 6)), "fc2.bias": np.zeros(2)})
    x = rng.normal(size=(200, 4)) * np.array([10.0, 1.0, 0.01, 0.1])  # small elements get extra bits
    return quantize_graph(g, {"x": x})


def test_qcdq_to_quant_converts_every_pair():
    bundle = _shifted_bundle()
    m = qdq_model(bundle)
    assert max(bundle.inputs[0]["element_shift"]) > 0  # the per-axis case
    q = _qonnx(m)
    ops = [n.op_type for n in q.graph.node]
    assert "QuantizeLinear" not in ops and "DequantizeLinear" not in ops  # every pair and every weight DQ
    assert ops.count("Quant") == sum(1 for n in m.graph.node if n.op_type in ("QuantizeLinear", "DequantizeLinear")
                                     and not n.input[0].endswith(".q"))


def test_same_input_names_symbolic_batch_and_metadata(tracker, tracker_bundle):
    _, g = tracker
    f, q = float_model(g), qdq_model(tracker_bundle)
    assert [i.name for i in f.graph.input] == [i.name for i in q.graph.input] == ["state"]
    for m in (f, q, _qonnx(q)):
        dim = m.graph.input[0].type.tensor_type.shape.dim[0]
        assert dim.dim_param == "batch" and not dim.HasField("dim_value")
    props = {p.key: p.value for p in q.metadata_props}
    out = json.loads(props["edgeflight.outputs"])[tracker_bundle.outputs[0]["name"]]
    assert out["scale"] == tracker_bundle.outputs[0]["scale"] and out["offset"] == tracker_bundle.outputs[0]["offset"]
    assert q.producer_name == "edgeflight" and q.producer_version
    onnx.checker.check_model(q)


def test_qdq_runs_with_the_float_files_inputs(tracker_bundle):
    from export_testnets import tracker_inputs

    x = tracker_inputs(20, seed=9)
    a = run_onnx(qdq_model(tracker_bundle), x)
    assert np.all(np.isfinite(next(iter(a.values()))))
