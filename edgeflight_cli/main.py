"""`edgeflight`: the command line of the toolkit.

Owns: the typer app, the shared command groups (`train`, `eval`, `prune`, `rtl`), finding the
command modules of the stages, and the console entry point's exit statuses (0 done, 1 a tool
failure or a bug with its traceback, 2 bad input or a usage error in one line, 130 interrupted).
Must not: import a stage or torch (each command imports its stage lazily), or know a stage's options.
"""

from __future__ import annotations

import importlib
import platform
import sys
import traceback

import typer

try:  # typer >= 0.22 vendors click; its exceptions live there
    from typer._click import exceptions as click_exceptions
except ImportError:  # pragma: no cover - older typer on a plain click
    from click import exceptions as click_exceptions

from edgeflight_cli.common import emit_json, stderr, user_errors

app = typer.Typer(
    name="edgeflight",
    help="Neural UAV controllers from training to an int16 FPGA MAC array and a MAVLink flight.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def root(
    limit: list[str] = typer.Option(None, "--limit", metavar="NAME=N",
                                    help="Raise a resource limit for this run (repeatable; names and defaults "
                                         "in docs/limits.md), e.g. --limit world_size=128."),
    allow_no_digest: bool = typer.Option(False, "--allow-no-digest",
                                         help="Load checkpoints written without a digest (a warning line each) "
                                              "instead of refusing them."),
) -> None:
    """Neural UAV controllers from training to an int16 FPGA MAC array and a MAVLink flight."""
    from uav import integrity, limits

    limits.reset()
    for item in limit or []:
        limits.override(item)
    integrity.allow_missing_digest(allow_no_digest)


app.callback()(user_errors(root))


def version(json_out: bool = typer.Option(False, "--json", help="Print one JSON object.")) -> None:
    """Print the edgeflight version and the versions of the libraries it stands on."""
    from importlib import metadata

    info = {"edgeflight": metadata.version("edgeflight"), "python": platform.python_version()}
    for dist in ("numpy", "scipy", "torch", "amaranth", "pymavlink", "onnx"):
        try:
            info[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            info[dist] = None
    if json_out:
        emit_json(info)
    else:
        typer.echo(f"edgeflight {info['edgeflight']}")
        stderr.print(", ".join(f"{k} {v}" for k, v in info.items() if k != "edgeflight" and v))


app.command("version")(user_errors(version))


class Groups(dict):
    """Command groups shared by several stages (`train planner`, `train tracker`, `eval ...`).

    A group is created on first use and appears in the CLI only if some stage registered a
    command in it, so there are no empty placeholders.
    """

    HELP = {
        "train": "Train the networks (planner DQN, tracker actor-critic).",
        "eval": "Evaluate planners and trackers on seeded scenarios (--json for metrics).",
        "prune": "Early-phase ADMM structured pruning of trained networks.",
        "rtl": "Build, simulate and synthesize the Amaranth MAC array for a bundle.",
    }

    def __missing__(self, name: str) -> typer.Typer:
        group = typer.Typer(help=self.HELP.get(name), no_args_is_help=True, pretty_exceptions_enable=False)
        self[name] = group
        return group


# Each stage's command module registers itself; a module that is absent has no commands yet.
STAGE_MODULES = ("uav_cmds", "planner_train_cmds", "planner_cmds", "tracker_cmds", "export_cmds", "rtl_cmds",
                 "flight_cmds", "fly_cmds", "prune_cmds", "predict_cmds", "sweep_cmds", "demo")
_groups = Groups()
for _name in STAGE_MODULES:
    try:
        _module = importlib.import_module(f"edgeflight_cli.{_name}")
    except ModuleNotFoundError as _exc:
        if _exc.name != f"edgeflight_cli.{_name}":
            raise  # a real missing dependency inside an existing module must not be hidden
        continue
    _module.register(app, _groups)
for _name, _group in _groups.items():
    app.add_typer(_group, name=_name)


def run(args: list[str] | None = None) -> int:
    """The whole command line on `args` (default sys.argv[1:]) -> exit status: usage errors
    become one line on stderr and exit status 2 (as the commands' InputError does,
    `common.user_errors`); anything else that escapes a command (a tool that failed, a bug)
    prints its cause, the traceback, and gives exit status 1; Ctrl-C gives 130."""
    try:
        code = app(args=args, prog_name="edgeflight", standalone_mode=False)
    except click_exceptions.NoArgsIsHelpError as exc:
        exc.show()  # the help text, as a bare `edgeflight` should print
        return exc.exit_code
    except click_exceptions.UsageError as exc:
        hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
        _error_line(f"{exc.format_message()}{hint}")
        return 2
    except (typer.Abort, KeyboardInterrupt):
        return 130
    except click_exceptions.ClickException as exc:
        _error_line(exc.format_message())
        return exc.exit_code
    except Exception:  # not bad input: never shown as `error:` / exit 2
        traceback.print_exc()
        return 1
    return code if isinstance(code, int) else 0


def _error_line(message: str) -> None:
    text = " ".join(str(message).split()) or "invalid usage"  # click's messages may wrap
    stderr.print(f"[bold red]error:[/] {text}", highlight=False, soft_wrap=True)


def main() -> None:
    """Console entry point (`run` on the process's arguments)."""
    sys.exit(run())


if __name__ == "__main__":
    main()
