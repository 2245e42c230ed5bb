"""Evaluation on the twin: OpenCV triangulation with the true cameras against ground
truth, and the evaluator's figures."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sim_twin.twin import Twin  # noqa: E402
from sim_twin.twin.evaluation import Evaluator, triangulate  # noqa: E402
from sim_twin.twin.placement import hover_height_mm, vertical_ik  # noqa: E402
from sim_twin.twin.truth import ground_truth  # noqa: E402

#: What the campaign's figures may lose to triangulation (mm); OpenCV does far better.
TRIANGULATION_TOLERANCE_MM = 0.01


def _visible_points(twin: Twin, n: int, seed: int) -> list[np.ndarray]:
    """Random world points (m) around the turret's forward direction that both cameras see."""
    rng = np.random.default_rng(seed)
    waist = math.radians(twin.physical_joints()[0])
    out: list[np.ndarray] = []
    while len(out) < n:
        r, a = rng.uniform(200.0, 550.0), waist + math.radians(rng.uniform(-45.0, 45.0))
        p = np.array([r * math.sin(a), r * math.cos(a), rng.uniform(0.0, 250.0)]) * 1e-3
        if not any(cam.visibility(p[None])[0] for cam in twin.cameras):
            out.append(p)
    return out


def _check_against_truth(twin: Twin, seed: int) -> float:
    twin.rig.update()
    worst = 0.0
    for p in _visible_points(twin, 300, seed):
        uv = np.concatenate([cam.project(p[None])[0] for cam in twin.cameras])
        worst = max(worst, float(np.linalg.norm(triangulate(twin.cameras, uv) - p)) * 1e3)
    return worst


def test_triangulation_recovers_true_points_over_the_views() -> None:
    with Twin(seed=1) as twin:
        assert _check_against_truth(twin, seed=1) < TRIANGULATION_TOLERANCE_MM
        twin.set_joints(vertical_ik(twin.model, -200.0, 300.0, 120.0))  # the turret and its cameras turned
        assert _check_against_truth(twin, seed=2) < TRIANGULATION_TOLERANCE_MM


def test_triangulation_undistorts_a_strong_lens() -> None:
    with Twin(seed=2) as twin:
        for ev in ("camera1.k1=-0.25", "camera1.k2=0.08", "camera2.k1=-0.2", "camera2.p1=0.002", "camera2.cx+12"):
            twin.apply_event(ev)
        assert _check_against_truth(twin, seed=3) < TRIANGULATION_TOLERANCE_MM


def test_evaluator_measures_the_gripper_against_the_approach_target_and_the_grasp_point() -> None:
    with Twin(seed=3) as twin:
        x, y, z = twin.object_position_mm()
        twin.set_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))
        hover = hover_height_mm(twin.scene) - z  # the approach target: this far above the object's point
        evaluator = Evaluator(twin, SimpleNamespace(grasp_mm=30.0, hover_mm=hover, table_z_mm=0.0, finger_reach_mm=35.0,
                                                   table_clearance_mm=3.0))
        gt = ground_truth(twin)
        evaluator("approached", SimpleNamespace(approach_goal_px=list(gt.gripper.point())))
        assert evaluator.approach_error_mm == pytest.approx(0.0, abs=0.1)
        assert evaluator.hover_lateral_mm == pytest.approx(0.0, abs=0.1)
        evaluator("at_grasp", SimpleNamespace())
        want = np.linalg.norm(np.subtract(gt.gripper_mm, np.add(gt.object_mm, [0.0, 0.0, 30.0])))
        assert evaluator.grasp_error_mm == pytest.approx(want)
        evaluator.reset()
        assert (evaluator.approach_error_mm, evaluator.hover_lateral_mm, evaluator.grasp_error_mm) == (None, None, None)
