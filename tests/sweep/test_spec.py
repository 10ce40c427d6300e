"""The sweep spec: expansion into trials, the command line each trial runs, and bad specs as
one-line errors (exit 2 from the CLI). No Ray here."""

import subprocess
import sys

import pytest
import typer.main

from edgeflight_cli.main import app
from edgeflight_cli.sweep.spec import load_spec, parse_spec
from uav.errors import InputError

ROOT = typer.main.get_command(app)
ISSUE_SPEC = {"command": "eval planner", "args": {"scenarios": 50, "tier": "thesis"},
              "grid": {"planner": ["astar", "heading"]}, "seeds": [1, 2, 3], "out": "sweep_out"}


def test_the_documented_shape_expands_to_settings_times_seeds():
    spec = parse_spec(ISSUE_SPEC, ROOT)
    assert [(t.settings["planner"], t.seed) for t in spec.trials] == [
        ("astar", 1), ("astar", 2), ("astar", 3), ("heading", 1), ("heading", 2), ("heading", 3)]
    assert spec.trials[0].argv == ("eval", "planner", "--scenarios", "50", "--tier", "thesis", "--planner", "astar",
                                   "--seed", "1", "--json")
    assert len({t.trial_id for t in spec.trials}) == 6
    assert str(spec.out) == "sweep_out"


def test_booleans_become_flag_or_no_flag():
    spec = parse_spec({"command": "train planner", "grid": {"reinit": [True, False]}, "args": {"preset": "default"}},
                      ROOT)
    assert spec.trials[0].argv[2:] == ("--preset", "default", "--reinit", "--json")
    assert spec.trials[1].argv[2:] == ("--preset", "default", "--no-reinit", "--json")
    assert spec.seeds == [None]  # no seeds: one trial per setting, no --seed


def test_seed_placeholder_gives_each_seed_its_own_string_setting():
    spec = parse_spec({"command": "train planner", "args": {"preset": "wave_dist", "out": "runs/s{seed}"},
                       "seeds": [3, 4]}, ROOT)
    assert [t.argv[2:] for t in spec.trials] == [
        ("--preset", "wave_dist", "--out", "runs/s3", "--seed", "3", "--json"),
        ("--preset", "wave_dist", "--out", "runs/s4", "--seed", "4", "--json")]
    assert spec.trials[0].trial_id != spec.trials[1].trial_id


def test_trials_list_instead_of_a_grid_and_dashed_names():
    spec = parse_spec({"command": ["eval", "planner"], "trials": [{"planner": "astar"}, {"planner": "maze",
                                                                                      "w-max": 30}]}, ROOT)
    assert [t.settings for t in spec.trials] == [{"planner": "astar"}, {"planner": "maze", "w_max": 30}]
    assert spec.trials[1].argv[-3:] == ("--w-max", "30", "--json")


@pytest.mark.parametrize("change, message", [
    ({"command": "eval nothing"}, "unknown command 'eval nothing'"),
    ({"command": "eval"}, "is a group"),
    ({"command": "sweep"}, "not 'sweep' itself"),
    ({"args": {}, "grid": {"scenarios": ["many"]}}, "Invalid value for '--scenarios'"),
    ({"grid": {"w_max": [0]}}, "'--w-max'"),
    ({"grid": {"planner": []}}, "non-empty list"),
    ({"grid": {"planer": ["astar"]}}, "has no option 'planer'"),
    ({"args": {"seed": 3}}, "set by the sweep itself"),
    ({"seeds": [1, "two"]}, "list of integers"),
    ({"seeds": [1, 1]}, "a seed twice"),
    ({"max_retries": -1}, "max_retries"),
    ({"colour": "red"}, "unknown key 'colour'"),
])
def test_bad_specs_are_one_line_input_errors(change, message):
    with pytest.raises(InputError, match=message) as err:
        parse_spec({**ISSUE_SPEC, **change}, ROOT)
    assert "\n" not in str(err.value)


def test_yaml_errors_and_missing_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_spec(tmp_path / "none.yaml", ROOT)
    bad = tmp_path / "bad.yaml"
    bad.write_text("command: [eval\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_spec(bad, ROOT)


def test_cli_bad_spec_exits_2_with_one_line(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text("command: eval planner\ngrid: {scenarios: [ten]}\nseeds: [1]\n")
    proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "sweep", str(spec), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "--scenarios" in lines[0]
