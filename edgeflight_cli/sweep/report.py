"""The sweep's table of all trials: sweep.json (the `--json` object), sweep.md (trials and the
per-setting IQM with its 95 % CI) and sweep.png (the chosen metric per setting: each seed as a
dot, the IQM with its interval as a bar), all in the sweep's output folder.

Owns: the layout of those three files and which metric the plot and the markdown show.
Must not: run trials or compute statistics (stats does).
"""

from __future__ import annotations

import json
from pathlib import Path

from edgeflight_cli.sweep.runner import write_json_atomic

__all__ = ["default_metric", "setting_label", "write_report"]

PREFERRED = ("success_rate", "achieve_rate", "final_return", "return", "accuracy", "rmse", "fmax_mhz")
TABLE_KEYS = 4  # result keys the markdown summary shows (all of them are in sweep.json)


def setting_label(settings: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in settings.items()) or "(fixed)"


def default_metric(summary: list[dict], wanted: str | None = None) -> str | None:
    """The metric to plot: the spec's `metric`, else a known headline key, else the first numeric key."""
    keys = [k for s in summary for k in s["metrics"]]
    if wanted:
        return wanted
    for k in PREFERRED:
        if k in keys:
            return k
    return keys[0] if keys else None


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _markdown(obj: dict, metric: str | None) -> str:
    varied = obj["varied"]
    lines = [f"# Sweep: edgeflight {obj['command']}", "",
             f"{len(obj['trials'])} trials ({obj['counts']['ok']} ok, {obj['counts']['failed']} failed, "
             f"{obj['counts']['resumed']} taken from an earlier run); engine {obj['engine']}.", "",
             f"Summary: {obj['statistics']['point']}, {obj['statistics']['interval']}.", ""]
    summary = obj["summary"]
    keys = [metric] if metric else []
    for s in summary:
        keys += [k for k in s["metrics"] if k not in keys]
    keys = keys[:TABLE_KEYS]
    lines.append("| " + " | ".join(["setting", "ok / trials"] + [f"{k} IQM [95 % CI]" for k in keys]) + " |")
    lines.append("|" + "|".join("---" for _ in range(2 + len(keys))) + "|")
    for s in summary:
        cells = [setting_label(s["settings"]), f"{s['ok']} / {s['trials']}"]
        for k in keys:
            m = s["metrics"].get(k)
            if m is None:
                cells.append("-")
            else:
                ci = f" [{_fmt(m['ci95'][0])}, {_fmt(m['ci95'][1])}]" if m["ci95"] else " (1 seed)"
                cells.append(f"{_fmt(m['iqm'])}{ci}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Trials", ""]
    cols = varied + ["seed", "status", metric or "result", "wall s", "error"]
    lines.append("| " + " | ".join(cols) + " |")
    lines.append("|" + "|".join("---" for _ in cols) + "|")
    for t in obj["trials"]:
        value = t["result"].get(metric) if (t.get("result") and metric) else None
        cells = [_fmt(t["settings"].get(k)) for k in varied] + [_fmt(t["seed"]), t["status"], _fmt(value),
                                                                _fmt(t.get("wall_s")),
                                                                (t.get("error") or "").replace("|", "/")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot(obj: dict, metric: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = [s for s in obj["summary"] if metric in s["metrics"]]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(summary) + 2), 3.6))
    for x, s in enumerate(summary):
        m = s["metrics"][metric]
        ax.scatter([x] * len(m["values"]), m["values"], s=14, color="0.55", zorder=2,
                   label="one seed" if x == 0 else None)
        low, high = m["ci95"] if m["ci95"] else (m["iqm"], m["iqm"])
        ax.errorbar([x], [m["iqm"]], yerr=[[m["iqm"] - low], [high - m["iqm"]]], fmt="o", color="C0", capsize=5,
                    zorder=3, label="IQM, 95 % CI" if x == 0 else None)
    ax.set_xticks(range(len(summary)), [setting_label(s["settings"]) for s in summary], rotation=20, ha="right")
    ax.set_ylabel(metric)
    ax.set_title(f"edgeflight {obj['command']}: {metric} over seeds")
    ax.grid(axis="y", alpha=0.3)
    if summary:
        ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def write_report(obj: dict, out: Path, metric: str | None = None) -> dict:
    """Write sweep.json, sweep.md and (when a numeric metric exists) sweep.png into `out`;
    returns the paths written, relative to `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metric = default_metric(obj["summary"], metric)
    files = {"json": "sweep.json", "markdown": "sweep.md"}
    (out / ".sweep.md.tmp").write_text(_markdown(obj, metric), encoding="utf-8")
    (out / ".sweep.md.tmp").replace(out / "sweep.md")
    if metric and any(metric in s["metrics"] for s in obj["summary"]):
        _plot(obj, metric, out / "sweep.png")
        files["plot"] = "sweep.png"
    obj["files"] = files
    obj["metric"] = metric
    write_json_atomic(out / "sweep.json", json.loads(json.dumps(obj)))
    return files
