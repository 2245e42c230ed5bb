"""A sweep's summary: the figures of each cell, their mean and 95 % interval over seeds,
and the comparison plots (:func:`write_summary`).

Figures of one cell (windows as a campaign's: early = trials 1-50, late = the last 50):

* ``success``: grasps that succeeded, of all;
* ``motions_early`` / ``motions_late``: mean approach motions per grasp;
* ``late_vs_oracle``: ``motions_late`` over the oracle's in the same scene, events and
  seed (where the sweep runs the oracle);
* ``recall_only_late``: late grasps whose recall motion alone reached the target;
* ``error_after_recall_px``: median image error after the recall motion (late grasps
  that recalled);
* ``curve_at_50``: the 10-trial mean of the approach motions at trial 50 (how far the
  memory has learned by then);
* ``failed``: grasps that failed, of all;
* ``recovery:<event>``: trials after the event until the approach motions are back
  within 1.25 x their level before it (``kb.records.recovery``);
* ``memory_items``: the memory's size after the last grasp (support points filled or
  items stored, ``kb_fill``, where the campaign records it);
* ``memory_kib``: the size of the memory's file in the cell's folder (every memory).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from kb.records import TrialRecord, moving_average, recovery, window
from sim_twin.twin.events import Event
from kb.atomicfile import atomic_path, write_atomic
from movemaster.outfiles import open_output
from tools.rundir import SweepDir, write_figure
from tools.sweep.spec import Cell

#: Student's t at 97.5 % for 1..30 degrees of freedom (beyond: the normal's 1.96).
T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)
#: (key, column title, format) of the table's figures; recovery columns follow per event.
FIGURES = (
    ("success", "success", "{:.0%}"),
    ("motions_early", "motions early", "{:.2f}"),
    ("motions_late", "motions late", "{:.2f}"),
    ("late_vs_oracle", "late / oracle", "{:.2f}"),
    ("recall_only_late", "recall only (late)", "{:.0%}"),
    ("error_after_recall_px", "error after recall, median (px)", "{:.1f}"),
    ("curve_at_50", "motions at trial 50 (10-trial mean)", "{:.2f}"),
    ("failed", "failed grasps", "{:.1f}"),
    ("memory_items", "memory size", "{:.0f}"),
    ("memory_kib", "memory file (KiB)", "{:.0f}"),
)
#: Trials in the learning curves' moving average.
CURVE_WINDOW = 10


def _mean(values: Sequence[float | None], of: Callable[[list[float]], Any] = np.mean) -> float | None:
    """``of`` (the mean, or np.median) of the values that are there; None if none is."""
    v = [float(x) for x in values if x is not None]
    return float(of(v)) if v else None


def cell_figures(records: Sequence[TrialRecord], doc: dict) -> dict[str, Any]:
    """One cell's figures from its records and campaign document."""
    n = doc["config"]["trials"]
    early, late = window(records, 1, min(50, n)), window(records, max(1, n - 49), n)
    recalled = [r for r in late if r.used_kb]
    out: dict[str, Any] = {
        "success": _mean([float(r.success) for r in records]),
        "motions_early": _mean([r.approach_motions for r in early]),
        "motions_late": _mean([r.approach_motions for r in late]),
        "recall_only_late": _mean([float(r.recall_close) for r in late]) if any(r.used_kb for r in records) else None,
        "error_after_recall_px": _mean([r.first_error_px for r in recalled], np.median),
        "failed": float(sum(not r.success for r in records)),
    }
    curve = moving_average([r.approach_motions for r in sorted(records, key=lambda r: r.index)], CURVE_WINDOW)
    out["curve_at_50"] = float(curve[49]) if curve.size >= 50 else None
    for ev in doc["config"]["events"]:
        out[f"recovery:{ev}"] = recovery(list(records), Event.parse(ev).trial)["trials_to_recover"]
    fills = [f for fills in doc.get("kb_fill", {}).values() for f in fills]
    last = fills[-1] if fills else {}
    out["memory_items"] = last.get("items", last.get("filled"))
    return out


def interval(values: Sequence[float]) -> tuple[float, float]:
    """(mean, half-width of the 95 % interval of the mean; 0 for one value)."""
    v = np.asarray(values, dtype=float)
    if v.size < 2:
        return float(v.mean()), 0.0
    t = T975[v.size - 2] if v.size - 1 <= len(T975) else 1.96
    return float(v.mean()), float(t * v.std(ddof=1) / math.sqrt(v.size))


def _fmt(values: Sequence[float | None], spec: str) -> str:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return "-"
    m, h = interval(v)
    text = spec.format(m)
    if len(v) > 1:
        text += " ± " + spec.format(h)
    if len(v) < len(values):
        text += f" ({len(v)} of {len(values)})"
    return text


def write_summary(cells: Sequence[Cell], out: Path, *, plots: bool = True,
                  errors: dict[str, str] | None = None) -> tuple[dict, list[Path]]:
    """``summary.csv``, ``summary.md`` and the plots from every done cell in ``out``;
    (the summary as a dict, the paths written)."""
    errors = dict(errors or {})
    sweep = SweepDir(out)
    rows: list[dict[str, Any]] = []
    runs: dict[str, list[TrialRecord]] = {}
    for cell in cells:
        row: dict[str, Any] = {"cell": cell.name, "strategy": cell.strategy, "scene": cell.scene,
                               "events": cell.events_label, "seed": cell.seed, "trials": cell.config.trials}
        folder = sweep.cell(cell.name)
        if cell.name in errors:
            row.update(status="failed", error=errors[cell.name])
        elif folder.result.exists():
            records, doc = folder.read_result()
            runs[cell.name] = records
            row.update(status="done", error="", **cell_figures(records, doc))
            memory = folder.memory(cell.strategy)
            row["memory_kib"] = memory.stat().st_size / 1024 if memory.exists() else None
        elif folder.error.exists():
            import json

            row.update(status="failed", error=json.loads(folder.error.read_text(encoding="utf-8")).get("error", ""))
        else:
            row.update(status="not run", error="")
        rows.append(row)
    by_name = {c.name: c for c in cells}
    oracle = {(c.scene, c.events, c.seed): r for c, r in zip(cells, rows) if c.strategy == "oracle" and r["status"] == "done"}
    for row in rows:
        c = by_name[row["cell"]]
        o = oracle.get((c.scene, c.events, c.seed))
        if row["status"] == "done" and o is not None and o.get("motions_late") and row.get("motions_late") is not None:
            row["late_vs_oracle"] = row["motions_late"] / o["motions_late"]
    recovery_keys = sorted({k for r in rows for k in r if k.startswith("recovery:")})
    columns = ["cell", "strategy", "scene", "events", "seed", "trials", "status", "error",
               *[k for k, _, _ in FIGURES], *recovery_keys]
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(sweep.summary_csv) as tmp, open_output(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for c, r in zip(cells, rows):
        groups.setdefault((c.strategy, c.scene, c.events_label), []).append(r)
    table = _markdown(groups, recovery_keys, rows)
    write_atomic(sweep.summary_md, table)
    paths = [sweep.summary_csv, sweep.summary_md]
    if plots and runs:
        paths += plot_sweep(cells, runs, out)
    summary = {"rows": rows, "groups": {" / ".join(k): v for k, v in groups.items()},
               "failed": {r["cell"]: r["error"] for r in rows if r["status"] == "failed"},
               "not_run": [r["cell"] for r in rows if r["status"] == "not run"]}
    return summary, paths


def _markdown(groups: dict[tuple[str, str, str], list[dict]], recovery_keys: list[str], rows: list[dict]) -> str:
    head = ["strategy", "scene", "events", "seeds", *[t for _, t, _ in FIGURES],
            *[f"recovery after {k.split(':', 1)[1]} (trials)" for k in recovery_keys]]
    note = "Mean over seeds ± the half-width of its 95 % interval (Student's t); early = trials 1-50, late = the last 50."
    lines = [note, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (strategy, scene, events), rs in groups.items():
        done = [r for r in rs if r["status"] == "done"]
        cells = [strategy, scene, events, f"{len(done)}/{len(rs)}"]
        cells += [_fmt([r.get(k) for r in done], spec) if done else "-" for k, _, spec in FIGURES]
        cells += [_fmt([r.get(k) for r in done if k in r], "{:.1f}") if any(k in r for r in done) else "" for k in recovery_keys]
        lines.append("| " + " | ".join(cells) + " |")
    bad = [r for r in rows if r["status"] != "done"]
    if bad:
        lines += ["", "Cells not done:", ""]
        lines += [f"* `{r['cell']}`: {r['status']}" + (f": {r['error']}" if r.get("error") else "") for r in bad]
    return "\n".join(lines) + "\n"


def plot_sweep(cells: Sequence[Cell], runs: dict[str, list[TrialRecord]], out: Path) -> list[Path]:
    """``learning_curves.png`` (per scene and event list: every strategy's approach
    motions over the trials, mean over seeds) and ``recovery.png`` (trials to recover
    after each event, per strategy, mean and 95 % interval over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(c.scene for c in cells))
    event_sets = list(dict.fromkeys(c.events for c in cells))
    strategies = list(dict.fromkeys(c.strategy for c in cells))
    colours = {s: f"C{i % 10}" for i, s in enumerate(strategies)}
    fig, axes = plt.subplots(len(scenes), len(event_sets), figsize=(5.5 * len(event_sets), 3.6 * len(scenes)),
                             squeeze=False, sharey=True)
    for i, scene in enumerate(scenes):
        for j, events in enumerate(event_sets):
            ax = axes[i][j]
            for s in strategies:
                curves = [moving_average([r.approach_motions for r in runs[c.name]], CURVE_WINDOW)
                          for c in cells if (c.scene, c.events, c.strategy) == (scene, events, s) and c.name in runs]
                if not curves:
                    continue
                n = min(len(k) for k in curves)
                stack = np.array([k[:n] for k in curves])
                x = np.arange(1, n + 1)
                ax.plot(x, stack.mean(axis=0), color=colours[s], label=f"{s} ({len(curves)} seeds)")
                if len(curves) > 1:
                    ax.fill_between(x, stack.min(axis=0), stack.max(axis=0), color=colours[s], alpha=0.15, lw=0)
            for ev in events:
                t = Event.parse(ev).trial
                ax.axvline(t, color="k", ls="--", lw=0.8)
            ax.set_title(f"{scene}: {'+'.join(events) or 'no events'}", fontsize=9)
            ax.set_xlabel("trial")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"approach motions ({CURVE_WINDOW}-trial mean)")
            ax.legend(fontsize=7)
    fig.tight_layout()
    paths = [SweepDir(out).learning_curves]
    write_figure(fig, paths[0])
    plt.close(fig)
    events = list(dict.fromkeys(ev for c in cells for ev in c.events))
    if events:
        fig, axes = plt.subplots(1, len(scenes), figsize=(max(6.0, 1.2 * len(events) * len(strategies)), 3.8),
                                 squeeze=False)
        width = 0.8 / max(1, len(strategies))
        for i, scene in enumerate(scenes):
            ax = axes[0][i]
            for k, s in enumerate(strategies):
                means, halves = [], []
                for ev in events:
                    got = []
                    for c in cells:
                        if (c.scene, c.strategy) == (scene, s) and ev in c.events and c.name in runs:
                            back = recovery(runs[c.name], Event.parse(ev).trial)["trials_to_recover"]
                            if back is not None:
                                got.append(back)
                    m, h = interval(got) if got else (np.nan, 0.0)
                    means.append(m)
                    halves.append(h)
                ax.bar(np.arange(len(events)) + k * width, means, width, yerr=halves, color=colours[s], label=s, capsize=3)
            ax.set_xticks(np.arange(len(events)) + 0.4 - width / 2, events, fontsize=7, rotation=15)
            ax.set_ylabel("trials to recover")
            ax.set_title(scene, fontsize=9)
            ax.grid(alpha=0.3, axis="y")
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(SweepDir(out).recovery)
        write_figure(fig, paths[-1])
        plt.close(fig)
    return paths


__all__ = ["FIGURES", "cell_figures", "interval", "plot_sweep", "write_summary"]
