"""Issue 5's acceptance figures: default scene, 200 trials, the mean over 3 seeds.

    python -m tools.bench.acceptance [--trials 200] [--seeds 1,2,3] [--out results/acceptance]

Runs ``paper``, ``trial-and-error`` and ``oracle`` side by side for each seed, then the
relearning campaign (camera 1 rotated by 5 degrees at trial 100) for each seed, and
prints every figure beside its target. Figures, not a pass/fail test: the machine's
load changes the wall-clock rates, not the simulated results.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from tools.campaign.run import CampaignConfig, format_table, run_campaign, write_outputs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--event", default="camera1.yaw+5@100")
    ap.add_argument("--out", default="results/acceptance")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    out = Path(args.out)
    late = (max(1, args.trials - 49), args.trials)
    rows = []
    for seed in seeds:
        cfg = CampaignConfig(trials=args.trials, strategies=("paper", "trial-and-error", "oracle"), seed=seed, workers=2)
        res = run_campaign(cfg, show_progress=False)
        write_outputs(res, out / f"seed{seed}")
        print(f"== seed {seed}\n{format_table(res)}\n", flush=True)
        ev_cfg = CampaignConfig(trials=args.trials, strategies=("paper",), seed=seed, events=(args.event,), workers=1)
        ev = run_campaign(ev_cfg, show_progress=False)
        write_outputs(ev, out / f"seed{seed}-event")
        print(f"== seed {seed}, event {args.event}\n{format_table(ev)}\n", flush=True)
        s = res["summary"]["strategies"]
        rec = ev["recovery"][args.event]["paper"]
        recs = res["records"]
        final_px = [r.approach_error_px for r in recs if r.success and r.strategy != "oracle" and r.approach_error_px is not None]
        final_mm = [r.grasp_error_mm for r in recs if r.success and r.strategy != "oracle" and r.grasp_error_mm is not None]
        rows.append({
            "seed": seed,
            "success_paper": s["paper"]["all"]["success_rate"],
            "success_tae": s["trial-and-error"]["all"]["success_rate"],
            "success_oracle": s["oracle"]["all"]["success_rate"],
            "final_px_max": max(final_px),
            "final_px_p99": float(np.percentile(final_px, 99)),
            "final_mm_max": max(final_mm),
            "final_mm_mean": float(np.mean(final_mm)),
            "late_paper_motions": s["paper"]["late"]["approach_motions"],
            "late_tae_motions": s["trial-and-error"]["late"]["approach_motions"],
            "late_oracle_motions": s["oracle"]["late"]["approach_motions"],
            "late_motion_ratio": res["summary"]["late_motion_ratio"],
            "late_seconds_ratio": res["summary"]["late_seconds_ratio"],
            "late_paper_seconds": s["paper"]["late"]["sim_seconds"],
            "late_paper_approach_seconds": s["paper"]["late"]["approach_seconds"],
            "late_tae_approach_seconds": s["trial-and-error"]["late"]["approach_seconds"],
            "late_approach_seconds_ratio": res["summary"]["late_approach_seconds_ratio"],
            "late_tae_seconds": s["trial-and-error"]["late"]["sim_seconds"],
            "early_paper_seconds": s["paper"]["early"]["sim_seconds"],
            "recovery_baseline": rec["baseline_motions"],
            "recovery_trials": rec["trials_to_recover"],
            "recovered_within_40": rec["recovered_within"],
            "event_failures": rec["failures_after_event"],
            "event_peak_motions": rec["peak_motions_after"],
            "grasps_per_second": res["grasps_per_second"],
        })
    m = {k: float(np.mean([r[k] for r in rows if r[k] is not None])) for k in rows[0] if k != "seed" and not isinstance(rows[0][k], bool)}
    lines = [
        f"Acceptance figures over seeds {seeds}, {args.trials} trials (late window {late[0]}-{late[1]}):",
        f"  success: paper {m['success_paper']:.1%}, trial-and-error {m['success_tae']:.1%}, oracle {m['success_oracle']:.1%}   (target >= 99% for paper and trial-and-error)",
        f"  final error: max {max(r['final_px_max'] for r in rows):.2f} px (target <= 1.5), max {max(r['final_mm_max'] for r in rows):.2f} mm, mean {m['final_mm_mean']:.2f} mm (target <= 3 mm)",
        f"  late approach motions: paper {m['late_paper_motions']:.2f}, trial-and-error {m['late_tae_motions']:.2f}, oracle {m['late_oracle_motions']:.2f}; ratio {m['late_motion_ratio']:.3f} (target <= 0.333)",
        f"  late simulated seconds per grasp: paper {m['late_paper_seconds']:.1f} s, trial-and-error {m['late_tae_seconds']:.1f} s, ratio {m['late_seconds_ratio']:.3f}; "
        f"to the approach target: {m['late_paper_approach_seconds']:.2f} s / {m['late_tae_approach_seconds']:.2f} s, ratio {m['late_approach_seconds_ratio']:.3f}",
        f"  relearning after {args.event}: back within 1.25x of trials 80-99 after "
        + ", ".join(str(r["recovery_trials"]) for r in rows)
        + f" trials (target <= 40); failed grasps after the event: {sum(r['event_failures'] for r in rows)} (target 0); peak motions {m['event_peak_motions']:.0f}",
        f"  campaign speed: {m['grasps_per_second']:.1f} grasps/s of wall time (geometric mode, 2 strategies in parallel processes)",
    ]
    print("\n".join(lines))
    out.mkdir(parents=True, exist_ok=True)
    (out / "acceptance.json").write_text(json.dumps({"per_seed": rows, "mean": m, "text": lines}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
