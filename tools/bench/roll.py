"""Benchmark: how often the arm hides the marker from a camera, per wrist roll, at hover
poses on the twin's rendered frames (run: ``python -m tools.bench.roll [--scene FILE]``;
prints figures, no pass/fail).

The marker sits on the roll axis at the tool point, so the roll moves only the fingers
around it; a finger hides it when the fingers' line runs along a camera's line of
sight. For ``--poses`` random placements, the gripper vertical within 20 mm of the
object sideways and up to 60 mm above its grasp height, fingers fully open, each roll
of ROLLS is rendered in both cameras and the marker's hidden fraction measured against
its rasterised image-of-sphere outline (its segmentation pixels, the renderer's 0.93 of
the outline's count for a whole marker). This is what chose the servo's
``roll_turns_deg`` (kb.servo_config.ServoConfig) and the ready pose's roll.
"""

from __future__ import annotations

import argparse

import numpy as np

from sim_twin.twin import Twin
from sim_twin.twin.placement import grasp_height_mm, place_object_random, vertical_ik
from tools.bench.occlusion import outline_mask

ROLLS = (-90, -60, -30, 0, 30, 60, 90)
#: A whole marker's segmentation pixels per pixel of its analytic outline (renderer).
WHOLE_RATIO = 0.93
NEAR_MM, ABOVE_MM = 20.0, 60.0


def hidden_by_roll(scene: str | None, poses: int, seed: int) -> dict[int, list[float]]:
    """Per roll, the worse camera's hidden fraction at each pose."""
    rng = np.random.default_rng(seed)
    out: dict[int, list[float]] = {r: [] for r in ROLLS}
    with Twin(scene=scene, seed=seed) as twin:
        marker_id = twin.arm_id + ((twin.tool_link + 1) << 24)
        radius_m = twin.scene.marker.radius_mm * 1e-3
        twin._set_fingers(twin.geometry.open_half_gap_mm * 1e-3, reset=True)
        done = 0
        while done < poses:
            ox, oy = place_object_random(twin, rng)
            j = vertical_ik(twin.model, ox + rng.uniform(-NEAR_MM, NEAR_MM), oy + rng.uniform(-NEAR_MM, NEAR_MM),
                            grasp_height_mm(twin.scene) + rng.uniform(0.0, ABOVE_MM))
            if j is None:
                continue
            done += 1
            for r in ROLLS:
                q = list(j)
                q[4] = float(r)
                if not twin.model.within_limits(q):
                    continue
                twin.set_joints(q)
                g = twin.gripper_position_mm() * 1e-3
                worst = 0.0
                for c in (0, 1):
                    _, seg = twin.render_with_segmentation(c)
                    o = outline_mask(twin.cameras[c].sphere_outline(g, radius_m), seg.shape)
                    seen = float((seg == marker_id).sum())
                    worst = max(worst, 1.0 - seen / max(float(o.sum()) * WHOLE_RATIO, 1.0))
                out[r].append(worst)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=None, help="scene TOML (default: the built-in scene)")
    ap.add_argument("--poses", type=int, default=40)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args(argv)
    res = hidden_by_roll(args.scene, args.poses, args.seed)
    print(f"scene {args.scene or 'default'}: {args.poses} hover poses, fingers open; the worse camera's hidden fraction")
    print(f"{'roll':>5s} {'poses':>5s} {'>25 %':>6s} {'>46 %':>6s} {'median':>6s}")
    for r in ROLLS:
        v = np.array(res[r])
        print(f"{r:5d} {len(v):5d} {np.mean(v > 0.25):6.0%} {np.mean(v > 0.46):6.0%} {np.median(v):6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
