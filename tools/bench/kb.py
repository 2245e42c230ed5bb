"""Benchmark of the knowledge base and the campaign (prints figures; no pass/fail).

    python -m tools.bench.kb [--campaign-trials 60] [--saves 600]

* recall (eq. 5) and directed recall of one query, median over many queries (target: under 30 us);
* update (eq. 6 + 4.3 initialisation) of one grasp, median (target: under 50 us);
* the save after each grasp (file format 2: one appended record, fdatasync; now and then a
  compaction) of a filled base, median / p99 / max over many saves (target: under 5 ms),
  the file's size and the load time; beside them version 1's whole-base JSON rewrite;
* the campaign's grasps per second of wall time in geometric mode, through rvm2sim://.

The machine is shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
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


def _grasp(kb: KnowledgeBase, rng: np.random.Generator) -> None:
    kb.learn(rng.uniform(64, 448, 4), rng.uniform(-40, 40, 3), jacobian=rng.normal(size=(4, 3)), vertical=rng.normal(size=4))


def _ms(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1000)
    return out


def bench_kb(n: int = 5000, seed: int = 0, saves: int = 600) -> dict:
    rng = np.random.default_rng(seed)
    kb = KnowledgeBase()
    for _ in range(400):  # a base as full as after a long campaign
        _grasp(kb, rng)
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
    out.update(bench_save(kb, rng, saves))
    return out


def bench_save(kb: KnowledgeBase, rng: np.random.Generator, saves: int) -> dict:
    """Save after each grasp as a grasp session does (the writer's lock held), then load."""
    out: dict = {}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "kb.json"
        kb.save(path)  # a new file: the snapshot
        writer = KnowledgeBase.open(path, lock=True)
        kinds, times, sizes = [], [], []
        for _ in range(saves):
            _grasp(writer, rng)
            t = time.perf_counter()
            writer.save()
            times.append((time.perf_counter() - t) * 1000)
            kinds.append(writer.file.last_write)
            sizes.append(path.stat().st_size)
        writer.close()
        appends = sorted(t for t, k in zip(times, kinds) if k == "append")
        compactions = [t for t, k in zip(times, kinds) if k == "compact"]
        state = KnowledgeBase.load(path).file.state
        out.update(save_ms=statistics.median(appends), save_p99_ms=appends[int(0.99 * (len(appends) - 1))],
                   save_max_ms=appends[-1], save_mean_ms=statistics.fmean(times), compactions=len(compactions),
                   compact_ms=statistics.median(compactions) if compactions else float("nan"), saves=saves,
                   file_kib=path.stat().st_size / 1024, file_max_kib=max(sizes) / 1024,
                   snapshot_kib=state.snapshot_bytes / 1024, journal_records=state.seq,
                   load_ms=statistics.median(_ms(lambda: KnowledgeBase.load(path), 30)))
        v1 = Path(d) / "kb-v1.json"
        out["v1_save_ms"] = statistics.median(_ms(lambda: _save_v1(writer, v1), 30))
        out["v1_file_kib"] = v1.stat().st_size / 1024
        out["v1_load_ms"] = statistics.median(_ms(lambda: KnowledgeBase.load(v1), 30))
    return out


def _save_v1(kb: KnowledgeBase, path: Path) -> None:
    """Version 1's save, for comparison: the whole base as JSON, temporary file, fsync, rename."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(json.dumps(kb.to_dict(), separators=(",", ":")).encode("utf-8"))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def bench_campaign(trials: int) -> dict:
    from tools.campaign.run import CampaignConfig, run_campaign

    res = run_campaign(CampaignConfig(trials=trials, strategies=("paper", "trial-and-error"), seed=9, workers=2), show_progress=False)
    single = run_campaign(CampaignConfig(trials=trials, strategies=("paper",), seed=9, workers=1), show_progress=False)
    return {"grasps_per_s_two_processes": res["grasps_per_second"], "grasps_per_s_one_strategy": single["grasps_per_second"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign-trials", type=int, default=60)
    ap.add_argument("--saves", type=int, default=600, help="saves to time (default 600)")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    k = bench_kb(saves=max(args.saves, 10))
    print(f"knowledge base ({k['filled']} of 6561 support points filled; load average {load0:.1f} -> {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores):")
    print(f"  recall, eq. (5):             {k['recall_us']:7.1f} us median   (target < 30 us)")
    print(f"  recall, directed:            {k['recall_directed_us']:7.1f} us median")
    print(f"  update, eqs. (6) + 4.3:      {k['update_us']:7.1f} us median   (target < 50 us)")
    print(f"  update with Jacobian and v:  {k['update_with_extras_us']:7.1f} us median")
    print(f"  save after a grasp (append): {k['save_ms']:7.2f} ms median, p99 {k['save_p99_ms']:.2f}, max {k['save_max_ms']:.2f}"
          f" over {k['saves'] - k['compactions']} saves   (target < 5 ms)")
    print(f"  compaction:                  {k['compact_ms']:7.2f} ms median, {k['compactions']} of {k['saves']} saves;"
          f" mean of all saves {k['save_mean_ms']:.2f} ms")
    print(f"  file:                        {k['file_kib']:7.0f} KiB (snapshot {k['snapshot_kib']:.0f} KiB + {k['journal_records']} "
          f"records; at most {k['file_max_kib']:.0f} KiB); load {k['load_ms']:.1f} ms median")
    print(f"  version 1 for comparison:    {k['v1_save_ms']:7.2f} ms median per save (whole base as JSON, fsync, rename),"
          f" {k['v1_file_kib']:.0f} KiB; load {k['v1_load_ms']:.1f} ms")
    if args.campaign_trials > 0:
        c = bench_campaign(args.campaign_trials)
        print("campaign, geometric cameras, arm through rvm2sim:// at 9600 baud (simulated):")
        print(f"  paper beside trial-and-error in 2 processes: {c['grasps_per_s_two_processes']:.1f} grasps/s of wall time")
        print(f"  one strategy in one process:                 {c['grasps_per_s_one_strategy']:.1f} grasps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
