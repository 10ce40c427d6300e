"""Bounded-memory evaluation for the export job: the float graph and the golden model run over
a data set in batches sized to a memory budget, each batch as a stream of values
(`Graph.stream`, `GoldenModel.stream_codes`) that drops a value once its last reader ran.

Owns: the working-set estimate of a graph per sample (`peak_elements`) and the batch size it
implies (`batch_size`), batched float outputs (`forward_outputs`), batched golden codes
(`golden_outputs`), the calibration statistic collected on the fly (`value_ranges`: max |v| of
every value, the same numbers as a forward that keeps every value), and one golden run over
an evaluation set that gives its output codes, saturation counts and the per-layer error of
the int16 bundle against the float graph, accumulated batch by batch (`golden_pass`).
Must not: import torch, onnx or write files.
"""

from __future__ import annotations

from itertools import zip_longest

import numpy as np

from export.golden import GoldenModel
from export.graph import Graph

MEMORY_BUDGET = 256 * 2**20  # bytes of live arrays one batch may take (float64 values + conv patches)
MAX_BATCH = 256
# The float64 sums of a BLAS product can differ in the last bit with the number of rows it is
# given, so the float forwards whose results reach the bundle (the calibration maxima, the
# output error of the report) keep the batches they always had: CALIB_BATCH samples for the
# calibration maxima, the whole evaluation set for the output error. Streaming bounds their
# memory to the live values of such a batch; everything else (golden runs, per-layer error,
# ONNX checks) runs in `batch_size` batches, where the results do not depend on the batch.
CALIB_BATCH = 256


def _node_work(node, in_shapes: list, out_shape: tuple) -> int:
    """Elements a layer needs while it runs, besides the live values: a conv's patch matrix
    (float64, and its copy in the golden model's exact product) and the output's accumulator."""
    out = int(np.prod(out_shape))
    if node.op == "conv3d":
        fan_in = int(np.prod(node.arrays["weight"].shape[1:]))
        return 2 * (out // int(out_shape[0])) * fan_in + 2 * out
    return 2 * out + sum(int(np.prod(s)) for s in in_shapes)


def peak_elements(graph: Graph) -> int:
    """Largest number of array elements alive at once per sample while `graph.stream` runs:
    the values still to be read plus the running layer's working set (`_node_work`)."""
    shapes, last = graph.shapes(), graph.last_reads()
    live = {k: int(np.prod(shapes[k])) for k in graph.inputs}
    peak = sum(live.values())
    for i, node in enumerate(graph.nodes):
        work = _node_work(node, [shapes[s] for s in node.inputs], shapes[node.output])
        peak = max(peak, sum(live.values()) + work + int(np.prod(shapes[node.output])))
        for s in node.inputs:
            if last.get(s) == i:
                live.pop(s, None)
        if node.output in last:
            live[node.output] = int(np.prod(shapes[node.output]))
    return peak


def batch_size(graph: Graph, budget: int | None = None) -> int:
    """Samples per batch whose float64 working set (`peak_elements`) fits `budget` bytes
    (default MEMORY_BUDGET), between 1 and MAX_BATCH."""
    budget = MEMORY_BUDGET if budget is None else int(budget)
    return int(min(MAX_BATCH, max(1, budget // (8 * max(1, peak_elements(graph))))))


def samples(feeds: dict) -> int:
    return int(np.asarray(next(iter(feeds.values()))).shape[0])


def batches(feeds: dict, batch: int):
    """Consecutive slices of every array of `feeds` along the first axis, `batch` samples each."""
    n = samples(feeds)
    for start in range(0, n, batch):
        yield {k: np.asarray(v)[start:start + batch] for k, v in feeds.items()}


def forward_outputs(graph: Graph, feeds: dict, batch: int | None = None) -> dict:
    """graph.forward(feeds) batch by batch (outputs concatenated): the same values, bounded memory."""
    batch = batch or batch_size(graph)
    parts = [graph.forward(part) for part in batches({k: feeds[k] for k in graph.inputs}, batch)]
    return {o.name: np.concatenate([p[o.name] for p in parts]) for o in graph.outputs}


def golden_outputs(model: GoldenModel, codes: dict, batch: int, stats: dict | None = None) -> dict:
    """model.run_codes(codes, stats=stats) batch by batch (outputs concatenated, stats summed)."""
    parts = [model.run_codes(part, stats=stats) for part in batches({k: codes[k] for k in model.input_names}, batch)]
    return {k: np.concatenate([p[k] for p in parts]) for k in model.output_names}


def value_ranges(graph: Graph, feeds: dict, batch: int = CALIB_BATCH) -> dict:
    """max |value| over `feeds` of every value of `graph` (inputs included), collected while
    batches of `batch` samples stream through the float forward: no value outlives its last
    reader, and the maxima are those of a forward that keeps every value of the same batches."""
    ranges: dict = {}
    for part in batches({k: feeds[k] for k in graph.inputs}, batch):
        for name, v in graph.stream(part):
            ranges[name] = max(ranges.get(name, 0.0), float(np.max(np.abs(v))) if v.size else 0.0)
    return ranges


def _paired(floats, codes):
    """(name, float value, int16 codes) for every value both streams yield, as soon as both
    have it (the streams of one graph and its bundle yield the values in the same order)."""
    pend_f, pend_c = {}, {}
    for fv, cv in zip_longest(floats, codes):
        if fv is not None:
            pend_f[fv[0]] = fv[1]
        if cv is not None:
            pend_c[cv[0]] = cv[1]
        for name in [k for k in pend_f if k in pend_c]:
            yield name, pend_f.pop(name), pend_c.pop(name)


def golden_pass(graph: Graph, bundle, feeds: dict, batch: int | None = None) -> tuple[dict, dict, dict]:
    """One streamed run of the golden model over real inputs `feeds`, with the folded float
    graph running side by side: (output codes, saturation counts as `GoldenModel.predict`
    gives them, per-layer error). The per-layer error compares each layer's int16 output with
    the float network's value at the same place (the folded graph, so a conv reports its
    BatchNorm and activation too): max / mean |error| in real units and the max in % of that
    value's range over `feeds`; per layer only a running max, sum, count, min and max are kept."""
    from export.graph import prepare

    model = GoldenModel(bundle)
    g = prepare(graph)
    outputs = {layer["output"] for layer in bundle.layers}
    acc: dict = {}
    stats: dict = {}
    codes: dict = {k: [] for k in model.output_names}
    for part in batches({k: feeds[k] for k in g.inputs}, batch or batch_size(g)):
        codes_in = model.quantize_inputs(part, stats)
        for name, f, q in _paired(g.stream(part), model.stream_codes(codes_in, stats)):
            if name in codes:
                codes[name].append(q)
            if name not in outputs or f.size == 0:
                continue
            f = f.reshape(f.shape[0], -1)
            err = np.abs(model.dequantize(name, q).reshape(f.shape) - f)
            a = acc.setdefault(name, [0.0, 0.0, 0, np.inf, -np.inf])
            a[0] = max(a[0], float(err.max()))
            a[1] += float(err.sum())
            a[2] += err.size
            a[3], a[4] = min(a[3], float(f.min())), max(a[4], float(f.max()))
    errors = {}
    for layer in bundle.layers:
        v = layer["output"]
        if v not in acc:
            continue
        mx, total, count, lo, hi = acc[v]
        span = hi - lo
        errors[layer["name"]] = {"op": layer["op"], "frac_bits": int(bundle.values[v]["frac_bits"]),
                                 "max_abs_error": mx, "mean_abs_error": total / count,
                                 "max_error_pct_of_range": float(100 * mx / span) if span > 0 else 0.0}
    return {k: np.concatenate(v) for k, v in codes.items()}, stats, errors


def per_layer_error(graph: Graph, bundle, feeds: dict, batch: int | None = None) -> dict:
    """The per-layer error of `golden_pass` alone."""
    return golden_pass(graph, bundle, feeds, batch)[2]
