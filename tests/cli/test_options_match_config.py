"""The command-line options are the config dataclasses' fields: one name per field and the same
default, so a default is never restated by hand and drifts.

The commands cannot build their options from the dataclasses (that would import torch and the
stages when the CLI starts), so this test holds them together, in two ways:
- by name and default (`SPECS`): every option of a command is a field of its config (or an
  argument of the stage function it calls), under the same name, with the same default; the
  exceptions are listed below, each with its reason;
- by behaviour: a command run with no options hands its stage exactly the dataclass's default
  config (the stage is replaced by a recorder), which also covers the options whose default
  the command converts (minutes -> seconds, '0,0,0' -> a tuple, 0 -> None, ...).
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import typer.main
from typer.testing import CliRunner

from edgeflight_cli.main import app

runner = CliRunner()

PASS_THROUGH = "None: the config's (or the preset's) own default applies"
BEHAVIOUR = "converted by the command; its default is checked by the behaviour test below"


@dataclass
class Spec:
    command: tuple[str, ...]
    targets: tuple  # dataclasses and/or the stage functions the options feed, searched in order
    renamed: dict[str, str] = field(default_factory=dict)  # option -> field (dotted: a nested field)
    not_fields: dict[str, str] = field(default_factory=dict)  # option -> why it is no field
    unchecked_default: dict[str, str] = field(default_factory=dict)  # option -> why its default is not compared


RENAMED_UNIT = "the option drops the field's unit suffix (its help names the unit)"

SPECS = [
    Spec(("train", "planner"), ("train.dqn:DQNConfig",),
         renamed={"minutes": "max_minutes"},
         not_fields={"out": "the run directory, an argument of train.dqn.train",
                     "resume": "continue from OUT/checkpoint.pt: an argument of train.dqn.train",
                     "ship": "also write the small model file: train.dqn.ship_model",
                     "demos": "switches the demonstration stage (train.dqn.DEMO_STAGE: demo_* fields) on or off",
                     "stop_after": "stop after N episodes of this call: an argument of train.dqn_plan.train_planner"},
         unchecked_default={k: PASS_THROUGH for k in ("episodes", "seed", "reward", "progressive", "controlled",
                                                      "reinit", "gains")}),
    Spec(("train", "tracker"), ("train.td3:TrackerConfig",),
         renamed={"state": "extended", "minutes": "time_budget_s"},
         not_fields={"out": "the checkpoint to write, an argument of train.td3.train_tracker",
                     "preset": "chooses TrackerConfig() or train.tracker_presets.ci_config()",
                     "resume": "an argument of train.td3.train_tracker",
                     "curves": "plot of the curves: train.td3.plot_curves",
                     "strip": "also write the small artifact: train.td3.strip_checkpoint"},
         unchecked_default={"state": BEHAVIOUR + " ('extended' -> extended=True)",
                            "minutes": BEHAVIOUR + " (minutes -> seconds)",
                            "pretrain_rounds": PASS_THROUGH, "td3_steps": PASS_THROUGH,
                            "expert_gains": PASS_THROUGH + " (None keeps the field's () = Lee's gains)"}),
    Spec(("prune", "planner"), ("train.prune:PruneConfig",),
         not_fields={"src": "the checkpoint to prune, an argument of train.prune.prune_planner",
                     "out": "the checkpoint to write, an argument of train.prune.prune_planner"},
         unchecked_default={"ratios": BEHAVIOUR + " (text -> dict)",
                            **{k: PASS_THROUGH for k in ("rounds", "penalty_episodes", "episodes_per_penalty",
                                                         "retrain_episodes", "rho0", "admm_update", "bias_l2",
                                                         "seed")}}),
    Spec(("eval", "planner"), ("train.eval_planner:evaluate", "edgeflight_cli.sweep.shard:evaluate_planner")),
    Spec(("eval", "tracker"), ("uav.rollout:evaluate", "train.eval_tracker:make_controller",
                               "edgeflight_cli.sweep.shard:evaluate_trackers"),
         renamed={"controller": "name"},
         not_fields={"trajectories": "how many of the test references are flown (selects the references)",
                     "reference_file": "the user's references replace the test set (uav.references)"}),
    Spec(("sitl",), ("firmware_sim.sitl:SitlConfig",),
         renamed={"lockstep_timeout": "lockstep_timeout_s", "wind": "wind.mean_wind", "turbulence": "wind.turbulence",
                  "gusts": "wind.gusts", "gust_period": "wind.gust_period_s", "gust_duration": "wind.gust_duration_s",
                  "no_drag": "wind.drag", "noise_scale": "noise", "param": "params"},
         not_fields={"no_gcs": "sets gcs_port to None (an int option cannot be None)",
                     "duration": "how long this run lasts: an argument of SitlServer.run"},
         unchecked_default={k: BEHAVIOUR for k in ("serial_baud", "home", "wind", "turbulence", "gusts", "no_drag",
                                                   "noise_scale", "signing_key", "param")}),
    Spec(("fly",), ("firmware_sim.controller.fly:FlightConfig",),
         renamed={"settle": "settle_s", "estimate_timeout": "estimate_timeout_s", "hold_time": "hold_time_s",
                  "link_timeout": "link_timeout_s", "connect_timeout": "connect_timeout_s",
                  "max_duration": "max_duration_s", "out": "out_dir", "no_plots": "plots"},
         not_fields={k: "builds the flight's world (edgeflight_cli.fly_cmds.build_world)" for k in
                     ("scenario_file", "scenario_index", "world_seed", "grid", "obstacles", "rooms", "min_distance",
                      "cell_size")},
         unchecked_default={"out": "the command writes its files to fly_out/ by default; the library none",
                            "no_plots": BEHAVIOUR + " (no_plots=False -> plots=True)"}),
    Spec(("export",), ("export.pipeline:export_checkpoint",),
         renamed={"checkpoint": "ckpt", "out": "out_dir"},
         unchecked_default={"checkpoint": "required", "out": "required",
                            "formats": "text; parsed by export.pipeline.parse_formats (checked below)"}),
    *[Spec(("rtl", name), ("hdl.params:ArrayConfig", *extra), renamed=renamed, not_fields=nf,
           unchecked_default=uc)
      for name, extra, renamed, nf, uc in [
          ("compile", (), {}, {"bundle": "the bundle file"}, {}),
          ("verify", ("hdl.verify:verify",), {"sim": "simulator"},
           {"bundle": "the bundle file", "vectors": "how many input vectors are generated",
            "inputs": "recorded inputs instead of generated ones", "kind": "which input generator",
            "seed": "seed of the generated inputs",
            "build": "an `rtl build` folder whose generic array runs the bundle (its sizes replace the options)"}, {}),
          ("verilog", ("hdl.synth:write_verilog",), {"out": "out_dir"},
           {"bundle": "the bundle file", "check": "also parse the result with yosys (hdl.synth.check_verilog)"},
           {"out": "required"}),
          ("synth", ("hdl.synth:synthesize",), {"freq": "freq_mhz"}, {"bundle": "the bundle file"}, {}),
      ]],
    Spec(("gains",), ("uav.gains:select_gains",), not_fields={"out": "where to save the result (.npz)"}),
]


def _load(ref: str):
    import importlib

    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


_MISSING = object()


def _defaults(target) -> dict:
    """Field / parameter name -> default (_MISSING when it has none); nested dataclass fields
    appear as 'outer.inner' as well."""
    out = {}
    if dataclasses.is_dataclass(target):
        for f in dataclasses.fields(target):
            if f.default is not dataclasses.MISSING:
                value = f.default
            elif f.default_factory is not dataclasses.MISSING:
                value = f.default_factory()
            else:
                value = _MISSING
            out[f.name] = value
            if dataclasses.is_dataclass(value):
                out.update({f"{f.name}.{k}": v for k, v in _defaults(type(value)).items()})
    else:
        for p in inspect.signature(target).parameters.values():
            out[p.name] = _MISSING if p.default is inspect.Parameter.empty else p.default
    return out


def _command(path):
    cmd = typer.main.get_command(app)
    for name in path:
        cmd = cmd.commands[name]
    return cmd


def _same(a, b) -> bool:
    if dataclasses.is_dataclass(a) and type(a) is type(b):
        return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _differences(got, want, skip=()) -> list[str]:
    return [f"{f.name}: command {getattr(got, f.name)!r} != default {getattr(want, f.name)!r}"
            for f in dataclasses.fields(want) if f.name not in skip and not _same(getattr(got, f.name),
                                                                                  getattr(want, f.name))]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: " ".join(s.command))
def test_options_are_fields_with_the_same_default(spec):
    fields = {}
    for ref in reversed(spec.targets):  # the first target wins a shared name
        fields.update(_defaults(_load(ref)))
    options = {p.name: p for p in _command(spec.command).params if p.name != "json_out"}
    for name in (*spec.renamed, *spec.not_fields, *spec.unchecked_default):
        assert name in options, f"the exception list names {name!r}, which is no option of the command"
    problems, used = [], {}
    for name, param in options.items():
        if name in spec.not_fields:
            continue
        target = spec.renamed.get(name, name)
        if target not in fields:
            problems.append(f"--{name.replace('_', '-')}: no field {target!r} in {', '.join(spec.targets)}")
            continue
        if target in used:
            problems.append(f"--{name} and --{used[target]} both set {target!r}")
        used[target] = name
        if name in spec.unchecked_default:
            continue
        default = param.default
        if isinstance(default, Path):
            default = str(default)
        if fields[target] is _MISSING:
            problems.append(f"--{name}: {target!r} has no default to compare with (list it with a reason)")
        elif not _same(default, fields[target]):
            problems.append(f"--{name}: default {default!r} != {target} = {fields[target]!r}")
    assert not problems, "; ".join(problems)


# --- behaviour: the default command line builds the default config -----------------------
class _Stop(Exception):
    """Raised by a recorder once it has what the test needs."""


def test_train_planner_defaults_are_dqnconfig(monkeypatch, tmp_path):
    import train.dqn as dqn
    import train.dqn_plan as dqn_plan

    seen = {}

    def record(cfg, run_dir, resume=True, on_progress=None, stop_after=None):
        seen["cfg"] = cfg
        return {"episodes": 0, "updates": 0, "wall_s": 0.0, "last": None, "checkpoint": str(run_dir)}

    # the command calls train.dqn_plan.train_planner (every preset); replaced there, it never trains,
    # whichever test imported the module first
    monkeypatch.setattr(dqn_plan, "train_planner", record)
    res = runner.invoke(app, ["train", "planner", "--out", str(tmp_path / "run"), "--json"])
    assert res.exit_code == 0, res.output
    assert not _differences(seen["cfg"], dqn.DQNConfig()), _differences(seen["cfg"], dqn.DQNConfig())


def test_train_tracker_defaults_are_trackerconfig(monkeypatch, tmp_path):
    import train.td3 as td3

    seen = {}

    def record(cfg, out_path=None, resume=None, log=None):
        seen["cfg"] = cfg
        return {"curves": {"validation": []}, "state": {"phase": "td3", "round": 0, "td3_step": 0, "updates": 0}}

    monkeypatch.setattr(td3, "train_tracker", record)
    res = runner.invoke(app, ["train", "tracker", "--out", str(tmp_path / "t.pt"), "--json"])
    assert res.exit_code == 0, res.output
    assert not _differences(seen["cfg"], td3.TrackerConfig()), _differences(seen["cfg"], td3.TrackerConfig())


def test_prune_planner_defaults_are_pruneconfig(monkeypatch, tmp_path):
    import train.prune as prune

    seen = {}

    def record(src, out, cfg, on_progress=None):
        seen["cfg"] = cfg
        raise _Stop

    monkeypatch.setattr(prune, "prune_planner", record)
    src = tmp_path / "early.pt"
    src.write_bytes(b"read by the recorder only")
    res = runner.invoke(app, ["prune", "planner", "--from", str(src), "--out", str(tmp_path / "p.pt")])
    assert isinstance(res.exception, _Stop), res.output
    assert not _differences(seen["cfg"], prune.PruneConfig()), _differences(seen["cfg"], prune.PruneConfig())


def test_eval_planner_defaults_are_evaluates(monkeypatch):
    import train.eval_planner as ep

    want = _defaults(ep.evaluate)
    seen = {}

    def record(**kwargs):
        seen.update(kwargs)
        return {}

    monkeypatch.setattr(ep, "evaluate", record)
    res = runner.invoke(app, ["eval", "planner", "--planner", "astar", "--json"])
    assert res.exit_code == 0, res.output
    diffs = [f"{k}: {v!r} != {want[k]!r}" for k, v in seen.items() if k != "planner" and not _same(v, want[k])]
    assert not diffs, diffs


def test_sitl_defaults_are_sitlconfig(monkeypatch):
    import firmware_sim.sitl as sitl

    seen = {}

    class Recorder:
        def __init__(self, cfg):
            seen["cfg"] = cfg
            raise _Stop

    monkeypatch.setattr(sitl, "SitlServer", Recorder)
    res = runner.invoke(app, ["sitl"])
    assert isinstance(res.exception, _Stop), res.output
    assert not _differences(seen["cfg"], sitl.SitlConfig()), _differences(seen["cfg"], sitl.SitlConfig())


def test_fly_defaults_are_flightconfig(monkeypatch, tmp_path):
    import importlib

    fly = importlib.import_module("firmware_sim.controller.fly")  # the package exports a function `fly`
    seen = {}

    def record(cfg):
        seen["cfg"] = cfg
        raise _Stop

    monkeypatch.setattr(fly, "prepare", record)
    monkeypatch.chdir(tmp_path)  # an empty folder: the default tracker bundle is the shipped one, found anyway
    res = runner.invoke(app, ["fly"])
    assert isinstance(res.exception, _Stop), res.output
    cfg = seen["cfg"]
    want = fly.FlightConfig(world=cfg.world)
    # the command's own choices: the shipped tracker and planner bundles, and files in fly_out/
    # (the library writes none)
    from artifacts import shipped

    assert cfg.tracker == str(shipped("tracker.ef16")) and cfg.out_dir == "fly_out"
    assert cfg.planner == str(shipped("planner.ef16"))
    diffs = _differences(cfg, want, skip=("tracker", "planner", "out_dir"))
    assert not diffs, diffs


def test_export_formats_default_is_every_format():
    from export.pipeline import FORMATS, parse_formats

    default = next(p.default for p in _command(("export",)).params if p.name == "formats")
    assert parse_formats(default) == tuple(FORMATS) == _defaults(_load("export.pipeline:export_checkpoint"))["formats"]
