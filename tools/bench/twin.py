"""Benchmark of the PyBullet twin: rendered pairs/s, geometric observations/s, real-time factor.

Run: ``python -m tools.bench.twin`` (prints figures; no pass/fail). Targets on a 2-core
machine (issue 3): at least 15 rendered stereo pairs/s at 512x512 and 5,000 geometric
stereo observations/s. ``--lab`` adds the cost of each lab option (``docs/scene.md``)
and of ``sim_twin/scenes/realistic.toml``, in ms per image over the default scene.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

#: Targets of the issue.
TARGET_PAIRS_S = 15.0
TARGET_GEOMETRIC_S = 5000.0


def _poses(twin, n: int):  # type: ignore[no-untyped-def]
    import numpy as np

    from sim_twin.twin.placement import vertical_ik

    rng = np.random.default_rng(0)
    out = []
    while len(out) < n:
        r, a, z = rng.uniform(320, 450), math.radians(rng.uniform(-35, 35)), rng.uniform(50, 160)
        j = vertical_ik(twin.model, r * math.sin(a), r * math.cos(a), z)
        if j is not None:
            out.append(j)
    return out


def bench_render(twin, pairs: int) -> float:  # type: ignore[no-untyped-def]
    poses = _poses(twin, 8)
    twin.render(0)
    t0 = time.perf_counter()
    for k in range(pairs):
        twin.set_joints(poses[k % len(poses)])
        twin.render(0)
        twin.render(1)
    return pairs / (time.perf_counter() - t0)


def bench_geometric(twin, n: int) -> float:  # type: ignore[no-untyped-def]
    from sim_twin.twin import GeometricObserver

    obs = GeometricObserver(twin, seed=0)
    twin.set_joints(_poses(twin, 1)[0])
    obs.observe()
    t0 = time.perf_counter()
    for _ in range(n):
        obs.observe()
    return n / (time.perf_counter() - t0)


def bench_move(twin) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """(simulated seconds, real-time factor) of a large joint move at SP 4."""
    a, b = _poses(twin, 2)
    twin.set_joints(a)
    duration = twin.model.move_duration([y - x for x, y in zip(a, b)], 4)
    t0 = time.perf_counter()
    twin.move(a, b, duration)
    wall = time.perf_counter() - t0
    simulated = duration + twin.scene.physics.settle_s
    return simulated, simulated / wall


def _lab_variants():  # type: ignore[no-untyped-def]
    """(name, scene, render_table) of each lab option on the default scene, and the realistic scene."""
    from sim_twin.twin import load_scene
    from sim_twin.twin.scene import DEFAULT_SCENE_PATH

    base = load_scene()

    def on(section: str, **changes: object):  # type: ignore[no-untyped-def]
        return dataclasses.replace(base, **{section: dataclasses.replace(getattr(base, section), **changes)})

    return [
        ("default scene", base, False),
        ("light_level = 0.6", on("render", light_level=0.6), False),
        ("shadows, painted table", on("render", shadows=True), False),
        ("shadows, table rendered", on("render", shadows=True, paint_table=False), True),
        ("exposure_drift = 0.03", on("render", exposure_drift=0.03), False),
        ("defocus_px = 1", on("render", defocus_px=1.0), False),
        ("jpeg_quality = 75", on("render", jpeg_quality=75), False),
        ('texture = "wood"', on("table", texture="wood"), False),
        ("distractors: count = 4", on("distractors", count=4), False),
        ("realistic.toml", load_scene(DEFAULT_SCENE_PATH.parent / "realistic.toml"), False),
    ]


def bench_lab(pairs: int, rounds: int = 5) -> None:
    """Rendered pairs/s and ms per image of each lab option: the variants take turns
    (``rounds`` times, the best kept), so a load that comes and goes hits them alike."""
    from sim_twin.twin import Twin

    twins = [(name, Twin(scene=scene, seed=1, render_table=render_table)) for name, scene, render_table in _lab_variants()]
    best = dict.fromkeys((name for name, _ in twins), 0.0)
    try:
        for _ in range(rounds):
            for name, twin in twins:
                best[name] = max(best[name], bench_render(twin, pairs))
    finally:
        for _, twin in twins:
            twin.close()
    base_ms = 1e3 / best[twins[0][0]] / 2
    print(f"{'lab option':<28} {'pairs/s':>8} {'ms/image':>9} {'+ms/image':>10}")
    for name, rate in best.items():
        ms = 1e3 / rate / 2
        print(f"{name:<28} {rate:8.1f} {ms:9.1f} {ms - base_ms:+10.1f}")


def main(argv: list[str] | None = None) -> int:
    from sim_twin.twin import Twin, load_scene

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=60, help="rendered stereo pairs to time")
    p.add_argument("--observations", type=int, default=20000, help="geometric observations to time")
    p.add_argument("--lab", action="store_true", help="also time each lab option and the realistic scene")
    args = p.parse_args(argv)

    scene = load_scene()
    with Twin(scene=scene, seed=1) as twin:
        pairs = bench_render(twin, args.pairs)
        geo = bench_geometric(twin, args.observations)
        sim_s, rtf = bench_move(twin)
    plain = dataclasses.replace(scene, cameras=tuple(dataclasses.replace(c, distortion=(0.0,) * 5, pixel_noise=0.0)
                                                     for c in scene.cameras))
    with Twin(scene=plain, seed=1) as twin:
        pairs_plain = bench_render(twin, args.pairs)
    with Twin(scene=plain, seed=1, render_table=True) as twin:
        pairs_table = bench_render(twin, max(10, args.pairs // 3))

    w, h = scene.cameras[0].width, scene.cameras[0].height
    print(f"rendered stereo pairs/s at {w}x{h} (default scene: distortion remap, pixel noise): {pairs:7.1f}"
          f"   (target >= {TARGET_PAIRS_S:g})")
    print(f"rendered stereo pairs/s, no distortion, no noise:                        {pairs_plain:7.1f}")
    print(f"rendered stereo pairs/s, table rendered instead of painted:              {pairs_table:7.1f}")
    print(f"geometric stereo observations/s:                                          {geo:7.0f}"
          f"   (target >= {TARGET_GEOMETRIC_S:g})")
    print(f"real-time factor during a {sim_s:.2f} s move (physics at {scene.physics.rate_hz:g} Hz):        {rtf:7.1f}x")
    if args.lab:
        bench_lab(max(8, args.pairs // 4))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
