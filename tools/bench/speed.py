"""Campaign speed: grasps per second of wall time and where the time goes.

    python -m tools.bench.speed [--trials 60] [--rendered-trials 8] [--repeat 3] [--scene FILE]

One process, the ``paper`` strategy, the arm through ``rvm2sim://`` with the 9600-baud
wire time counted on the simulated clock (the campaign's default path), geometric and
rendered cameras; rendered twice, side by side: rendering only the windows the vision
tracks in (the default, issue 22) and whole images (``rvm2 campaign --full-frames``),
with the images and pixels the renderer drew per grasp. Each figure is the median of
``--repeat`` runs, with the twin's fast path (kinematic motions where nothing can touch,
``sim_twin.twin.freespace``) on and, beside it, off (every motion stepped at 240 Hz, as
before the fast path), plus the figures measured before the change (:data:`BEFORE`).
Then one run of each under cProfile,
split by what the time was spent on: physics (stepping, set-points, free-space checks),
rendering, vision, knowledge base, protocol (driver, line, drive unit) and the rest
(campaign, evaluation); a C function's time goes to the part that called it. Then the
knowledge base's save time (:mod:`tools.bench.kb`).

The machine is shared: the load average is printed with the figures, and CPU seconds
beside wall seconds (CPU time is what a busy machine does not inflate).
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tools import ROOT

#: Grasps/s of wall time before the fast path and the blended straight lines (commit
#: d9b6f16; medians of 3 runs of this bench's campaign alternating with the new code,
#: 60 geometric / 6 rendered trials, load average ~3 on 2 cores; 5.1 at load 1.1 for
#: ``rvm2 campaign --trials 100 --strategies paper --workers 1``).
BEFORE = {"geometric": 5.0, "rendered": 1.0, "rendered, whole": 1.0}

#: The profile's parts: (name, [(path part, function names or None for all)]); the
#: first match wins. Library and C functions count for the project code that called them.
PARTS: tuple[tuple[str, tuple[tuple[str, tuple[str, ...] | None], ...]], ...] = (
    ("rendering", (("sim_twin/twin/views.py", ("render",)), ("sim_twin/twin/cameras.py", ("render", "_setup_render")),
                   ("sim_twin/twin/effects.py", None), ("sim_twin/twin/lighting.py", None),
                   ("sim_twin/twin/tabletop.py", None), ("sim_twin/twin/sensor.py", None))),
    ("physics", (("sim_twin/twin/twin.py", None), ("sim_twin/twin/paths.py", None), ("sim_twin/twin/freespace.py", None),
                 ("sim_twin/twin/arm.py", None), ("sim_twin/twin/placement.py", None))),
    ("vision", (("vision/", None), ("sim_twin/twin/observer.py", None), ("sim_twin/twin/views.py", None),
                ("sim_twin/twin/cameras.py", None))),
    ("knowledge base", (("kb/", None),)),
    ("protocol", (("movemaster/", None), ("sim_twin/", None))),
)
OTHER = "campaign and the rest"


def _own_part(filename: str, func: str) -> str | None:
    """The part of a project function, or None for library and C functions."""
    path = filename.replace("\\", "/")
    if not path.startswith(str(ROOT)) or "/.venv/" in path or "site-packages" in path:
        return None
    for name, rules in PARTS:
        for needle, funcs in rules:
            if needle in path and (funcs is None or func in funcs):
                return name
    return OTHER


def profile_split(stats: pstats.Stats) -> dict[str, float]:
    """Seconds per part: each project function's own time to its part; a library or C
    function's own time shared among the parts of the project code that called it (by
    how much of it each caller took, followed up through library callers)."""
    raw: Any = stats.stats  # type: ignore[attr-defined]
    memo: dict[Any, dict[str, float]] = {}

    def parts_of(func: Any, seen: frozenset) -> dict[str, float]:
        if func in memo:
            return memo[func]
        own = _own_part(func[0], func[2])
        if own is not None:
            return {own: 1.0}
        callers = raw.get(func, (0, 0, 0.0, 0.0, {}))[4]
        weights = {c: (v[2] if isinstance(v, tuple) else 0.0) for c, v in callers.items() if c not in seen}
        total = sum(weights.values())
        if total <= 0:
            return {OTHER: 1.0}
        out: dict[str, float] = {}
        for c, w in weights.items():
            for part, frac in parts_of(c, seen | {func}).items():
                out[part] = out.get(part, 0.0) + frac * w / total
        memo[func] = out
        return out

    split: dict[str, float] = {}
    for func, (_cc, _nc, tt, _ct, _callers) in raw.items():
        for part, frac in parts_of(func, frozenset()).items():
            split[part] = split.get(part, 0.0) + tt * frac
    return split


def campaign(trials: int, cameras: str, *, fast: bool, seed: int = 3, windows: bool = True, scene: str | None = None) -> dict:
    """One single-strategy campaign in this process; grasps/s of wall and CPU time and,
    rendered, what the renderer drew per grasp. ``windows``: render only the vision's
    windows (False: whole images); ``scene``: a scene file (default: the default scene)."""
    from sim_twin.twin.scene import DEFAULT_SCENE_PATH, load_scene
    from tools.campaign.run import CampaignConfig, run_campaign

    base = Path(scene) if scene else DEFAULT_SCENE_PATH
    with tempfile.TemporaryDirectory(prefix="rvm2-bench-") as out:
        # The scene with its [physics] fast_path as asked (a scene that does not set it
        # gets the line appended, so the default's value is overridden either way).
        path = Path(out) / "scene.toml"
        text = base.read_text(encoding="utf-8")
        if "\nfast_path = true\n" in text:
            text = text.replace("\nfast_path = true\n", f"\nfast_path = {str(fast).lower()}\n")
        elif not fast:
            text += "\n[physics]\nfast_path = false\n"
        path.write_text(text, encoding="utf-8")
        if load_scene(path).physics.fast_path != fast:
            raise RuntimeError(f"{base}: cannot set [physics] fast_path = {str(fast).lower()} (no 'fast_path = true' line to change)")
        cfg = CampaignConfig(trials=trials, strategies=("paper",), seed=seed, workers=1, cameras=cameras, scene=str(path),
                             windows=windows)
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_campaign(cfg, out=str(Path(out) / "campaign"), show_progress=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = res["summary"]["strategies"]["paper"]["all"]
    drawn = res.get("rendering", {}).get("paper") or {}
    return {"wall_s": wall, "cpu_s": cpu, "per_wall_s": trials / wall, "per_cpu_s": trials / cpu,
            "success": s["success_rate"], "errors": res["errors"],
            "approach_error_mm": s.get("approach_error_mm_median"), "grasp_error_mm": s.get("grasp_error_mm_median"),
            "images_per_grasp": drawn.get("images_per_grasp", 0.0), "pixels_per_grasp": drawn.get("pixels_per_grasp", 0.0),
            "completions": drawn.get("completions", 0)}


FIGURES = ("wall_s", "cpu_s", "per_wall_s", "per_cpu_s", "success", "images_per_grasp", "pixels_per_grasp")


def median_of(fn: Callable[[], dict], repeat: int) -> dict:
    runs = [fn() for _ in range(repeat)]
    return {k: statistics.median(r[k] for r in runs) for k in FIGURES}


def profiled(trials: int, cameras: str, **kw: Any) -> tuple[dict[str, float], float]:
    prof = cProfile.Profile()
    prof.enable()
    t0 = time.perf_counter()
    campaign(trials, cameras, fast=True, **kw)
    wall = time.perf_counter() - t0
    prof.disable()
    return profile_split(pstats.Stats(prof)), wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=60, help="grasps per geometric run (default 60)")
    ap.add_argument("--rendered-trials", type=int, default=8, help="grasps per rendered run (default 8; 0: skip)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure, the median reported (default 3)")
    ap.add_argument("--scene", help="scene file (default: the default scene), e.g. sim_twin/scenes/realistic.toml")
    ap.add_argument("--no-kb", action="store_true", help="skip the knowledge base's save timing")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    # (label, cameras, trials, campaign keywords)
    modes: list[tuple[str, str, int, dict[str, Any]]] = [("geometric", "geometric", args.trials, {})]
    if args.rendered_trials > 0:
        modes += [("rendered", "rendered", args.rendered_trials, {"windows": True}),
                  ("rendered, whole", "rendered", args.rendered_trials, {"windows": False})]
    scene = {"scene": args.scene} if args.scene else {}
    print(f"campaign speed, one process, paper, rvm2sim:// with 9600-baud wire time, {args.scene or 'default scene'} "
          f"(median of {args.repeat} runs; load average {load0:.1f} on {os.cpu_count()} cores: the machine is shared, "
          "figures are noisy); rendered: only the vision's windows, and whole images (--full-frames) beside it:")
    print(f"  {'cameras':<16} {'fast path':>22} {'every step (off)':>22} {'before':>8}")
    got: dict[str, dict] = {}
    for label, cameras, trials, kw in modes:
        fast = got[label] = median_of(lambda: campaign(trials, cameras, fast=True, **kw, **scene), args.repeat)  # noqa: B023
        slow = median_of(lambda: campaign(trials, cameras, fast=False, **kw, **scene), args.repeat)  # noqa: B023
        before = BEFORE.get(label) if not args.scene else None
        print(f"  {label:<16} {fast['per_wall_s']:6.2f}/s ({fast['per_cpu_s']:5.2f}/cpu-s) "
              f"{slow['per_wall_s']:7.2f}/s ({slow['per_cpu_s']:5.2f}/cpu-s) "
              f"{'' if before is None else f'{before:6.1f}/s':>8}   grasps of wall (CPU) time, {trials} trials;"
              f" success {fast['success']:.0%} / {slow['success']:.0%}")
    if "rendered" in got:
        win, whole = got["rendered"], got["rendered, whole"]
        print(f"  rendered, windows against whole images: x{win['per_wall_s'] / whole['per_wall_s']:.2f} grasps/s of wall time, "
              f"x{win['per_cpu_s'] / whole['per_cpu_s']:.2f} of CPU time")
        for label in ("rendered", "rendered, whole"):
            g = got[label]
            print(f"  {label:<16} {g['images_per_grasp']:6.1f} images/grasp, {g['pixels_per_grasp'] / 1e3:8.0f} kpx/grasp "
                  f"({g['pixels_per_grasp'] / max(g['images_per_grasp'], 1e-9) / 1e3:5.1f} kpx/image; learning included)")
    for label, cameras, trials, kw in modes:
        split, wall = profiled(trials, cameras, **kw, **scene)
        total = sum(split.values())
        print(f"profile split, {label}, fast path, {trials} trials ({wall:.1f} s under cProfile):")
        for name in [p for p, _ in PARTS] + [OTHER]:
            sec = split.get(name, 0.0)
            print(f"  {name:<22} {sec:6.2f} s  {100 * sec / total:5.1f} %  {1e3 * sec / trials:6.1f} ms/grasp")
    if not args.no_kb:
        from tools.bench.kb import bench_kb

        k = bench_kb(saves=300)
        print(f"knowledge base save after a grasp: {k['save_ms']:.2f} ms median (append), p99 {k['save_p99_ms']:.2f} ms,"
              f" compaction {k['compact_ms']:.1f} ms in {k['compactions']} of {k['saves']} saves")
    print(f"load average now {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
