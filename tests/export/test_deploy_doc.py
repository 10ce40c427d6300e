"""docs/deploy-your-own-model.md works as written: its python blocks and its `edgeflight`
commands run in order in an empty folder, each succeeding."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[2] / "docs" / "deploy-your-own-model.md"


def _steps(text: str) -> list:
    steps = []
    for lang, body in re.findall(r"```(python|bash)\n(.*?)```", text, flags=re.S):
        if lang == "python":
            steps.append(("python", body))
        else:
            steps += [("cmd", line.strip()) for line in body.splitlines() if line.strip().startswith("edgeflight ")]
    return steps


def test_doc_lists_the_whole_path():
    kinds = [s for k, s in _steps(DOC.read_text()) if k == "cmd"]
    assert any(s.startswith("edgeflight export net.onnx") for s in kinds)
    assert any("--engine rtl" in s for s in kinds) and any(s.startswith("edgeflight rtl verify") for s in kinds)


@pytest.mark.slow
def test_every_command_of_the_doc_runs(tmp_path):
    exe = Path(sys.executable).with_name("edgeflight")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for i, (kind, body) in enumerate(_steps(DOC.read_text())):
        if kind == "python":
            script = tmp_path / ("make_model.py" if i == 0 else f"step{i}.py")
            script.write_text(body)
            proc = subprocess.run([sys.executable, script.name], cwd=tmp_path, capture_output=True, text=True,
                                  timeout=600, env=env)
        else:
            args = shlex.split(body)
            proc = subprocess.run([str(exe), *args[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=900,
                                  env=env)
        assert proc.returncode == 0, f"{body[:80]!r}: {proc.stderr[-2000:]}"
        if kind == "cmd" and args[1:3] == ["rtl", "verify"]:
            assert re.search(r"\b0 mismatches\b", proc.stdout + proc.stderr), proc.stdout + proc.stderr
