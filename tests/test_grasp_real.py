"""The real-arm path: MovemasterArm over a serial URL and two frame sources through the
vision pipeline, as ``rvm2 grasp`` runs it (here the drive unit is the virtual one with
the twin behind it, and the frames are the twin's rendered cameras)."""

from __future__ import annotations

import cv2
import numpy as np

from kb.knowledge_base import KnowledgeBase
from movemaster.clock import SimulatedClock
from movemaster.driver import MovemasterArm
from movemaster.sessionlog import read_log
from sim_twin import sessions
from sim_twin.twin import Twin
from sim_twin.twin.arm import TwinBackend
from sim_twin.twin.observer import TwinCameraSource
from sim_twin.twin.placement import random_object_position
from tools.cli import main as rvm2
from tools.realarm.grasp import run_grasps
from vision import synthetic
from vision.pipeline import VisionObserver


def test_real_arm_code_path_grasps_and_learns(tmp_path):
    clock = SimulatedClock()
    twin = Twin(clock=clock, seed=11)
    sessions.register("real-path", backend=TwinBackend(twin), clock=clock, model=twin.model, wire=True, replace=True)
    rng = np.random.default_rng(3)
    kb_path = tmp_path / "kb.json"
    try:
        observer = VisionObserver.from_sources(TwinCameraSource(twin, 0), TwinCameraSource(twin, 1))
        with MovemasterArm("rvm2sim://?session=real-path", twin.model) as arm, observer:
            def place(i: int) -> bool:
                twin.place_object(*random_object_position(twin, rng))
                return True

            outs = run_grasps(arm, observer, kb_path, 3, before_each=place)
            held = [o.held_in_images for o in outs]
    finally:
        sessions.unregister("real-path")
        twin.close()
    assert sum(o.success for o in outs) >= 2, [o.reason for o in outs]
    assert all(h for h, o in zip(held, outs) if o.success)  # judged from the images alone
    kb = KnowledgeBase.load(kb_path)
    assert kb.n_events >= 2 and kb.n_filled >= 16


def test_cli_grasp_with_still_images_fails_cleanly(tmp_path, capsys):
    for cam in ("a", "b"):
        d = tmp_path / cam
        d.mkdir()
        img, _ = synthetic.scene(gripper=(250.0, 150.0, 8.0), obj=(260.0, 300.0, 14.0, 20.0))
        for k in range(400):  # still pictures: the arm moves, the images do not
            cv2.imwrite(str(d / f"{k:04d}.png"), img)
    code = rvm2(["grasp", "rvm2sim://", "--camera", str(tmp_path / "a"), "--camera", str(tmp_path / "b"), "--kb", str(tmp_path / "kb.json"), "--yes", "--trials", "1",
                 "--log", str(tmp_path / "grasp.jsonl")])
    out = capsys.readouterr().out
    assert code == 0 and "grasp 1: failed:" in out and "0 of 1 grasps succeeded" in out
    assert not (tmp_path / "kb.json").exists()  # nothing was learned from a failed approach
    assert any(r.get("line") == "NT" for r in read_log(tmp_path / "grasp.jsonl"))  # the session's lines are kept


def test_a_vanishing_port_stops_the_session_and_keeps_the_base(tmp_path):
    import pytest

    from movemaster.errors import NotConnectedError
    from sim_twin.controller import FaultPlan
    from sim_twin.twin.observer import GeometricObserver

    clock = SimulatedClock()
    twin = Twin(clock=clock, seed=12)
    # Enough commands for two or three grasps, then the port disappears.
    sessions.register("vanish", backend=TwinBackend(twin), clock=clock, model=twin.model, faults=FaultPlan(vanish_after=160), replace=True)
    rng = np.random.default_rng(5)
    kb_path = tmp_path / "kb.json"
    done = []
    try:
        arm = MovemasterArm("rvm2sim://?session=vanish", twin.model)
        arm.connect()
        with pytest.raises(NotConnectedError):
            run_grasps(arm, GeometricObserver(twin, seed=1), kb_path, 20,
                       before_each=lambda i: twin.place_object(*random_object_position(twin, rng)) or True,
                       report=lambda i, o: done.append(o))
    finally:
        sessions.unregister("vanish")
        twin.close()
    assert 1 <= len(done) < 20
    kb = KnowledgeBase.load(kb_path)  # intact: saved atomically after every update
    assert kb.n_events == sum(o.final_error_px is not None and o.final_error_px <= 1.5 for o in done)
