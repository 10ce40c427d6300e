"""The pieces of the bad-input contract one at a time: the bundle reader under random valid-CRC
header mutations (hypothesis), the limits and their override, the digest rule, atomic writes,
the error mapper (numpy warnings, progress bars, EOF, usage errors), and the findings of the
hardening review as real processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import hardening_corpus as corpus
import numpy as np
import pytest
import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edgeflight_cli.common import atomic_write, count_option, output_dir, output_path, progress, stderr, user_errors
from edgeflight_cli.main import run
from export.bundle import decode, read_bundle, seal
from uav import limits
from uav.errors import InputError

GOOD = corpus.TRACKER_BUNDLE.read_bytes()
HEADER, PAYLOAD = corpus.split_bundle(GOOD)

# JSON values a hostile header may hold where the reader expects something else
HOSTILE = st.one_of(st.none(), st.booleans(), st.integers(-(1 << 70), 1 << 70),
                    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=8),
                    st.lists(st.integers(-5, 1 << 31), max_size=6),
                    st.dictionaries(st.text(max_size=4), st.integers(), max_size=3),
                    st.just([[["deep"]]]), st.just([1 << 30] * 4))


def _paths(obj, prefix=()):
    """Every (path, value) in the header (dict keys and list indices)."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:4]):
            yield from _paths(v, prefix + (i,))


PATHS = [p for p in _paths(HEADER) if p and p[0] not in ("meta", "payload_offset")]


def _set(obj, path, value):
    obj = json.loads(json.dumps(obj))
    cur = obj
    for k in path[:-1]:
        cur = cur[k]
    cur[path[-1]] = value
    return obj


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(PATHS), HOSTILE)
def test_any_header_field_set_to_anything_is_read_or_refused_in_one_line(path, value):
    """Valid checksums, one header field replaced by a hostile value: the reader either accepts
    it (a harmless field) or raises InputError with one line, never another exception."""
    data = seal(_set(HEADER, path, value), PAYLOAD)
    try:
        decode(data)
    except InputError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(0, len(GOOD) - 1), st.integers(0, 7))
def test_any_single_bit_flip_is_refused(at, bit):
    data = bytearray(GOOD)
    data[at] ^= 1 << bit
    with pytest.raises(InputError):
        decode(bytes(data))


@given(st.integers(0, len(GOOD) - 1))
@settings(max_examples=100, deadline=None, derandomize=True)
def test_any_truncation_is_refused(n):
    with pytest.raises(InputError):
        decode(GOOD[:n])


def test_the_shipped_bundles_are_within_the_limits():
    for name in ("planner.ef16", "tracker.ef16", "tracker_rates.ef16"):
        read_bundle(corpus.ARTIFACTS / name)


def test_a_limit_is_raised_by_the_flag_and_the_environment(tmp_path, monkeypatch, capsys):
    big = tmp_path / "big.ef16"
    big.write_bytes(corpus.mutated(lambda h: h["values"][h["layers"][0]["output"]].update(shape=[1 << 23])))
    with pytest.raises(InputError, match="limit value_elements"):
        read_bundle(big)
    limits.override("value_elements=16777216")
    try:
        with pytest.raises(InputError) as exc:  # past the limit, the next check names the real defect
            read_bundle(big)
        assert "value_elements" not in str(exc.value)
    finally:
        limits.reset()
    monkeypatch.setenv(limits.ENV, "world_size=8")
    assert limits.limit("world_size") == 8
    assert run(["world", "--size", "9", "--scenarios", "1"]) == 2
    assert "world_size = 8" in capsys.readouterr().err
    assert run(["--limit", "world_size=9", "world", "--size", "9", "--scenarios", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["size"] == 9


def test_count_option_refuses_above_its_limit_before_the_command_runs():
    app, ran = typer.Typer(), []

    def cmd(n: int = count_option(5, "--n", limit="scenarios", help="Count.")) -> None:
        ran.append(n)

    app.command("cmd")(user_errors(cmd))
    app.command("other")(lambda: None)
    from typer.testing import CliRunner

    assert CliRunner().invoke(app, ["cmd", "--n", str(limits.limit("scenarios"))]).exit_code == 0
    res = CliRunner().invoke(app, ["cmd", "--n", str(limits.limit("scenarios") + 1)])
    assert res.exit_code == 2 and "limit scenarios" in res.output and ran == [limits.limit("scenarios")]


def test_checkpoint_without_digest_is_refused_unless_allowed(tmp_path, capsys, monkeypatch):
    pytest.importorskip("torch")
    from export.checkpoint import load_checkpoint_file

    p = corpus.no_digest_checkpoint(tmp_path)
    with pytest.raises(InputError, match="no digest"):
        load_checkpoint_file(p)
    monkeypatch.setenv("EDGEFLIGHT_ALLOW_NO_DIGEST", "1")
    load_checkpoint_file(p)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning:")


def test_atomic_write_leaves_the_old_file_when_the_writer_fails(tmp_path):
    target = tmp_path / "x.npz"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_write(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("writer failed")
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["x.npz"]
    with atomic_write(target) as tmp:
        np.savez(tmp, a=np.arange(3))  # np.savez keeps a name that ends in .npz
    assert np.load(target)["a"].tolist() == [0, 1, 2] and os.listdir(tmp_path) == ["x.npz"]


@pytest.mark.parametrize("make,check", [
    (lambda d: (d / "f").write_text("x") and d / "f" / "o.npz", output_path),
    (lambda d: d / ("n" * 300 + ".npz"), output_path),
    (lambda d: d, output_path),
    (lambda d: (d / "f").write_text("x") and d / "f", output_dir),
    (lambda d: (d / "f").write_text("x") and d / "f" / "sub", output_dir),
])
def test_output_checks_refuse_before_writing(tmp_path, make, check):
    with pytest.raises(InputError):
        check(make(tmp_path))


def test_a_read_only_folder_is_refused(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(InputError, match="not writable"):
            output_path(ro / "x.npz")
    finally:
        ro.chmod(0o700)


def _cli(body):
    app = typer.Typer()
    app.command("cmd")(user_errors(body))
    app.command("other")(lambda: None)
    return app


def test_numpy_warnings_before_an_error_are_not_printed(capsys):
    def body() -> None:
        np.log(np.array([-1.0]))  # RuntimeWarning: invalid value
        raise InputError("input has a negative value")

    with pytest.raises(typer.Exit):
        user_errors(body)()
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: input has a negative value"]


def test_numpy_warnings_of_a_command_that_succeeds_are_one_line_each(capsys):
    def body() -> None:
        for _ in range(3):
            np.log(np.array([-1.0]))

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        user_errors(body)()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning:") and "invalid value" in err[0]


def test_a_progress_bar_is_cleared_before_the_error_line(capsys):
    def body() -> None:
        bar = progress(transient=False)
        bar.start()
        bar.add_task("work", total=10, completed=3)
        raise InputError("bad row 3")

    with pytest.raises(typer.Exit):
        user_errors(body)()
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: bad row 3"] and not stderr._live_stack  # stopped and erased, not left running


def test_a_kept_progress_bar_is_erased_when_its_block_fails(capsys):
    def body() -> None:
        with progress(transient=False) as bar:
            bar.add_task("work", total=10, completed=3)
            raise InputError("bad row 3")

    with pytest.raises(typer.Exit):
        user_errors(body)()
    assert capsys.readouterr().err.strip().splitlines() == ["error: bad row 3"]
    with progress(transient=False) as bar:  # the same bar, finishing: it stays on screen
        bar.add_task("work", total=10, completed=10)
    assert "work" in capsys.readouterr().err


def test_end_of_file_is_exit_2_not_130(capsys):
    def body() -> None:
        raise EOFError("the inputs file is empty")

    with pytest.raises(typer.Exit) as exc:
        user_errors(body)()
    assert exc.value.exit_code == 2


def test_a_usage_error_is_one_line(capsys):
    assert run(["world", "--size", "abc"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--size" in err[0]


def _edgeflight(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


def _one_line_exit_2(proc):
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in proc.stderr, proc.stderr[-2000:]


def test_finding_world_plot_format_leaves_out_untouched_real_process(tmp_path):
    good = tmp_path / "good.npz"
    np.savez(good, marker=np.arange(3))
    before = good.read_bytes()
    _one_line_exit_2(_edgeflight("world", "--scenarios", "2", "--out", good, "--plot", tmp_path / "bad.xyz"))
    assert good.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["good.npz"]


def test_finding_absurd_valid_crc_bundle_real_process(tmp_path):
    p = tmp_path / "huge.ef16"
    p.write_bytes(corpus.mutated(corpus.BUNDLE_MUTATIONS["bundle_512cubed_input"][0]))
    _one_line_exit_2(_edgeflight("inspect", p))


def test_finding_deep_nesting_real_process(tmp_path):
    p = tmp_path / "deep.ef16"
    p.write_bytes(corpus.deep_bundle(100_000))
    _one_line_exit_2(_edgeflight("inspect", p))


def test_usage_error_real_process():
    _one_line_exit_2(_edgeflight("world", "--bogus"))


def test_text_and_copy_writers_replace_whole_files_and_leave_no_temporary(tmp_path):
    from uav.files import copy_file, write_text

    target = tmp_path / "m.h"
    target.write_text("old")
    assert write_text(target, "new\n") == target and target.read_text() == "new\n"
    src = tmp_path / "src.c"
    src.write_text("int x;\n")
    copy_file(src, tmp_path / "dst.c")
    assert (tmp_path / "dst.c").read_text() == "int x;\n"
    assert sorted(os.listdir(tmp_path)) == ["dst.c", "m.h", "src.c"]


@pytest.mark.parametrize("args,named", [
    (["--scenarios", "100000000000"], "limit scenarios"),
    (["--scenarios", "100000"], "limit world_cells"),
    (["--w-max", "100000000000"], "limit decisions"),
])
def test_eval_planner_counts_are_bounded_before_any_world_is_drawn(capsys, args, named):
    assert run(["eval", "planner", "--planner", "astar", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and named in err[0]
