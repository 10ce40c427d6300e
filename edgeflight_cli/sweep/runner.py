"""Running a sweep's trials as Ray tasks: one subprocess per trial, resume, retries, progress.

Owns: the trial task (the command as `python -m edgeflight_cli.main <command> ... --json` in a
subprocess, with its own folder, log and atomically written result), starting or joining Ray,
skipping finished trials, and the live progress bar.
Must not: parse specs (spec) or compute statistics (stats).

Choices (and why)
- A subprocess per trial, not the command called in the Ray worker: a crash, a leak or a
  hung library in one trial cannot take the worker or the driver down, and every trial starts
  from the same clean interpreter. The child dies with its worker (PR_SET_PDEATHSIG), so a
  killed node leaves no orphan that keeps computing.
- Ray retries a task whose worker or node died (`max_retries`); a command that fails (non-zero
  exit, no JSON) is not retried: it is recorded as failed with its error and the rest go on.
- The trial writes its result.json where it runs, and the driver writes the record it received
  into its own out/trials/<trial>/ as well, so resuming works on a cluster without a shared
  disk (a failed trial's record carries the tail of its log).
- A trial is finished when its result.json exists, parses and says status ok for the same
  command line. Failed trials run again on the next invocation.
- OMP_NUM_THREADS (and MKL's, torch's intra-op pool follows it) is the trial's CPU count, so
  trials sharing a node never oversubscribe its cores.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from edgeflight_cli.sweep.spec import SweepSpec, Trial

__all__ = ["load_finished", "run_trials", "start_ray", "trial_record", "write_json_atomic"]

RESULT = "result.json"
LOG_TAIL = 20  # lines of a failed trial's stderr kept in its record (the node's log.txt may be out of reach)


def write_json_atomic(path: Path, obj) -> None:
    """Write JSON to `path` via a temporary file in the same folder and os.replace: a reader
    (or a resumed sweep) sees the old file or the whole new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=1)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _error_line(stderr_text: str, returncode: int) -> str:
    lines = [ln.strip() for ln in stderr_text.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    last = errors[-1] if errors else (lines[-1] if lines else "")
    return f"exit status {returncode}: {last}" if last else f"exit status {returncode}"


def trial_record(trial: Trial, command: str) -> dict:
    """The fields every result record carries (settings, seed, command line)."""
    return {"trial": trial.trial_id, "command": command, "argv": list(trial.argv), "settings": trial.settings,
            "seed": trial.seed}


def execute_trial(record: dict, trial_dir: str, cwd: str, threads: int, timeout_s: float | None) -> dict:
    """Run one trial in a subprocess and write its result.json (the body of the Ray task)."""
    folder = Path(trial_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:  # a cluster node that cannot write the driver's folder: keep the files locally
        folder = Path(tempfile.mkdtemp(prefix=f"edgeflight-{record['trial']}-"))
    with open(folder / "attempts.log", "a", encoding="utf-8") as f:  # one line per start (retries show)
        f.write(f"{time.time():.3f} pid {os.getpid()}\n")
    env = dict(os.environ)
    env.update({"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
                "OPENBLAS_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1"})
    argv = [sys.executable, "-m", "edgeflight_cli.main", *record["argv"]]
    (folder / "command.txt").write_text(" ".join(["edgeflight", *record["argv"]]) + "\n")
    run_dir = cwd if Path(cwd).is_dir() else str(folder)  # on another node the driver's folder may not exist
    t0 = time.perf_counter()
    out = {**record, "status": "failed", "result": None, "error": None}
    with open(folder / "log.txt", "w", encoding="utf-8") as log:
        try:
            proc = subprocess.run(argv, cwd=run_dir, env=env, stdout=subprocess.PIPE, stderr=log, text=True,
                                  timeout=timeout_s, preexec_fn=_die_with_parent, check=False)
        except subprocess.TimeoutExpired:
            out["error"] = f"timed out after {timeout_s:g} s"
            proc = None
    out["wall_s"] = time.perf_counter() - t0
    if proc is not None:
        out["returncode"] = proc.returncode
        stderr_text = (folder / "log.txt").read_text(encoding="utf-8", errors="replace")
        if proc.returncode != 0:
            out["error"] = _error_line(stderr_text, proc.returncode)
            out["log_tail"] = stderr_text.splitlines()[-LOG_TAIL:]
        else:
            lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
            try:
                result = json.loads(lines[-1]) if lines else None
            except json.JSONDecodeError:
                result = None
            if isinstance(result, dict):
                out.update(status="ok", result=result)
            else:
                out["error"] = "the command printed no JSON object on stdout"
    write_json_atomic(folder / RESULT, out)
    return out


def load_finished(trial_dir: Path, record: dict) -> dict | None:
    """The trial's result if it finished (result.json valid, status ok, same command line), else None."""
    try:
        data = json.loads((Path(trial_dir) / RESULT).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("status") != "ok" or not isinstance(data.get("result"), dict):
        return None
    if data.get("argv") != record["argv"]:
        return None
    return data


def start_ray(address: str | None, num_cpus: int | None, attempts: int = 3) -> bool:
    """Start a local Ray (`num_cpus`, default this machine's cores) or join `address`; True when
    this call started or joined it (the caller shuts it down), False when Ray was already up.

    Ray gives a new local node a fixed 30 s to register; on a machine that is busy with other
    work it can miss that window, so a failed local start is tried again (`attempts` in all).
    """
    import ray

    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address:
        ray.init(address=address, **kwargs)
        return True
    for attempt in range(attempts):
        try:
            ray.init(num_cpus=num_cpus or os.cpu_count() or 1, **kwargs)
            return True
        except Exception as exc:  # Ray raises a bare Exception when its node does not come up in time
            ray.shutdown()
            if "timed out during startup" not in str(exc) or attempt == attempts - 1:
                raise
    return True  # pragma: no cover - the loop returns or raises


def run_trials(spec: SweepSpec, address: str | None = None, num_cpus: int | None = None, show_progress: bool = True,
               on_result: Callable[[dict], None] | None = None) -> tuple[list[dict], dict]:
    """Run every unfinished trial of `spec` on Ray; returns (records in spec order, timing).

    address: None starts a local Ray on this machine's cores (`num_cpus` to use fewer); "auto"
    or "ray://HOST:PORT" joins a cluster. A Ray that is already initialized is used as it is.
    on_result(record) is called in the driver as each trial's result arrives.
    """
    import ray

    from edgeflight_cli.common import progress

    out = spec.out.resolve()
    trials_dir = out / "trials"
    command = spec.command_name
    records: list[dict | None] = []
    todo = []
    for i, trial in enumerate(spec.trials):
        rec = trial_record(trial, command)
        done = load_finished(trials_dir / trial.trial_id, rec)
        if done is not None:
            done["resumed"] = True
        records.append(done)
        if done is None:
            todo.append((i, rec))
    timing = {"trials": len(spec.trials), "skipped": len(spec.trials) - len(todo), "ray_start_s": None,
              "first_result_s": None, "wall_s": None}
    if not todo:
        return records, timing  # type: ignore[return-value]

    t0 = time.perf_counter()
    started = start_ray(address, num_cpus)
    timing["ray_start_s"] = time.perf_counter() - t0
    try:
        threads = max(1, int(round(spec.num_cpus)))
        task = ray.remote(execute_trial).options(num_cpus=spec.num_cpus, max_retries=spec.max_retries,
                                                 retry_exceptions=False)
        cwd = os.getcwd()
        pending = {task.remote(rec, str(trials_dir / rec["trial"]), cwd, threads, spec.timeout_s): (i, rec)
                   for i, rec in todo}
        slots = max(1, int(ray.cluster_resources().get("CPU", 1) // spec.num_cpus))
        failed = 0
        with progress(transient=False) as bar:
            job = bar.add_task("sweep", total=len(todo), visible=show_progress)

            def show():
                running = min(len(pending), slots)
                bar.update(job, description=f"sweep {command}: {len(todo) - len(pending)} done, {running} running, "
                                            f"{failed} failed")

            show()
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in ready:
                    i, rec = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:  # the task itself died beyond its retries (worker or node lost)
                        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                        result = {**rec, "status": "failed", "result": None,
                                  "error": f"{type(exc).__name__}: {first}"}
                    # the driver keeps every result too: on a cluster the node's copy may be on another disk
                    write_json_atomic(trials_dir / rec["trial"] / RESULT, result)
                    records[i] = result
                    if result["status"] != "ok":
                        failed += 1
                    if timing["first_result_s"] is None:
                        timing["first_result_s"] = time.perf_counter() - t0
                    if on_result is not None:
                        on_result(result)
                    bar.advance(job)
                show()
    finally:
        if started:
            ray.shutdown()
    timing["wall_s"] = time.perf_counter() - t0
    return records, timing  # type: ignore[return-value]
