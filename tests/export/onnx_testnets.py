"""Small ONNX models built with onnx.helper, one per group of supported operators, plus an
unsupported one; shared by the ONNX-frontend tests and benchmarks."""

import numpy as np
from onnx import TensorProto, helper, numpy_helper


def _t(name, arr, dtype=np.float32):
    return numpy_helper.from_array(np.asarray(arr, dtype=dtype), name)


def _model(nodes, inputs, outputs, inits, opset=17):
    ins = [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["batch", *s]) for n, s in inputs]
    outs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, None) for n in outputs]
    g = helper.make_graph(nodes, "net", ins, outs, initializer=inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)], producer_name="test")
    m.ir_version = 8 if opset < 21 else 10
    return m


def mlp(seed=0, opset=13):
    """Gemm (transB, alpha, beta), MatMul + Add, Relu, LeakyRelu, PRelu, Sigmoid, Mul/Div/Sub by constants,
    Identity, Dropout, a weight computed from constants (folded)."""
    r = np.random.default_rng(seed)
    inits = [_t("w1", r.normal(0, 0.5, (16, 6))), _t("b1", r.normal(0, 0.1, 16)),
             _t("w2h", r.normal(0, 0.3, (16, 12))), _t("two", 2.0), _t("b2", r.normal(0, 0.1, 12)),
             _t("w3", r.normal(0, 0.3, (12, 4))), _t("b3", r.normal(0, 0.1, 4)), _t("k", 0.5), _t("d", 4.0),
             _t("ps", [0.25]), _t("sub", r.normal(0, .1, 12))]
    nodes = [helper.make_node("Gemm", ["x", "w1", "b1"], ["h1"], name="fc1", transB=1, alpha=0.9, beta=1.1),
             helper.make_node("Relu", ["h1"], ["a1"], name="relu1"),
             helper.make_node("Dropout", ["a1"], ["a1d"], name="drop"),
             helper.make_node("Mul", ["w2h", "two"], ["w2"], name="w2_fold"),
             helper.make_node("MatMul", ["a1d", "w2"], ["h2m"], name="fc2"),
             helper.make_node("Add", ["h2m", "b2"], ["h2"], name="fc2_bias"),
             helper.make_node("Sub", ["h2", "sub"], ["h2s"], name="shift"),
             helper.make_node("LeakyRelu", ["h2s"], ["a2"], name="lrelu", alpha=0.125),
             helper.make_node("Div", ["a2", "d"], ["a2d"], name="scale_down"),
             helper.make_node("Identity", ["a2d"], ["a2i"], name="ident"),
             helper.make_node("Gemm", ["a2i", "w3", "b3"], ["h3"], name="fc3"),
             helper.make_node("PRelu", ["h3", "ps"], ["a3"], name="prelu"),
             helper.make_node("Mul", ["a3", "k"], ["a3k"], name="half"),
             helper.make_node("Sigmoid", ["a3k"], ["y"], name="sig")]
    return _model(nodes, [("x", (6,))], ["y"], inits, opset)


def cnn1d(seed=1, opset=17):
    """Conv 1-D (asymmetric pads, dilation), BatchNormalization, Clip as ReLU6, MaxPool, a
    depthwise Conv (groups = channels), GlobalAveragePool, Flatten, Gemm, Tanh."""
    r = np.random.default_rng(seed)
    inits = [_t("cw", r.normal(0, 0.4, (4, 2, 3))), _t("cb", r.normal(0, 0.1, 4)),
             _t("g", r.uniform(0.5, 1.5, 4)), _t("be", r.normal(0, 0.1, 4)), _t("mu", r.normal(0, 0.1, 4)),
             _t("var", r.uniform(0.5, 2, 4)), _t("lo", 0.0), _t("hi", 6.0),
             _t("dw", r.normal(0, 0.5, (4, 1, 3))), _t("db", r.normal(0, 0.1, 4)),
             _t("fw", r.normal(0, 0.5, (3, 4))), _t("fb", r.normal(0, 0.1, 3))]
    nodes = [helper.make_node("Conv", ["sig", "cw", "cb"], ["c1"], name="conv1", pads=[1, 2], dilations=[2]),
             helper.make_node("BatchNormalization", ["c1", "g", "be", "mu", "var"], ["bn"], name="bn1"),
             helper.make_node("Clip", ["bn", "lo", "hi"], ["r6"], name="relu6"),
             helper.make_node("MaxPool", ["r6"], ["p1"], name="pool1", kernel_shape=[2], strides=[2]),
             helper.make_node("Conv", ["p1", "dw", "db"], ["c2"], name="dwconv", group=4, pads=[1, 1]),
             helper.make_node("Relu", ["c2"], ["a2"], name="relu2"),
             helper.make_node("GlobalAveragePool", ["a2"], ["gap"], name="gap"),
             helper.make_node("Flatten", ["gap"], ["f"], name="flat"),
             helper.make_node("Gemm", ["f", "fw", "fb"], ["h"], name="fc", transB=1),
             helper.make_node("Tanh", ["h"], ["y"], name="tanh")]
    return _model(nodes, [("sig", (2, 16))], ["y"], inits, opset)


def cnn23d(seed=2, opset=21):
    """Conv 2-D with auto_pad SAME_UPPER, AveragePool, a residual Add, Concat of feature maps,
    Unsqueeze to 3-D, Conv 3-D, Squeeze back, a Reshape to (B, N) whose shape is computed by
    Shape/Gather/Concat (folded), Gemm."""
    r = np.random.default_rng(seed)
    inits = [_t("w1", r.normal(0, 0.4, (3, 1, 3, 3))), _t("b1", r.normal(0, 0.1, 3)),
             _t("w2", r.normal(0, 0.3, (3, 3, 3, 3))), _t("b2", r.normal(0, 0.1, 3)),
             _t("w3", r.normal(0, 0.3, (2, 6, 1, 2, 2))), _t("b3", r.normal(0, 0.1, 2)),
             _t("ax", np.array([2], dtype=np.int64), np.int64), _t("zero", np.array(0, dtype=np.int64), np.int64),
             _t("minus1", np.array([-1], dtype=np.int64), np.int64),
             _t("fw", r.normal(0, 0.3, (2 * 1 * 2 * 2, 5)))]
    nodes = [helper.make_node("Conv", ["img", "w1", "b1"], ["c1"], name="conv1", auto_pad="SAME_UPPER", strides=[1, 1]),
             helper.make_node("Relu", ["c1"], ["a1"], name="relu1"),
             helper.make_node("AveragePool", ["a1"], ["p1"], name="avg", kernel_shape=[2, 2], strides=[2, 2]),
             helper.make_node("Conv", ["p1", "w2", "b2"], ["c2"], name="conv2", pads=[1, 1, 1, 1]),
             helper.make_node("Add", ["p1", "c2"], ["res"], name="residual"),
             helper.make_node("Relu", ["res"], ["a2"], name="relu2"),
             helper.make_node("Concat", ["a2", "p1"], ["cat"], name="cat", axis=1),
             helper.make_node("Unsqueeze", ["cat", "ax"], ["u"], name="to3d"),
             helper.make_node("Conv", ["u", "w3", "b3"], ["c3"], name="conv3d", strides=[1, 2, 2]),
             helper.make_node("Squeeze", ["c3", "ax"], ["s"], name="back2d"),
             helper.make_node("Shape", ["s"], ["shp"], name="shape"),
             helper.make_node("Gather", ["shp", "zero"], ["bsz"], name="batch", axis=0),
             helper.make_node("Unsqueeze", ["bsz", "zero"], ["bsz1"], name="batch1"),
             helper.make_node("Concat", ["bsz1", "minus1"], ["target"], name="target", axis=0),
             helper.make_node("Reshape", ["s", "target"], ["flat"], name="flatten"),
             helper.make_node("MatMul", ["flat", "fw"], ["y"], name="fc")]
    return _model(nodes, [("img", (1, 8, 8))], ["y"], inits, opset)


def unsupported_20(bad_index=12):
    """20 nodes of Gemm/Relu with a Softmax at `bad_index` (named Softmax_12 by default)."""
    r = np.random.default_rng(0)
    nodes, inits, prev = [], [], "x"
    for i in range(20):
        out = f"v{i}"
        if i == bad_index:
            nodes.append(helper.make_node("Softmax", [prev], [out], name=f"Softmax_{i}", axis=1))
        elif i % 2 == 0:
            inits += [_t(f"w{i}", r.normal(0, 0.3, (8, 8))), _t(f"b{i}", np.zeros(8))]
            nodes.append(helper.make_node("Gemm", [prev, f"w{i}", f"b{i}"], [out], name=f"Gemm_{i}"))
        else:
            nodes.append(helper.make_node("Relu", [prev], [out], name=f"Relu_{i}"))
        prev = out
    nodes.append(helper.make_node("Identity", [prev], ["y"], name="out"))
    return _model(nodes, [("x", (8,))], ["y"], inits)


def qdq_mlp(scale_x=2.0**-5, scale_h=2.0**-4, seed=3):
    """Gemm -> Relu with QuantizeLinear/DequantizeLinear (int8) on the input, the hidden value and the weights."""
    r = np.random.default_rng(seed)
    w1 = np.round(r.normal(0, 0.5, (8, 4)) * 64) / 64
    inits = [_t("w1q", np.round(w1 * 64), np.int8), _t("ws", 1 / 64), _t("zp8", 0, np.int8),
             _t("b1", r.normal(0, 0.1, 8)), _t("sx", scale_x), _t("sh", scale_h),
             _t("w2", r.normal(0, 0.3, (3, 8))), _t("b2", np.zeros(3))]
    nodes = [helper.make_node("QuantizeLinear", ["x", "sx", "zp8"], ["xq"], name="qx"),
             helper.make_node("DequantizeLinear", ["xq", "sx", "zp8"], ["xd"], name="dqx"),
             helper.make_node("DequantizeLinear", ["w1q", "ws", "zp8"], ["w1"], name="dqw"),
             helper.make_node("Gemm", ["xd", "w1", "b1"], ["h"], name="fc1", transB=1),
             helper.make_node("Relu", ["h"], ["a"], name="relu"),
             helper.make_node("QuantizeLinear", ["a", "sh", "zp8"], ["aq"], name="qa"),
             helper.make_node("DequantizeLinear", ["aq", "sh", "zp8"], ["ad"], name="dqa"),
             helper.make_node("Gemm", ["ad", "w2", "b2"], ["y"], name="fc2", transB=1)]
    return _model(nodes, [("x", (4,))], ["y"], inits)
