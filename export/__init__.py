"""Export: int16 power-of-two fixed point, the golden integer model (numpy) and the writers of
the `.ef16` bundle, ONNX, the C header/kernel and memory images.

Reads checkpoints from disk (never train's Python objects) and users' own models (ONNX files,
torch.export programs, torch modules through `from_torch`); its bundles are the contract for
hdl and firmware_sim. The golden model and the bundle reader run on numpy alone.
Must not import hdl, firmware_sim or hwr.
"""


def from_torch(module, example_inputs, **kwargs):
    """A torch module -> float `export.graph.Graph` (see `export.torch_import.from_torch`).

    Imported lazily: `import export` never loads torch or onnx."""
    from export.torch_import import from_torch as _from_torch

    return _from_torch(module, example_inputs, **kwargs)


def export_graph(graph, out_dir, **kwargs) -> dict:
    """Calibrate, quantize and write a Graph's bundle and files (see `export.pipeline.export_graph`)."""
    from export.pipeline import export_graph as _export_graph

    return _export_graph(graph, out_dir, **kwargs)
