"""What the ONNX frontend supports, and the refusal that needs neither onnx nor numpy.

Owns: the table of supported ONNX operators (`SUPPORTED`) and why others are refused
(`WHY`), the one-line refusal message (`fail`), and `refuse_unsupported_onnx`: the first
unsupported node of a file, read from the node list alone with a private protobuf message
type, so that `edgeflight export model.onnx` refuses in a fraction of a second.
Must not: import numpy, onnx or any other part of export at module level (the command's
start-up imports this module before anything heavy).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uav.errors import InputError

QONNX_DOMAINS = ("qonnx.custom_op.general", "finn.custom_op.general")
SUPPORTED = ("Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Conv", "BatchNormalization", "Relu", "LeakyRelu", "Clip",
             "PRelu", "MaxPool", "AveragePool", "GlobalAveragePool", "GlobalMaxPool", "Flatten", "Reshape", "Squeeze",
             "Unsqueeze", "Concat", "Identity", "Dropout", "Sigmoid", "Tanh", "QuantizeLinear", "DequantizeLinear",
             "Quant")
WHY = {
    "Softmax": "a normalisation over the whole output has no int16 fixed-point form in the bundle; export the "
               "logits and apply softmax on the host",
    "LSTM": "recurrent layers are not in the bundle format", "GRU": "recurrent layers are not in the bundle format",
    "RNN": "recurrent layers are not in the bundle format",
    "ConvTranspose": "transposed convolution is not in the bundle format",
    "Resize": "resampling is not in the bundle format", "Upsample": "resampling is not in the bundle format",
    "Pad": "explicit padding layers are not in the bundle format (use the convolution's own pads)",
}


def fail(node, why: str) -> InputError:
    return InputError(f"node {node_name(node)!r} ({node.op_type}) is not supported: {why}")


def node_name(node, index: int | None = None) -> str:
    return node.name or f"{node.op_type}_{index if index is not None else ''}".rstrip("_")


def first_unsupported(model) -> None:
    """InputError naming the first node that is neither supported nor computable from constants
    alone (those fold away). Cheap: one pass over the node list, no evaluation."""
    consts = {i.name for i in model.graph.initializer}
    for i, node in enumerate(model.graph.node):
        ins = [s for s in node.input if s]
        if node.op_type == "Constant" or (ins and all(s in consts for s in ins)) or node.op_type == "Shape":
            consts.update(node.output)
            continue
        if node.op_type not in SUPPORTED:
            if not node.name:
                node.name = f"{node.op_type}_{i}"
            raise fail(node, WHY.get(node.op_type, "the operator has no mapping to the bundle format"))


_ONNX_NODES = None


def _onnx_node_list_type():
    """A message type that reads only the node list of an ONNX ModelProto (graph = 7; in the
    graph node = 1 and initializer = 5 with name = 8; in a node input = 1, output = 2, name = 3,
    op_type = 4, domain = 7: the field numbers of onnx.proto), built with protobuf in a private
    descriptor pool; every other field is skipped by protobuf as unknown."""
    global _ONNX_NODES
    if _ONNX_NODES is None:
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        f = descriptor_pb2.FileDescriptorProto(name="edgeflight_onnx_nodes.proto", package="edgeflight_onnx_nodes",
                                               syntax="proto2")
        fdp = descriptor_pb2.FieldDescriptorProto
        opt, rep, string, msg = fdp.LABEL_OPTIONAL, fdp.LABEL_REPEATED, fdp.TYPE_STRING, fdp.TYPE_MESSAGE
        for name, fields in (("Model", [("graph", 7, opt, msg, "Graph")]),
                             ("Graph", [("node", 1, rep, msg, "Node"), ("initializer", 5, rep, msg, "Tensor")]),
                             ("Tensor", [("name", 8, opt, string, None)]),
                             ("Node", [("input", 1, rep, string, None), ("output", 2, rep, string, None),
                                       ("name", 3, opt, string, None), ("op_type", 4, opt, string, None),
                                       ("domain", 7, opt, string, None)])):
            m = f.message_type.add(name=name)
            for fname, number, label, ftype, tname in fields:
                fd = m.field.add(name=fname, number=number, label=label, type=ftype)
                if tname:
                    fd.type_name = f".edgeflight_onnx_nodes.{tname}"
        pool = descriptor_pool.DescriptorPool()
        pool.Add(f)
        _ONNX_NODES = message_factory.GetMessageClass(pool.FindMessageTypeByName("edgeflight_onnx_nodes.Model"))
    return _ONNX_NODES


@dataclass(frozen=True)
class Scanned:
    """What `refuse_unsupported_onnx` found acceptable: the file (path, size, modification
    time), so that a later step can skip the same scan while the file is unchanged."""

    path: str
    size: int
    mtime_ns: int

    def matches(self, path) -> bool:
        try:
            st = Path(path).stat()
        except OSError:
            return False
        return (str(Path(path).resolve()), st.st_size, st.st_mtime_ns) == (self.path, self.size, self.mtime_ns)


def refuse_unsupported_onnx(path) -> Scanned | None:
    """InputError naming the first ONNX node the bundle cannot run (`first_unsupported`,
    the same message as the full import), from the node list alone, without importing onnx.
    Returns the `Scanned` stamp of the file that passed (pass it on: `export.pipeline.load_model`
    then skips the scan), or None for a file this cannot read (left to the full import, which
    names the problem)."""
    try:
        st = Path(path).stat()
        model = _onnx_node_list_type().FromString(Path(path).read_bytes())
    except Exception:  # noqa: BLE001 - not a protobuf this reads: the full import reports it
        return None
    first_unsupported(model)
    return Scanned(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)
