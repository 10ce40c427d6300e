"""Shared CLI plumbing: JSON on stdout, human output and progress bars on stderr, and the
exit-status rule (DESIGN.md contracts).

Owns the exit-status rule of every command: bad input (`uav.errors.InputError`, raised by
input checks only) ends in one line `error: ...` on stderr and exit status 2 (`user_errors`,
`fail`); a user's file that is missing, a folder or unreadable is bad input (`input_file`), and
so is a path the command cannot write or read (an OSError naming a file: a folder where a file
is wanted, a file where a folder is wanted, a read-only folder, a name too long) and a file
that ends early (EOFError: bad input, not Ctrl-C); anything else (a tool that failed, a bug)
is not caught here: its cause is printed and the exit status is 1 (`edgeflight_cli.main.main`).
Must not: import a stage (torch, train, export, hdl, firmware_sim) or turn any other error
into exit status 2.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from uav.errors import InputError
from uav.plain import to_plain

__all__ = ["InputError", "emit_json", "fail", "input_file", "progress", "stderr", "user_errors"]

stderr = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])


def emit_json(obj: dict) -> None:
    """Print exactly one JSON object on stdout."""
    sys.stdout.write(json.dumps(to_plain(obj), sort_keys=False) + "\n")
    sys.stdout.flush()


def fail(message: str) -> NoReturn:
    """One line on stderr, exit status 2 (bad input)."""
    first = str(message).strip().splitlines()[0] if str(message).strip() else "invalid input"
    stderr.print(f"[bold red]error:[/] {first}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def path_error_message(exc: OSError) -> str | None:
    """One line for an OSError about a user's path (it names a file), or None for another OSError
    (a socket, a tool): those are not bad input."""
    if exc.filename is None or isinstance(exc, (ConnectionError, TimeoutError, BlockingIOError)):
        return None
    target = f"{exc.filename}" + (f" -> {exc.filename2}" if exc.filename2 is not None else "")
    reason = exc.strerror or type(exc).__name__
    if isinstance(exc, NotADirectoryError):
        reason = "a part of the path is a file, not a folder"
    elif isinstance(exc, IsADirectoryError):
        reason = "it is a folder, not a file"
    return f"{target}: {reason}"


def user_errors(func: F) -> F:
    """Wrap a command: the `InputError` it raises becomes `fail` (one line, exit 2), as do an
    OSError about a user's path and an EOFError (a file that ends early); every other exception
    passes through (a tool failure or a bug is never shown as bad input)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except InputError as exc:
            fail(str(exc) or type(exc).__name__)
        except EOFError as exc:  # click would report it as an abort (Ctrl-C, exit 130)
            fail(f"unexpected end of input{': ' + str(exc) if str(exc) else ''}")
        except OSError as exc:
            message = path_error_message(exc)
            if message is None:
                raise
            fail(message)

    wrapper.user_errors = True  # type: ignore[attr-defined]  # tests check every command has it
    return wrapper  # type: ignore[return-value]


def input_file(path: str | Path, what: str = "file") -> Path:
    """The user's input file `path`, opened once to check it: InputError (one line) when it is
    missing, a folder or unreadable, so the stage that reads it never meets those as OSError."""
    p = Path(path)
    try:
        with open(p, "rb"):
            pass
    except FileNotFoundError:
        raise InputError(f"{what} {p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{what} {p} is a folder, not a file") from None
    except NotADirectoryError:
        raise InputError(f"{what} {p}: a part of the path is not a folder") from None
    except PermissionError:
        raise InputError(f"{what} {p}: permission denied") from None
    return p


def progress(transient: bool = True) -> Progress:
    """A rich progress bar on stderr (stdout stays clean for --json)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=stderr,
        transient=transient,
    )
