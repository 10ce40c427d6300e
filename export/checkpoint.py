"""Reading training checkpoints into the float `Graph` (the train -> export contract).

Owns: loading a checkpoint file with `torch.load(weights_only=True)` (torch imported lazily,
here only), checking its format tag, and one adapter per checkpoint `kind` that turns the
trainer's plain-data `config` + `state_dict` into a `Graph`:

- ``planner_dqn`` (train/dqn.py `network_config`): ``config["layers"]`` of dicts with a
  ``type`` (conv3d, maxpool3d, batchnorm3d, relu, flatten, concat_state, linear), state-dict
  keys ``layers.<i>.<param>``, inputs ``grid`` (1, N, N, N) and ``state`` (9,), and the input
  scalings ``config["input_scale"]`` that the network applies inside (folded into weights).
- ``tracker_actor`` (train/td3.py `actor_config`): ``config["layers"]`` of linear layers
  named by their state-dict prefix (``net.0``, ``net.2``, ...) each with an ``activation``
  (relu, or leaky_relu with ``negative_slope``), ``input_dim``, and ``output_scaling``
  (``offset``, ``gain``, clip limits ``low``/``high``); without ``layers``, a fully connected
  chain inferred from the state dict (2-D ``*.weight`` tensors in order), ReLU between,
  LeakyReLU on the outputs.
- any kind whose config holds ``export_graph`` (the generic layer list of `export.graph`).

Must not: import train (it reads the file, never the trainer's Python objects), quantize.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from export.graph import Graph, graph_from_layers
from uav.errors import InputError
from uav.integrity import tensor_digest, verify_digest

FORMAT = "edgeflight-checkpoint"
VERSION = 1
KINDS = ("planner_dqn", "tracker_actor")
TRACKER_OUTPUT_SLOPE = 0.01  # uav.controllers.OUTPUT_NEGATIVE_SLOPE, when a config does not say


def load_checkpoint_file(path) -> dict:
    """torch.load(path, weights_only=True) -> dict with numpy state dict; InputError on defects."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {path} does not exist or is not a file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt or unsafe files
        raise InputError(f"{path} is not a readable checkpoint ({type(exc).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path} is not an edgeflight checkpoint (missing format tag)")
    if data.get("version") != VERSION:
        raise InputError(f"{path}: unsupported checkpoint version {data.get('version')!r} (expected {VERSION})")
    for key in ("config", "state_dict"):
        if not isinstance(data.get(key), dict):
            raise InputError(f"{path}: checkpoint field {key!r} is missing or not a dict")
    state, raw = {}, {}
    for name, t in data["state_dict"].items():
        if not isinstance(t, torch.Tensor):
            raise InputError(f"{path}: state_dict entry {name!r} is not a tensor")
        raw[name] = t.detach().cpu().numpy()
        arr = t.detach().cpu().double().numpy() if t.is_floating_point() else t.detach().cpu().numpy()
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise InputError(f"{path}: state_dict entry {name!r} contains NaN or inf")
        state[name] = arr
    verify_digest(path, data.get("digest"), lambda: tensor_digest(data["config"], raw))
    extra = data.get("extra") if isinstance(data.get("extra"), dict) else {}
    calib = {}
    if isinstance(extra.get("calibration"), dict):
        for k, v in extra["calibration"].items():
            if isinstance(v, torch.Tensor):
                calib[k] = v.detach().cpu().double().numpy()
    return {"path": str(path), "kind": str(data.get("kind")), "config": data["config"], "state_dict": state,
            "meta": data.get("meta") if isinstance(data.get("meta"), dict) else {}, "calibration": calib}


def _typed_layers(config: dict, state: dict, prefix: str = "layers", concat_input: str | None = None) -> list:
    """The trainers' ``type`` layer list -> the generic layer list of `export.graph`."""
    out = []
    for i, spec in enumerate(config["layers"]):
        if not isinstance(spec, dict) or "type" not in spec:
            raise InputError(f"config layer {i} has no 'type'")
        t = spec["type"]
        param = f"{prefix}.{i}"
        name = spec.get("name", f"{t}{i}")
        if t == "conv3d":
            out.append({"op": "conv3d", "param": param, "name": name, "stride": spec.get("stride", 1),
                        "padding": spec.get("padding", 0)})
        elif t == "linear":
            out.append({"op": "dense", "param": param, "name": name})
        elif t in ("batchnorm3d", "batchnorm1d", "batchnorm"):
            out.append({"op": "batchnorm", "param": param, "name": name, "eps": spec.get("eps", 1e-5)})
        elif t == "relu":
            out.append({"op": "relu", "name": name})
        elif t == "leaky_relu":
            out.append({"op": "leaky_relu", "name": name,
                        "slope": spec.get("negative_slope", spec.get("slope", TRACKER_OUTPUT_SLOPE))})
        elif t == "maxpool3d":
            out.append({"op": "maxpool3d", "name": name, "kernel": spec.get("kernel", 2),
                        "stride": spec.get("stride", spec.get("kernel", 2)), "ceil_mode": spec.get("ceil_mode", False),
                        "padding": spec.get("padding", 0)})
        elif t == "flatten":
            out.append({"op": "flatten", "name": name})
        elif t == "concat_state":
            if concat_input is None:
                raise InputError("config layer 'concat_state' needs a second input")
            out.append({"op": "concat", "name": name, "inputs": [out[-1].get("output", out[-1]["name"]), concat_input]})
        elif t in ("add", "concat"):  # reads named values (the planner's 'wave' preset)
            out.append({"op": t, "name": name, "inputs": [str(v) for v in spec["inputs"]]})
        elif t in ("dropout", "identity"):
            continue
        else:
            raise InputError(f"config layer {i}: unsupported layer type {t!r}")
        if "input" in spec:  # a named value instead of the previous layer's output
            out[-1]["input"] = str(spec["input"])
    return out


def _planner_graph(config: dict, state: dict, meta: dict) -> Graph:
    for key in ("layers", "inputs"):
        if key not in config:
            raise InputError(f"planner_dqn config lacks {key!r}")
    inputs = config["inputs"]
    if set(inputs) != {"grid", "state"}:
        raise InputError(f"planner_dqn config inputs must be 'grid' and 'state', got {sorted(inputs)}")
    scales = config.get("input_scale", {"grid": 1.0, "state": 1.0})
    pre = [{"op": "mul", "name": "grid_scaled", "input": "grid", "value": float(scales.get("grid", 1.0))},
           {"op": "mul", "name": "state_scaled", "input": "state", "value": float(scales.get("state", 1.0))}]
    layers = _typed_layers(config, state, concat_input="state_scaled")
    layers[0] = {**layers[0], "input": "grid_scaled"}
    last = layers[-1]
    layers[-1] = {**last, "output": "q"}
    return graph_from_layers("planner", "planner_dqn",
                             {"grid": tuple(inputs["grid"]), "state": tuple(inputs["state"])},
                             pre + layers, state, outputs=[{"name": "q"}],
                             meta={"source_config": {k: v for k, v in config.items() if k != "layers"}})


def _mlp_from_state(state: dict) -> list:
    keys = [k for k, v in state.items() if k.endswith(".weight") and v.ndim == 2]
    if not keys:
        raise InputError("tracker_actor state_dict has no 2-D '.weight' tensors")
    return [k[: -len(".weight")] for k in keys]


def _tracker_layers_from_config(config: dict, state: dict, slope: float) -> list:
    """train/td3.py `actor_config`: linear layers named by their state-dict prefix (net.0,
    net.2, ...), each with its own `activation` (relu | leaky_relu + negative_slope)."""
    layers = []
    for i, spec in enumerate(config["layers"]):
        if not isinstance(spec, dict):
            raise InputError(f"config layer {i} is not a dict")
        if spec.get("type", "linear") != "linear":
            return _typed_layers(config, state, prefix=config.get("param_prefix", "layers"))
        param = spec.get("name", f"layers.{i}")
        layers.append({"op": "dense", "param": param, "name": f"fc{i + 1}"})
        act = spec.get("activation", "none")
        if act == "relu":
            layers.append({"op": "relu", "name": f"h{i + 1}"})
        elif act == "leaky_relu":
            layers.append({"op": "leaky_relu", "name": f"h{i + 1}",
                           "slope": float(spec.get("negative_slope", slope))})
        elif act not in ("none", None, "identity"):
            raise InputError(f"config layer {i}: unsupported activation {act!r}")
    return layers


def _tracker_graph(config: dict, state: dict, meta: dict) -> Graph:
    slope = float(config.get("output_negative_slope", config.get("negative_slope", TRACKER_OUTPUT_SLOPE)))
    if "layers" in config:
        layers = _tracker_layers_from_config(config, state, slope)
    else:
        prefixes = _mlp_from_state(state)
        layers = []
        for i, p in enumerate(prefixes):
            layers.append({"op": "dense", "param": p, "name": f"fc{i + 1}"})
            if i < len(prefixes) - 1:
                layers.append({"op": "relu", "name": f"h{i + 1}"})
            else:
                layers.append({"op": "leaky_relu", "name": "y", "slope": slope})
    first = next(l for l in layers if l["op"] == "dense")
    obs_dim = int(config.get("input_dim", config.get("obs_dim", state[f"{first['param']}.weight"].shape[1])))
    layers[-1] = {**layers[-1], "output": "action"}
    out = {"name": "action"}
    sc = config.get("output_scaling")
    extra_meta = {}
    if isinstance(sc, dict):
        out["scale"] = sc.get("gain", sc.get("scale"))
        out["offset"] = sc.get("offset")
        if "low" in sc and "high" in sc:  # the command is clip(offset + gain * y, low, high)
            extra_meta["output_limits"] = {"low": [float(v) for v in sc["low"]], "high": [float(v) for v in sc["high"]],
                                           "names": sc.get("names"), "units": sc.get("units")}
    layout = config.get("input", {}).get("layout") if isinstance(config.get("input"), dict) else None
    if isinstance(layout, list):  # rotation-matrix entries are bounded by 1 whatever the flight
        bounds = np.full(obs_dim, np.nan)
        for item in layout:
            if isinstance(item, (list, tuple)) and len(item) == 3 and "rotation" in str(item[0]):
                bounds[int(item[1]):int(item[2])] = 1.0
        extra_meta["input_bounds"] = {"state": bounds}
    return graph_from_layers("tracker", "tracker_actor", {"state": (obs_dim,)}, layers, state, outputs=[out],
                             meta={"source_config": {k: v for k, v in config.items() if k != "layers"}, **extra_meta})


def _generic_graph(kind: str, config: dict, state: dict, meta: dict) -> Graph:
    spec = config["export_graph"]
    if not isinstance(spec, dict) or "layers" not in spec or "inputs" not in spec:
        raise InputError("config export_graph needs 'inputs' and 'layers'")
    inputs = {str(k): tuple(v) for k, v in spec["inputs"].items()}
    return graph_from_layers(str(spec.get("name", kind)), kind, inputs, spec["layers"], state,
                             outputs=spec.get("outputs"), meta={"source_config": {}})


def graph_from_checkpoint(data: dict, kind: str | None = None) -> Graph:
    """A loaded checkpoint (load_checkpoint_file) -> float Graph, by its kind's adapter.

    kind: if given, the checkpoint must be of that kind. InputError on unknown kinds or on a
    config/state dict the adapter cannot interpret.
    """
    k = data["kind"]
    if kind is not None and k != kind:
        raise InputError(f"{data.get('path', 'checkpoint')} holds a {k!r} checkpoint, expected {kind!r}")
    config, state, meta = data["config"], data["state_dict"], data.get("meta", {})
    try:
        if isinstance(config.get("export_graph"), dict):
            g = _generic_graph(k, config, state, meta)
        elif k == "planner_dqn":
            g = _planner_graph(config, state, meta)
        elif k == "tracker_actor":
            g = _tracker_graph(config, state, meta)
        else:
            raise InputError(f"cannot export a {k!r} checkpoint (known kinds: {', '.join(KINDS)})")
    except (KeyError, TypeError, IndexError) as exc:
        raise InputError(f"{data.get('path', 'checkpoint')}: {k} config not understood ({type(exc).__name__}: {exc})") \
            from None
    g.meta["checkpoint"] = data.get("path")
    g.meta["checkpoint_meta"] = {kk: v for kk, v in meta.items() if isinstance(v, (int, float, str, bool))}
    return g
