"""What a campaign prints and writes: the table, ``campaign.json``, ``campaign.csv`` and
the plots (learning curve, knowledge-base fill)."""

from __future__ import annotations

from pathlib import Path

from kb.knowledge_base import Grid
from kb.records import moving_average
from sim_twin.twin import Event
from tools.rundir import RunDir, write_figure


# -- output ------------------------------------------------------------------------------
def format_table(result: dict) -> str:
    """The printed table: early and late figures per strategy and their ratio."""
    s = result["summary"]
    e0, e1 = s["early"]
    l0, l1 = s["late"]
    lines = [
        f"{'strategy':<16} {'success':>8} {'approach motions':>24} {'test motions':>16} {'sim seconds':>22} {'approach px':>11}",
        f"{'':<16} {'':>8} {f'{e0}-{e1}':>8} {f'{l0}-{l1}':>8} {'ratio':>6} {'early':>7} {'late':>7} {'early':>7} {'late':>7} {'ratio':>6} {'max':>11}",
    ]

    def f(x, spec=".2f"):
        return "-" if x is None else format(x, spec)

    for name, w in s["strategies"].items():
        ea, la = w["early"], w["late"]
        ratio = la["approach_motions"] / ea["approach_motions"] if ea["approach_motions"] else None
        sratio = la["sim_seconds"] / ea["sim_seconds"] if ea["sim_seconds"] else None
        lines.append(
            f"{name:<16} {f(w['all']['success_rate'] * 100, '.1f') + '%':>8} {f(ea['approach_motions']):>8} {f(la['approach_motions']):>8} {f(ratio):>6} "
            f"{f(ea['test_motions']):>7} {f(la['test_motions']):>7} {f(ea['sim_seconds'], '.1f'):>7} {f(la['sim_seconds'], '.1f'):>7} {f(sratio):>6} "
            f"{f(w['all']['approach_error_px_max']):>11}"
        )
    lines.append("3-D error against the twin's ground truth, mm (median / 95th percentile / max):")
    for name, w in s["strategies"].items():
        a = w["all"]
        lines.append(
            f"  {name:<16} at the approach target {f(a['approach_error_mm_median'])} / {f(a['approach_error_mm_p95'])} / "
            f"{f(a['approach_error_mm_max'])}   at the grasp point {f(a['grasp_error_mm_median'])} / "
            f"{f(a['grasp_error_mm_p95'])} / {f(a['grasp_error_mm_max'])}"
        )
    for name, objs in result.get("objects", {}).items():
        if len(objs) > 1:
            lines.append(f"  {name}: success by object: " + ", ".join(
                f"{o} {f(v['success_rate'] * 100, '.1f')}% of {v['n']} (grasp point {f(v['grasp_error_mm_median'])} mm)"
                for o, v in objs.items()))
    if "late_motion_ratio" in s:
        p, t = s["strategies"]["paper"]["late"], s["strategies"]["trial-and-error"]["late"]
        lines.append(
            f"late trials {l0}-{l1}: paper / trial-and-error = {s['late_motion_ratio']:.2f} in approach motions, "
            f"{s['late_seconds_ratio']:.2f} in simulated seconds per grasp ({p['sim_seconds']:.1f} s / {t['sim_seconds']:.1f} s), "
            f"{s.get('late_approach_seconds_ratio', float('nan')):.2f} in seconds to the approach target "
            f"({p['approach_seconds']:.1f} s / {t['approach_seconds']:.1f} s)"
        )
    for ev, per in result.get("recovery", {}).items():
        for name, r in per.items():
            if name == "oracle":
                continue
            back = "not back" if r["back_at_trial"] is None else f"back at trial {r['back_at_trial']} ({r['trials_to_recover']} trials)"
            lines.append(
                f"event {ev}: {name}: baseline {r['baseline_motions']:.2f} motions, {back}, "
                f"{r['failures_after_event']} failed grasps after it"
            )
    lines.append(f"{len(result['records'])} grasps in {result['wall_seconds']:.1f} s wall time ({result['grasps_per_second']:.1f} grasps/s)")
    return "\n".join(lines)


def write_outputs(result: dict, out_dir: str | Path, *, plots: bool = True) -> list[Path]:
    """campaign.json, campaign.csv and the PNG plots; the paths written."""
    out = Path(out_dir)
    paths = RunDir(out).write_result(result["records"], {k: v for k, v in result.items() if k != "records"})
    if plots:
        paths += plot(result, out)
    return paths


def plot(result: dict, out: Path, window: int = 10) -> list[Path]:
    """The learning curve and the knowledge base's fill over the trials."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = result["records"]
    strategies = list(dict.fromkeys(r.strategy for r in records))
    event_trials = sorted({Event.parse(e).trial: e for e in result["config"]["events"]}.items())
    fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for s in strategies:
        rs = [r for r in records if r.strategy == s]
        idx = [r.index for r in rs]
        for ax, key, label in ((axes[0], "approach_motions", "approach motions"), (axes[1], "sim_seconds", "simulated seconds per grasp")):
            vals = [getattr(r, key) for r in rs]
            (line,) = ax.plot(idx, vals, ".", alpha=0.25)
            ax.plot(idx, moving_average(vals, window), "-", color=line.get_color(), label=f"{s} ({window}-trial mean)")
            ax.set_ylabel(label)
        fails = [r.index for r in rs if not r.success]
        if fails:
            axes[0].plot(fails, [0] * len(fails), "x", color="red", label=f"{s}: failed")
    for ax in axes:
        for t, ev in event_trials:
            ax.axvline(t, color="k", ls="--", lw=0.8)
            ax.text(t, ax.get_ylim()[1] * 0.95, f" {ev}", fontsize=8, va="top")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("trial")
    fig.suptitle("Learning curve: approach motions and simulated seconds per grasp")
    fig.tight_layout()
    p1 = RunDir(out).learning_curve
    write_figure(fig, p1)
    plt.close(fig)
    paths = [p1]
    # The memories' statistics after each trial; the grids among them (the paper's base) report their fill.
    fills = {s: rows for s, rows in result.get("kb_fill", {}).items() if rows and "filled" in rows[0]}
    if fills:
        fig, ax = plt.subplots(figsize=(10, 4))
        for s, rows in fills.items():
            ax.plot([r["index"] for r in rows], [r["filled"] for r in rows], label=f"{s}: support points with data")
            ax.plot([r["index"] for r in rows], [r["updates_total"] / 16 for r in rows], "--", label=f"{s}: eq. (6) updates / 16")
        for t, _ in event_trials:
            ax.axvline(t, color="k", ls="--", lw=0.8)
        ax.set_xlabel("trial")
        ax.set_ylabel("count")
        grid = Grid(result["config"]["grid_constant"], tuple(result["image_size"]))
        ax.set_title(f"Knowledge base fill (of {grid.size} support points)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p2 = RunDir(out).kb_fill
        write_figure(fig, p2)
        plt.close(fig)
        paths.append(p2)
    return paths
