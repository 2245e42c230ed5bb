"""Benchmark of the knowledge base and the campaign (prints figures; no pass/fail).

    python -m tools.bench_kb [--campaign-trials 60]

* recall (eq. 5) and directed recall of one query, median over many queries (target: under 30 us);
* update (eq. 6 + 4.3 initialisation) of one grasp, median (target: under 50 us);
* save of a filled base (atomic write with fsync);
* the campaign's grasps per second of wall time in geometric mode, through rvm2sim://.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from kb.knowledge_base import KnowledgeBase


def _median_us(fn, args_list) -> float:
    times = []
    for a in args_list:
        t = time.perf_counter_ns()
        fn(*a)
        times.append((time.perf_counter_ns() - t) / 1000.0)
    return statistics.median(times)


def bench_kb(n: int = 5000, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    kb = KnowledgeBase()
    for _ in range(400):  # a base as full as after a long campaign
        kb.learn(rng.uniform(64, 448, 4), rng.uniform(-40, 40, 3), jacobian=rng.normal(size=(4, 3)), vertical=rng.normal(size=4))
    queries = [(rng.uniform(64, 448, 4),) for _ in range(n)]
    updates = [(rng.uniform(64, 448, 4), rng.uniform(-40, 40, 3)) for _ in range(n)]
    for q in queries[:200]:  # warm up
        kb.recall(*q)
    out = {
        "recall_us": _median_us(kb.recall, queries),
        "recall_directed_us": _median_us(kb.recall_directed, queries),
        "update_us": _median_us(lambda p, c: kb.learn(p, c), updates),
        "update_with_extras_us": _median_us(lambda p, c: kb.learn(p, c, jacobian=np.eye(4, 3), vertical=np.ones(4)), updates[:2000]),
        "filled": kb.n_filled,
    }
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "kb.json"
        t = time.perf_counter()
        for _ in range(10):
            kb.save(path)
        out["save_ms"] = (time.perf_counter() - t) / 10 * 1000
        out["file_kib"] = path.stat().st_size / 1024
        t = time.perf_counter()
        KnowledgeBase.load(path)
        out["load_ms"] = (time.perf_counter() - t) * 1000
    return out


def bench_campaign(trials: int) -> dict:
    from tools.campaign import CampaignConfig, run_campaign

    res = run_campaign(CampaignConfig(trials=trials, strategies=("paper", "trial-and-error"), seed=9, workers=2), show_progress=False)
    single = run_campaign(CampaignConfig(trials=trials, strategies=("paper",), seed=9, workers=1), show_progress=False)
    return {"grasps_per_s_two_processes": res["grasps_per_second"], "grasps_per_s_one_strategy": single["grasps_per_second"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign-trials", type=int, default=60)
    args = ap.parse_args(argv)
    k = bench_kb()
    print(f"knowledge base ({k['filled']} of 6561 support points filled):")
    print(f"  recall, eq. (5):             {k['recall_us']:7.1f} us median   (target < 30 us)")
    print(f"  recall, directed:            {k['recall_directed_us']:7.1f} us median")
    print(f"  update, eqs. (6) + 4.3:      {k['update_us']:7.1f} us median   (target < 50 us)")
    print(f"  update with Jacobian and v:  {k['update_with_extras_us']:7.1f} us median")
    print(f"  save (atomic, fsync):        {k['save_ms']:7.1f} ms for {k['file_kib']:.0f} KiB; load {k['load_ms']:.1f} ms")
    if args.campaign_trials > 0:
        c = bench_campaign(args.campaign_trials)
        print("campaign, geometric cameras, arm through rvm2sim:// at 9600 baud (simulated):")
        print(f"  paper beside trial-and-error in 2 processes: {c['grasps_per_s_two_processes']:.1f} grasps/s of wall time")
        print(f"  one strategy in one process:                 {c['grasps_per_s_one_strategy']:.1f} grasps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
