"""Benchmark of the recordings (prints figures; no pass/fail).

    python -m tools.bench.export [--trials 20] [--out results/bench-export] [--reuse]

Runs a rendered campaign of ``--trials`` grasps with every grasp recorded
(``--record --keep all --log``), then ``rvm2 export`` of it to MCAP, and prints: the
campaign's wall time, the MCAP's size in all and per grasp, the export's time, the time
to read every message back and decode it, and each kept video's codec and size. The
folder is kept (``--out``) so the file can be opened in Rerun or Foxglove; ``--reuse``
exports an existing campaign there instead of running it again.

The machine is shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import Counter
from pathlib import Path

from tools.campaign.run import CampaignConfig, run_campaign
from tools.export import export
from tools.export.mcapfile import read_mcap


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.export", description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20, help="rendered grasps (default 20)")
    ap.add_argument("--out", default="results/bench-export", help="folder for the campaign, its recording and the MCAP")
    ap.add_argument("--seed", type=int, default=1, help="the campaign's seed (default 1)")
    ap.add_argument("--reuse", action="store_true", help="export the campaign already in --out")
    args = ap.parse_args(argv)
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    if not args.reuse:
        cfg = CampaignConfig(trials=args.trials, strategies=("paper",), seed=args.seed, cameras="rendered", workers=1,
                             record=str(root / "record"), keep="all", log=str(root / "lines.jsonl"))
        t0 = time.perf_counter()
        res = run_campaign(cfg, out=root / "run", fresh=True, show_progress=False)
        wall = time.perf_counter() - t0
        ok = sum(r.success for r in res["records"])
        print(f"campaign: {len(res['records'])} rendered grasps ({ok} grasped) recorded in {wall:.1f} s "
              f"({len(res['records']) / wall:.2f} grasps/s)")
    mcap = root / "campaign.mcap"
    t0 = time.perf_counter()
    got, stats = export(str(root / "run"), str(mcap), logs=[str(root / "lines.jsonl")])
    t_export = time.perf_counter() - t0
    print(f"export: {stats.messages} messages on {len(stats.topics)} topics, {got.grasps} grasps, "
          f"{stats.bytes / 1e6:.2f} MB ({stats.bytes / 1e6 / max(got.grasps, 1):.2f} MB per grasp) in {t_export:.2f} s")
    t0 = time.perf_counter()
    counts = Counter(m.topic for m in read_mcap(mcap))
    print(f"read back and decoded {sum(counts.values())} messages in {time.perf_counter() - t0:.2f} s")
    videos = sorted((root / "record").glob("*.mp4"))
    if videos:
        try:
            import av

            codecs = Counter()
            for v in videos:
                with av.open(str(v)) as c:
                    codecs[c.streams.video[0].codec_context.name] += 1
            sizes = [v.stat().st_size for v in videos]
            print(f"videos: {len(videos)} ({dict(codecs)}), {sum(sizes) / len(sizes) / 1e3:.0f} kB each on average")
        except ImportError:
            print(f"videos: {len(videos)} (PyAV not installed: codecs not read)")
    print(f"kept in {root}: open {mcap} with rerun or Foxglove")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
