"""The sweep spec: a YAML file naming an edgeflight command, fixed settings, a grid (or a list)
of varied settings and seeds; each (setting, seed) pair is one trial.

Owns: reading and checking the spec (every problem is one-line `InputError`), expanding it
into trials, and turning a trial's settings into the command's own command line
(`{scenarios: 50}` -> `--scenarios 50`, booleans as `--flag` / `--no-flag`, the seed as
`--seed`). Values are checked by the command's own option parser (types, ranges), so a
sweep fails before it starts rather than in every trial.
Must not: run anything (runner does) or know any command's options by name.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from uav.errors import InputError

try:  # typer >= 0.22 vendors click; its exceptions live there (as in edgeflight_cli.main)
    from typer._click import exceptions as click_exceptions
except ImportError:  # pragma: no cover - older typer on a plain click
    from click import exceptions as click_exceptions

__all__ = ["SweepSpec", "Trial", "load_spec", "parse_spec"]

KEYS = {"command", "args", "grid", "trials", "seeds", "out", "num_cpus", "max_retries", "timeout_s", "metric"}
RESERVED = {"json", "json_out", "seed"}  # set by the sweep itself
SCALARS = (str, int, float, bool)


@dataclass(frozen=True)
class Trial:
    """One run of the command: its settings (fixed args + this trial's grid values), seed, argv."""

    settings: dict
    seed: int | None
    argv: tuple[str, ...]

    @property
    def varied_key(self) -> str:
        """The settings as one stable string (the summary groups trials by it)."""
        return json.dumps(self.settings, sort_keys=True)

    @property
    def trial_id(self) -> str:
        """A folder name: readable settings and seed plus a hash of the whole command line, so a
        changed spec never reuses another trial's result."""
        parts = [f"{k}-{v}" for k, v in sorted(self.settings.items())]
        if self.seed is not None:
            parts.append(f"seed-{self.seed}")
        slug = re.sub(r"[^A-Za-z0-9._-]+", "_", "_".join(parts) or "trial")[:80]
        digest = hashlib.sha1(json.dumps(self.argv).encode()).hexdigest()[:8]
        return f"{slug}-{digest}"


@dataclass
class SweepSpec:
    """A parsed, checked spec (see docs/sweep.md for the file format)."""

    command: tuple[str, ...]
    args: dict
    variants: list[dict]  # one dict of varied settings per setting (grid product or `trials` list)
    seeds: list[int | None]
    out: Path
    num_cpus: float = 1.0
    max_retries: int = 3
    timeout_s: float | None = None
    metric: str | None = None
    trials: list[Trial] = field(default_factory=list)

    @property
    def command_name(self) -> str:
        return " ".join(self.command)


def load_spec(path: str | Path, root_command, out: str | Path | None = None) -> SweepSpec:
    """Read and check the YAML spec at `path` against the CLI tree `root_command` (a click group)."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"sweep spec {p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"sweep spec {p} is a folder, not a file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"sweep spec {p}: cannot read it ({exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"sweep spec {p} is not valid YAML: {' '.join(str(exc).split())}") from None
    return parse_spec(data, root_command, out=out, where=str(p))


def _find_command(root, words: list[str]):
    cmd, path = root, []
    for w in words:
        sub = cmd.commands if hasattr(cmd, "commands") else None
        if sub is None or w not in sub:
            here = " ".join(path) or "edgeflight"
            choices = ", ".join(sorted(sub)) if sub else "none (it takes no subcommand)"
            raise InputError(f"unknown command {' '.join(words)!r}: {here} has no {w!r}; choose one of {choices}")
        cmd, path = sub[w], path + [w]
    if hasattr(cmd, "commands"):
        raise InputError(f"command {' '.join(words)!r} is a group; name one of its commands: "
                         f"{', '.join(sorted(cmd.commands))}")
    return cmd


def _options(cmd) -> dict:
    """Option name (python name and the long flag without dashes) -> the option."""
    table = {}
    for param in cmd.params:
        if not getattr(param, "opts", None) or not param.opts[0].startswith("-"):
            continue
        table[param.name] = param
        for opt in param.opts:
            table[opt.lstrip("-").replace("-", "_")] = param
    return table


def _flag_args(param, name: str, value) -> list[str]:
    if param.is_flag:
        if not isinstance(value, bool):
            raise InputError(f"setting {name!r} is a flag: give true or false, not {value!r}")
        if value:
            return [param.opts[0]]
        if param.secondary_opts:
            return [param.secondary_opts[0]]
        return []  # a flag without --no- form is off by default
    if not isinstance(value, SCALARS) or value is None:
        raise InputError(f"setting {name!r} must be a number, a string or a boolean, not {value!r}")
    return [param.opts[0], str(value).lower() if isinstance(value, bool) else str(value)]


def _with_seed(value, seed: int | None):
    """A string setting's `{seed}` replaced by the trial's seed (one run folder per seed)."""
    if isinstance(value, str) and seed is not None:
        return value.replace("{seed}", str(seed))
    return value


def _argv(cmd, options: dict, settings: dict, seed: int | None) -> list[str]:
    argv = []
    for name, value in settings.items():
        argv += _flag_args(options[name], name, _with_seed(value, seed))
    if seed is not None:
        argv += ["--seed", str(seed)]
    try:  # the command's own parser checks types and ranges; nothing runs
        cmd.make_context(cmd.name or "command", list(argv) + ["--json"], resilient_parsing=False)
    except click_exceptions.ClickException as exc:
        shown = ", ".join(f"{k}={v}" for k, v in settings.items())
        raise InputError(f"settings ({shown}): {exc.format_message()}") from None
    return argv + ["--json"]


def _check_name(options: dict, name, command: str) -> str:
    if not isinstance(name, str):
        raise InputError(f"setting names must be strings, got {name!r}")
    key = name.replace("-", "_")
    if key in RESERVED:
        raise InputError(f"setting {name!r} is set by the sweep itself (seeds: list, --json: always)")
    if key not in options:
        known = ", ".join(sorted(p.opts[0] for p in set(options.values()) if p.name not in RESERVED))
        raise InputError(f"{command} has no option {name!r}; it has {known}")
    return options[key].name


def _mapping(data: dict, key: str) -> dict:
    value = data.get(key) or {}
    if not isinstance(value, dict):
        raise InputError(f"{key!r} must be a mapping of option: value, got {type(value).__name__}")
    return value


def parse_spec(data, root_command, out: str | Path | None = None, where: str = "sweep spec") -> SweepSpec:
    """Check a spec's plain data (what YAML gave) and expand it into trials."""
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping with at least 'command', got {type(data).__name__}")
    unknown = sorted(set(map(str, data)) - KEYS)
    if unknown:
        raise InputError(f"{where}: unknown key {unknown[0]!r}; the keys are {', '.join(sorted(KEYS))}")
    words = data.get("command")
    if isinstance(words, str):
        words = words.split()
    if not words or not all(isinstance(w, str) for w in words):
        raise InputError(f"{where}: 'command' must name an edgeflight command, e.g. 'eval planner'")
    if words[0] == "sweep":
        raise InputError(f"{where}: a sweep runs other commands, not 'sweep' itself")
    cmd = _find_command(root_command, list(words))
    command = " ".join(words)
    options = _options(cmd)
    if "json_out" not in {p.name for p in options.values()}:
        raise InputError(f"{command} has no --json output; a sweep needs its JSON result")

    args = {_check_name(options, k, command): v for k, v in _mapping(data, "args").items()}
    grid = _mapping(data, "grid")
    axes = []
    for name, values in grid.items():
        key = _check_name(options, name, command)
        if not isinstance(values, list) or not values:
            raise InputError(f"grid {name!r} must be a non-empty list of values, got {values!r}")
        if key in args:
            raise InputError(f"setting {name!r} is both in 'args' and in 'grid'")
        axes.append([(key, v) for v in values])
    variants = [dict(combo) for combo in itertools.product(*axes)] if axes else [{}]
    listed = data.get("trials")
    if listed is not None:
        if not isinstance(listed, list) or not listed or not all(isinstance(t, dict) for t in listed):
            raise InputError("'trials' must be a non-empty list of mappings of option: value")
        variants = [{**v, **{_check_name(options, k, command): x for k, x in t.items()}}
                    for t in listed for v in variants]

    seeds = data.get("seeds")
    if seeds is None:
        seeds = [None]
    else:
        if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool)
                                                                for s in seeds):
            raise InputError(f"'seeds' must be a non-empty list of integers, got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise InputError(f"'seeds' lists a seed twice: {seeds}")
        if "seed" not in {p.name for p in options.values()}:
            raise InputError(f"{command} has no --seed option; leave 'seeds' out")

    out_dir = out if out is not None else data.get("out", "sweep_out")
    if not isinstance(out_dir, (str, Path)) or not str(out_dir).strip():
        raise InputError(f"'out' must be a folder name, got {out_dir!r}")
    num_cpus = data.get("num_cpus", 1)
    if isinstance(num_cpus, bool) or not isinstance(num_cpus, (int, float)) or not num_cpus > 0:
        raise InputError(f"'num_cpus' (CPUs per trial) must be a positive number, got {num_cpus!r}")
    retries = data.get("max_retries", 3)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise InputError(f"'max_retries' must be an integer >= 0, got {retries!r}")
    timeout = data.get("timeout_s")
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or timeout <= 0):
        raise InputError(f"'timeout_s' must be a positive number of seconds, got {timeout!r}")
    metric = data.get("metric")
    if metric is not None and not isinstance(metric, str):
        raise InputError(f"'metric' must name a result key, got {metric!r}")

    spec = SweepSpec(command=tuple(words), args=args, variants=variants, seeds=list(seeds), out=Path(out_dir),
                     num_cpus=float(num_cpus), max_retries=retries,
                     timeout_s=float(timeout) if timeout is not None else None, metric=metric)
    seen = set()
    for variant in variants:
        settings = {**args, **variant}
        for seed in spec.seeds:
            trial = Trial(settings=settings, seed=seed, argv=tuple(list(words) + _argv(cmd, options, settings, seed)))
            if trial.trial_id in seen:
                raise InputError(f"two trials have the same settings and seed: {trial.trial_id}")
            seen.add(trial.trial_id)
            spec.trials.append(trial)
    return spec
