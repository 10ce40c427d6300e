"""PyTorch in: a torch module (or a saved `torch.export` program, `.pt2`) -> the float `Graph`.

Owns: `from_torch(module, example_inputs)` and `graph_from_pt2(path)`. Both go through ONNX,
so one operator map (`export.onnx_ops`) serves every frontend and the exported ONNX file is
also the reference the import is checked against:
- `from_torch` uses `torch.onnx.export` with the TorchScript exporter (`dynamo=False`, the
  default here: a few seconds, and BatchNorm stays a node) or, with `dynamo=True`, the
  `torch.export`-based exporter (slower; needs onnxscript);
- `graph_from_pt2` loads the program with `torch.export.load` and exports it with the
  `torch.export`-based exporter (the only one that takes an ExportedProgram).
Inputs are named after the module's `forward` parameters (or `input_names`), outputs
`output` (or `output0`, `output1`, ...); the batch axis is dynamic.
Must not: import train, or be imported by the numpy-only side (torch loads here only).
"""

from __future__ import annotations

import contextlib
import inspect
import io
import sys
from pathlib import Path

from export.graph import Graph
from export.onnx_import import graph_from_onnx
from uav.errors import InputError

ONNX_OPSET = 18


def _names(module, n: int, input_names) -> list:
    if input_names is not None:
        names = [str(s) for s in input_names]
        if len(names) != n:
            raise InputError(f"{len(names)} input names for {n} example inputs")
        return names
    try:
        params = [p.name for p in inspect.signature(module.forward).parameters.values()
                  if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    except (TypeError, ValueError):
        params = []
    return params[:n] if len(params) >= n else [f"input{i}" for i in range(n)]


def to_onnx(module, example_inputs, input_names=None, output_names=None, dynamo: bool = False):
    """torch module + example inputs (a tensor or a tuple of tensors, batch first) -> onnx.ModelProto."""
    import onnx
    import torch

    if isinstance(example_inputs, torch.Tensor):
        example_inputs = (example_inputs,)
    example_inputs = tuple(example_inputs)
    if not example_inputs or not all(isinstance(t, torch.Tensor) for t in example_inputs):
        raise InputError("example_inputs must be a tensor or a tuple of tensors (batch axis first)")
    names = _names(module, len(example_inputs), input_names)
    was_training = module.training
    module.eval()
    try:
        with torch.no_grad():
            outs = module(*example_inputs)
        n_out = len(outs) if isinstance(outs, (tuple, list)) else 1
        outs_names = list(output_names) if output_names else (["output"] if n_out == 1 else
                                                              [f"output{i}" for i in range(n_out)])
        buf = io.BytesIO()
        quiet = contextlib.redirect_stdout(sys.stderr)  # the exporters print progress; stdout is for --json
        if dynamo:
            batch = torch.export.Dim("batch")
            prog = torch.export.export(module, example_inputs, dynamic_shapes=tuple({0: batch} for _ in names))
            with quiet:
                torch.onnx.export(prog, (), buf, dynamo=True, input_names=names, output_names=outs_names,
                                  opset_version=ONNX_OPSET)
        else:
            with quiet:
                torch.onnx.export(module, example_inputs, buf, dynamo=False, input_names=names,
                                  output_names=outs_names, opset_version=ONNX_OPSET, do_constant_folding=True,
                                  dynamic_axes={k: {0: "batch"} for k in names + outs_names})
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - the exporters raise many types for modules they cannot trace
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"torch.onnx.export failed: {first}") from None
    finally:
        module.train(was_training)
    return onnx.load_from_string(buf.getvalue())


def from_torch(module, example_inputs, name: str | None = None, input_names=None, dynamo: bool = False) -> Graph:
    """A torch.nn.Module (eval mode is used) -> float Graph, ready for `export.pipeline.export_graph`.

    example_inputs: a tensor or tuple of tensors with a batch axis first (their values only fix
    the shapes). InputError naming the first layer the bundle cannot represent.
    """
    model = to_onnx(module, example_inputs, input_names=input_names, dynamo=dynamo)
    g = graph_from_onnx(model, name=name or type(module).__name__.lower())
    g.kind = "torch"
    g.source_onnx = model  # export_graph checks the import against it (not plain data: kept out of meta)
    return g


def graph_from_pt2(path) -> tuple[Graph, object]:
    """A `torch.export.save`d program (.pt2) -> (float Graph, the ONNX model it went through)."""
    import onnx
    import torch

    path = Path(path)
    if not path.is_file():
        raise InputError(f"program file {path} does not exist")
    try:
        prog = torch.export.load(str(path))
    except Exception as exc:  # noqa: BLE001 - torch raises many types for files it cannot read
        raise InputError(f"{path} is not a torch.export program ({type(exc).__name__})") from None
    names = [s.arg.name for s in prog.graph_signature.input_specs if s.kind.name == "USER_INPUT"]
    buf = io.BytesIO()
    try:
        with contextlib.redirect_stdout(sys.stderr):  # the exporter prints progress; stdout is for --json
            torch.onnx.export(prog, (), buf, dynamo=True, input_names=names, opset_version=ONNX_OPSET)
    except Exception as exc:  # noqa: BLE001
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: torch.onnx.export failed: {first}") from None
    model = onnx.load_from_string(buf.getvalue())
    import re

    g = graph_from_onnx(model, name=re.sub(r"[^0-9A-Za-z_]", "_", path.stem) or "model")
    g.kind = "torch"
    return g, model
