"""Benchmark of appearance learning (run: ``python -m tools.bench.learning``).

For each scene and seed: the twin's rendered cameras, the object at the campaign's
learning placement, the learning motions from the ready pose
(:func:`tools.vision_learning.learn_with`), then a check of what was learned: at
``--checks`` new placements, the arm at the ready pose and hovering over the object,
the vision (with the learned colours only) must see both targets in both images within
``TOLERANCE_PX`` of the twin's ground truth. The check uses the ground truth; the learner
never does.

Prints per scene: learned and right, learned but wrong (a target missed or another thing
taken for it), refused (and why, by error type), the learning cost, and the time.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from kb.controller import ready_joints
from movemaster.clock import SimulatedClock
from sim_twin.twin import Twin
from sim_twin.twin.observer import TwinCameraSource
from sim_twin.twin.placement import random_object_position
from sim_twin.twin.truth import ground_truth
from tools.arms import open_arm
from tools.campaign.run import LEARNING_PLACEMENT
from tools.vision_learning import learn_with, learning_spot
from vision.appearance import LearningError
from vision.pipeline import VisionObserver

log = logging.getLogger(__name__)


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``1-10``, ``1,4,7`` or both (``1-3,9``)."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out

#: A detection within this of the ground truth (px, either camera) is right: the
#: object's blob centroid and its true image point differ by a few px on a cylinder.
TOLERANCE_PX = 8.0
#: The check's hover: this far above the object's top (mm).
HOVER_MM = 60.0
DEFAULT_SCENES = ("default", "sim_twin/scenes/heldout-colours.toml", "sim_twin/scenes/heldout-colour-cast.toml",
                  "sim_twin/scenes/heldout-lab-colours.toml", "sim_twin/scenes/heldout-realistic.toml")


@dataclass
class Result:
    scene: str
    seed: int
    verdict: str  # "right", "wrong", "refused"
    detail: str
    motions: int = 0
    seconds: float = 0.0


def _misses(observer: VisionObserver, twin: Twin) -> list[str]:
    """What the learned vision gets wrong now, against the twin's truth."""
    obs = observer.observe()
    truth = ground_truth(twin)
    wrong = []
    for name, seen, true in (("gripper", obs.gripper, truth.gripper_blob_uv), ("object", obs.object, truth.object.uv)):
        for cam in (0, 1):
            if true[cam] is None:
                continue
            got = seen.uv[cam]
            if got is None:
                wrong.append(f"{name} not seen in camera {cam + 1} ({seen.reasons[cam]})")
            elif math.dist(got, true[cam]) > TOLERANCE_PX:
                wrong.append(f"{name} {math.dist(got, true[cam]):.0f} px off in camera {cam + 1}")
    return wrong


def run_one(scene: str, seed: int, checks: int, speed: int) -> Result:
    clock = SimulatedClock()
    with Twin(None, None if scene == "default" else scene, clock=clock, seed=seed) as twin, \
            open_arm("inprocess", twin.model, twin=twin) as arm, \
            VisionObserver.from_sources(TwinCameraSource(twin, 0), TwinCameraSource(twin, 1)) as observer:
        arm.home()
        arm.set_speed(speed)
        ready = ready_joints(arm.model)
        arm.move_to_joints(ready)
        twin.place_object(*learning_spot(twin, [seed, LEARNING_PLACEMENT]))
        try:
            learned, cost = learn_with(arm, observer, clock=clock)
        except LearningError as exc:
            return Result(scene, seed, "refused", f"{type(exc).__name__}: {exc}")
        rng = np.random.default_rng([seed, 99])
        wrong: list[str] = []
        for _ in range(checks):
            arm.move_to_joints(ready)
            twin.place_object(*random_object_position(twin, rng))
            observer.reset()
            wrong += [f"ready: {w}" for w in _misses(observer, twin)]
            x, y, z = ground_truth(twin).object_mm
            arm.move_to_joints(ready_joints(arm.model, (x, y, z + HOVER_MM)))
            observer.reset()
            wrong += [f"hover: {w}" for w in _misses(observer, twin)]
        arm.move_to_joints(ready)
        return Result(scene, seed, "wrong" if wrong else "right", "; ".join(wrong[:3]), cost.motions, cost.seconds)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.learning", description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", action="append", help="scene TOML (repeatable; 'default' the built-in); default: "
                   + ", ".join(DEFAULT_SCENES))
    p.add_argument("--seeds", default="1-10", help="seeds, e.g. 1-10 or 1,4,7 (default 1-10)")
    p.add_argument("--checks", type=int, default=2, help="placements checked after learning (default 2)")
    p.add_argument("--speed", type=int, default=5, help="SP level of the learning motions (default 5)")
    p.add_argument("--show", action="store_true", help="print every run, not only the ones that went wrong")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    seeds = parse_seeds(args.seeds)
    for scene in args.scene or DEFAULT_SCENES:
        t0 = time.perf_counter()
        results = [run_one(scene, s, args.checks, args.speed) for s in seeds]
        counts = collections.Counter(r.verdict for r in results)
        learned = [r for r in results if r.verdict != "refused"]
        cost = (f"; cost up to {max(r.motions for r in learned)} motions, {max(r.seconds for r in learned):.1f} s"
                if learned else "")
        print(f"{scene}: right {counts['right']}/{len(results)}, wrong {counts['wrong']}, refused {counts['refused']}"
              f"{cost} ({time.perf_counter() - t0:.0f} s)")
        for r in results:
            if args.show or r.verdict != "right":
                print(f"  seed {r.seed}: {r.verdict}: {r.detail}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
