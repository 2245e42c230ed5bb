"""``python -m tools.sweep.compare``: every memory side by side, and ``docs/strategies.md`` from it.

Runs a sweep file (default ``sweeps/memories-default.toml``: every strategy on the
default scene, with and without camera 1 turned, three seeds) with ``rvm2 sweep``'s
engine (resumable: cells already done are kept), then writes the report: for each
strategy its source and what it stores (from its module's docstring, the one place
that says it), the sweep's table (:mod:`tools.sweep.report`), the goals of issue 9
checked against the table, and the comparison plots copied beside the document.

    python -m tools.sweep.compare                     # run what is missing, write docs/strategies.md
    python -m tools.sweep.compare --no-run --out DIR  # only the report, from a finished sweep
"""

from __future__ import annotations

import argparse
import inspect
import logging
import math
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from kb import strategies
from kb.strategies import _shift
from tools import ROOT
from tools.rundir import SweepDir
from tools.sweep.run import run_sweep
from tools.sweep.report import write_summary
from tools.sweep.spec import cells_of, events_label, load_sweep

log = logging.getLogger(__name__)

DEFAULT_SWEEP = ROOT / "sweeps" / "memories-default.toml"
DEFAULT_DOC = ROOT / "docs" / "strategies.md"

#: Issue 9's goals: (figure, title, bound, True when at most / False when at least, format).
GOALS = (
    ("late_vs_oracle", "late approach motions / the oracle's", 1.2, True, "{:.3f}"),
    ("recall_only_late", "late grasps done by the recall motion alone", 0.8, False, "{:.0%}"),
    ("error_after_recall_px", "error after the recall motion, median (px)", 1.5, True, "{:.2f}"),
    ("curve_at_50", "10-trial mean of approach motions at trial 50", 1.5, True, "{:.2f}"),
)
#: Trials to be back within 1.25x after a single event (issue 9).
RECOVERY_GOAL = 10
#: Not memories: the baseline and the calibrated limit.
NOT_MEMORIES = (strategies.NO_MEMORY, "oracle")


def strategy_text(name: str) -> tuple[str, str]:
    """(source, docstring) of strategy ``name``'s module (the docstring is the one place
    that says what a memory stores and where it comes from)."""
    cls = strategies.REGISTRY[name].__self__  # the factory is the class's create()
    return str(getattr(cls, "source", "")), inspect.cleandoc(sys.modules[cls.__module__].__doc__ or "")


def _by_strategy(rows: Sequence[dict], events: str) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        if r["status"] == "done" and r["events"] == events:
            out.setdefault(r["strategy"], []).append(r)
    return out


def _mean_of(rows: Sequence[dict], key: str) -> float | None:
    v = [float(r[key]) for r in rows if r.get(key) is not None and math.isfinite(float(r[key]))]
    return float(np.mean(v)) if v else None


def goals_table(rows: Sequence[dict]) -> tuple[str, str | None]:
    """Markdown: issue 9's goals per memory on the cells without an event (mean over
    seeds), the recovery after each event and the failures; and the best memory by its
    late motions against the oracle's."""
    quiet = _by_strategy(rows, "none")
    names = [s for s in quiet if s not in NOT_MEMORIES]
    event_labels = sorted({r["events"] for r in rows if r["events"] != "none"})
    head = ["strategy", *[f"{t} ({'≤' if at_most else '≥'} {b:g})" for _, t, b, at_most, _ in GOALS],
            *[f"recovery after {e} (≤ {RECOVERY_GOAL})" for e in event_labels], "failed grasps (0)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    best, best_ratio = None, math.inf
    for s in names:
        cells = [s]
        for key, _, bound, at_most, spec in GOALS:
            m = _mean_of(quiet[s], key)
            if m is None:
                cells.append("-")
                continue
            ok = m <= bound if at_most else m >= bound
            cells.append(spec.format(m) + (" ✓" if ok else " ✗"))
        for e in event_labels:
            got = _by_strategy(rows, e).get(s, [])
            key = f"recovery:{e}"
            v = [r.get(key) for r in got]
            if not got:
                cells.append("-")
            elif any(x is None or (isinstance(x, float) and not math.isfinite(x)) for x in v):
                cells.append(f"not back in {sum(x is None for x in v)} of {len(v)} seeds ✗")
            else:
                m = float(np.mean([float(x) for x in v]))
                cells.append(f"{m:.1f}" + (" ✓" if m <= RECOVERY_GOAL else " ✗"))
        fails = sum(float(r.get("failed") or 0) for r in rows if r["status"] == "done" and r["strategy"] == s)
        cells.append(f"{fails:.0f}" + (" ✓" if fails == 0 else " ✗"))
        lines.append("| " + " | ".join(cells) + " |")
        ratio = _mean_of(quiet[s], "late_vs_oracle")
        if ratio is not None and ratio < best_ratio:
            best, best_ratio = s, ratio
    return "\n".join(lines) + "\n", best


def declared_changes(cells: Sequence[Any], out: Path) -> str:
    """Markdown: the changes each memory that tests for them (its stats name
    ``change_lessons``) declared in each cell, read from the cells' memory files."""
    lines = ["| strategy | events | seed | declared changes (kind@lesson) |", "|---|---|---|---|"]
    for cell in cells:
        path = SweepDir(out).cell(cell.name).memory(cell.strategy)
        if cell.strategy not in strategies.memory_names() or not path.exists():
            continue
        memory = strategies.make_memory(cell.strategy, image_size=(512, 512), path=path)
        try:
            stats = memory.stats()
        finally:
            memory.close()
        if "change_lessons" in stats:
            got = ", ".join(stats["change_lessons"]) or "none"
            lines.append(f"| {cell.strategy} | {cell.events_label} | {cell.seed} | {got} |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def write_report(sweep: Path, out: Path, doc: Path) -> Path:
    """``doc`` from the finished cells of ``sweep`` in ``out``; the plots go beside it."""
    spec = load_sweep(sweep)
    cells = cells_of(spec, sweep.parent)
    summary, paths = write_summary(cells, out)
    img_dir = doc.parent / "strategies"
    img_dir.mkdir(parents=True, exist_ok=True)
    images = []
    for p in paths:
        if p.suffix == ".png":
            shutil.copyfile(p, img_dir / p.name)
            images.append(f"{img_dir.name}/{p.name}")
    goals, best = goals_table(summary["rows"])
    rel = lambda p: p.resolve().relative_to(ROOT) if p.resolve().is_relative_to(ROOT) else p  # noqa: E731
    parts: list[str] = [
        "# Memories side by side",
        "",
        "Every strategy a grasp controller can use (`rvm2 campaign --strategies NAME,...`, `--strategies all`; "
        "`rvm2 grasp --strategy NAME` on a real arm), what each stores, and how they compare on the twin. "
        f"Generated by `python -m tools.sweep.compare` from the sweep `{rel(sweep)}` "
        f"({len(cells)} cells: strategies {', '.join(spec.strategies)}; scenes {', '.join(spec.scenes)}; "
        f"events {', '.join(e if isinstance(e, str) else events_label(e) for e in spec.events)}; seeds {', '.join(map(str, spec.seeds))}; "
        f"{spec.trials} trials each, {spec.cameras} cameras). Regenerate with the same command; "
        "the whole matrix of scenes and events is `sweeps/memories.toml` (a cluster's work: "
        "`python -m tools.sweep.compare --sweep sweeps/memories.toml --out results/memories`).",
        "",
        "## The table",
        "",
        SweepDir(out).summary_md.read_text(encoding="utf-8").rstrip(),
        "",
        "## Issue 9's goals, per memory",
        "",
        "Without an event, mean over seeds; recovery: trials until the 10-trial mean of approach motions "
        "(of trials from the event on) is back within 1.25x its level over the 20 trials before the event, "
        "so 10 is the least it can be. ✓ met, ✗ missed.",
        "",
        goals.rstrip(),
        "",
        f"Closest to the oracle late: **{best}**." if best else "",
        "",
        "## Plots",
        "",
        *[f"![{Path(i).stem}]({i})" for i in images],
        "",
        "## The strategies",
        "",
        "`trial-and-error` has no memory (the paper's baseline: test motions and steps every grasp); "
        "`oracle` is the calibrated limit on the twin (the grasp point's joint angles from the twin's own "
        "kinematics, one motion), not a memory.",
        "",
    ]
    for name in strategies.memory_names():
        source, text = strategy_text(name)
        parts += [f"### `{name}`", "", f"*Source:* {source}.", "", text.split("\n", 2)[2] if text.count("\n") > 1 else text, ""]
    shift = inspect.cleandoc(_shift.__doc__ or "")
    changes = declared_changes(cells, out)
    parts += ["## Telling a slow drift from a sudden change (`kalman`, `adaptive`)", "",
              shift.split("\n\n", 1)[1] if "\n\n" in shift else shift, ""]
    if changes:
        parts += ["What the test declared in this sweep's cells (lesson = trial - 1; an event before trial T "
                  "is first seen by lesson T - 1):", "", changes.rstrip(), ""]
    doc.write_text("\n".join(parts).rstrip() + "\n", encoding="utf-8")
    log.info("wrote %s", doc)
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.sweep.compare", description=__doc__.split("\n\n")[0])
    p.add_argument("--sweep", type=Path, default=DEFAULT_SWEEP, help="the sweep file (default: %(default)s)")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "memories-default",
                   help="the sweep's folder (default: %(default)s)")
    p.add_argument("--doc", type=Path, default=DEFAULT_DOC, help="the report to write (default: %(default)s)")
    p.add_argument("--workers", type=int, default=None, help="cells at a time (default: one per core)")
    p.add_argument("--no-run", action="store_true", help="do not run missing cells; report what is done")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not args.sweep.exists():
        p.error(f"no sweep file {args.sweep}")
    if not args.no_run:
        # The report writes the summary and its plots from the cells; the sweep's own would be the same, twice.
        res: dict[str, Any] = run_sweep(args.sweep, args.out, workers=args.workers, plots=False)
        if res["failed"]:
            log.warning("%d cells failed: %s", len(res["failed"]), ", ".join(res["failed"]))
    elif not args.out.exists():
        p.error(f"--no-run: no sweep folder {args.out}")
    print(write_report(args.sweep, args.out, args.doc))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
