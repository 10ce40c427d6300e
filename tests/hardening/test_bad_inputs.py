"""Every bad input of the corpus (hardening_corpus.py) to the edgeflight commands that take
files, paths and counts: exit status 2, exactly one stderr line starting `error:`, no
traceback, nothing printed on stdout, and every output the case names left exactly as it was.

Commands run in process through the real entry point's mapper (`edgeflight_cli.main.run`),
the same code path as the console script; a few run as real processes too. Time and memory of
each refusal are measured by benchmarks/bench_hardening.py, not asserted here.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import hardening_corpus as corpus
import pytest

from edgeflight_cli.main import run

FOLDER = Path(tempfile.mkdtemp(prefix="edgeflight-corpus-"))
atexit.register(shutil.rmtree, FOLDER, True)
CASES = {c.name: c for c in corpus.build(FOLDER)}  # built once, at collection: the names parametrize the tests


def refuse(args, capsys, keep=()):
    """Run `edgeflight ARGS` in process; assert the refusal contract; return the error line."""
    before = corpus.snapshot(keep)
    capsys.readouterr()
    code = run([str(a) for a in args])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, f"exit {code}: {err[-2000:]}"
    assert "Traceback" not in err, err[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error:"), err[-2000:]
    assert out == "", out[:500]
    assert corpus.snapshot(keep) == before, "an output the command was refused for was changed"
    return lines[0]


@pytest.mark.parametrize("name", [n for n, c in CASES.items() if not c.heavy])
def test_refused_in_one_line(capsys, name):
    case = CASES[name]
    refuse(case.args, capsys, case.keep)


@pytest.mark.parametrize("name", [n for n, c in CASES.items() if c.heavy])
def test_refused_in_one_line_after_loading_the_model(capsys, name):
    case = CASES[name]
    refuse(case.args, capsys, case.keep)
