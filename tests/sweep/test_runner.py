"""Trial files without Ray: atomic writes, what counts as a finished trial, one trial run."""

import json
import os

import pytest

from edgeflight_cli.sweep.runner import execute_trial, load_finished, write_json_atomic


def test_atomic_write_replaces_whole_files_and_leaves_no_temp(tmp_path):
    path = tmp_path / "r" / "result.json"
    write_json_atomic(path, {"a": 1})
    write_json_atomic(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 2}
    assert os.listdir(path.parent) == ["result.json"]

    class Unserializable:
        pass

    with pytest.raises(TypeError):
        write_json_atomic(path, {"a": Unserializable()})
    assert json.loads(path.read_text()) == {"a": 2}  # the old file is intact
    assert os.listdir(path.parent) == ["result.json"]


def test_only_a_valid_ok_result_of_the_same_command_is_finished(tmp_path):
    rec = {"trial": "t", "argv": ["eval", "planner", "--json"]}
    assert load_finished(tmp_path, rec) is None  # no file
    (tmp_path / "result.json").write_text('{"status": "ok", "result": {"x"')  # a half file
    assert load_finished(tmp_path, rec) is None
    write_json_atomic(tmp_path / "result.json", {**rec, "status": "failed", "result": None})
    assert load_finished(tmp_path, rec) is None  # failed trials run again
    write_json_atomic(tmp_path / "result.json", {**rec, "argv": ["other"], "status": "ok", "result": {}})
    assert load_finished(tmp_path, rec) is None  # another command line
    write_json_atomic(tmp_path / "result.json", {**rec, "status": "ok", "result": {"x": 1}})
    assert load_finished(tmp_path, rec)["result"] == {"x": 1}


def test_a_trial_that_fails_records_the_commands_error_line(tmp_path):
    rec = {"trial": "t", "argv": ["eval", "planner", "--planner", "nonexistent", "--scenarios", "2", "--json"]}
    out = execute_trial(rec, str(tmp_path / "t"), str(tmp_path), 1, 300)
    assert out["status"] == "failed" and out["returncode"] == 2
    assert out["error"].startswith("exit status 2: error:") and "nonexistent" in out["error"]
    saved = json.loads((tmp_path / "t" / "result.json").read_text())
    assert saved["error"] == out["error"]
    assert (tmp_path / "t" / "log.txt").read_text().strip()  # the command's stderr is kept
    assert (tmp_path / "t" / "command.txt").read_text().startswith("edgeflight eval planner")
