"""Issue 22's acceptance: rendered campaigns with windows against whole images, side by side.

    python -m tools.bench.windows [--trials 200] [--seeds 1-3] [--scene FILE]

For each seed, in this one process and in turn, the same rendered campaign (paper,
``--vision learn``, through ``rvm2sim://``) renders only the windows the vision tracks
in, then whole images (``rvm2 campaign --full-frames``). Prints per path the grasps per
second of wall and CPU time over all seeds, the success rate and the median approach and
grasp errors (mm, against the twin's truth) as mean ± 95 % interval over the seeds (as
``rvm2 sweep`` reports), the images and pixels the renderer drew per grasp and the
windowed frames completed whole (a target lost in its window). Prints figures, no
pass/fail; the machine is shared, so the load average is printed with them.
"""

from __future__ import annotations

import argparse
import os

from tools.bench.speed import campaign
from tools.bench.learning import parse_seeds
from tools.sweep.report import interval

#: The figures averaged over seeds, with their format.
FIGURES = (("success", "{:.3f}"), ("approach_error_mm", "{:.3f}"), ("grasp_error_mm", "{:.3f}"))


def side_by_side(trials: int, seeds: list[int], scene: str | None) -> dict[str, list[dict]]:
    """Per path ("windows", "whole images"), one campaign's figures per seed."""
    runs: dict[str, list[dict]] = {"windows": [], "whole images": []}
    for seed in seeds:
        for name, windows in (("windows", True), ("whole images", False)):
            runs[name].append(campaign(trials, "rendered", fast=True, seed=seed, windows=windows, scene=scene))
    return runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="grasps per campaign (default 200)")
    ap.add_argument("--seeds", type=parse_seeds, default=[1, 2, 3], help="seeds, e.g. 1-3 (default 1-3)")
    ap.add_argument("--scene", help="scene file (default: the default scene)")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    runs = side_by_side(args.trials, args.seeds, args.scene)
    print(f"rendered campaigns, paper, {args.trials} trials x seeds {args.seeds}, {args.scene or 'default scene'}, "
          f"one process, windows and whole images in turn (load average {load0:.1f} -> {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores):")
    base = runs["whole images"]
    base_wall = sum(r["wall_s"] for r in base)
    base_cpu = sum(r["cpu_s"] for r in base)
    for name, rs in runs.items():
        n = args.trials * len(rs)
        wall, cpu = sum(r["wall_s"] for r in rs), sum(r["cpu_s"] for r in rs)
        figures = []
        for key, spec in FIGURES:
            m, h = interval([r[key] for r in rs])
            figures.append(f"{key} {spec.format(m)} ± {spec.format(h)}")
        images = sum(r["images_per_grasp"] for r in rs) / len(rs)
        pixels = sum(r["pixels_per_grasp"] for r in rs) / len(rs)
        print(f"  {name:<13} {n / wall:5.2f} grasps/s (x{base_wall / wall:.2f}), {n / cpu:5.2f}/cpu-s (x{base_cpu / cpu:.2f}); "
              + "; ".join(figures)
              + f"; {images:.1f} images, {pixels / 1e3:.0f} kpx a grasp; {sum(r['completions'] for r in rs)} completed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
