"""The shared grasp-session set-up and the one arm factory."""

from __future__ import annotations

import pytest

from kb.knowledge_base import Grid, KnowledgeBase
from kb.session import GraspSession, check_speed, open_knowledge_base
from movemaster.driver import MovemasterArm
from movemaster.errors import LimitError
from movemaster.model import RV_M1, RV_M2
from tests.kb_fakes import FakeArm, PinholeTurretCameras
from tools.arms import open_arm


def test_a_speed_above_the_cap_is_refused_before_anything_moves() -> None:
    import dataclasses

    arm = FakeArm(dataclasses.replace(RV_M2, max_speed_level=5))
    cams = PinholeTurretCameras(arm)
    with pytest.raises(LimitError, match="cap of 5"):
        GraspSession(arm, cams, speed=7)
    with pytest.raises(LimitError, match="outside 0..9"):
        check_speed(arm, 12)
    assert not arm.connected and not arm.homed and arm.motions == 0


def test_the_base_takes_the_observers_image_size_and_is_saved_after_learning(tmp_path) -> None:
    arm = FakeArm()
    cams = PinholeTurretCameras(arm, size=(640, 512))
    path = tmp_path / "kb.json"
    session = GraspSession(arm, cams, speed=5, kb_path=path)
    assert session.memory is not None and session.memory.stats()["support_points"] == Grid(64.0, (640, 512)).size
    session.start()
    assert arm.homed and arm.speed_level == 5
    out = session.grasp()
    assert out.final_error_px is not None and out.final_error_px <= 1.5, out.reason
    saved = KnowledgeBase.load(path)
    assert saved.n_events == 1 and saved.grid.image_size == (640, 512)
    session.to_ready()
    assert max(abs(a - b) for a, b in zip(arm.joints, session.ready)) <= 0.05
    moves = arm.motions
    session.to_ready()  # already there: no motion
    assert arm.motions == moves


def test_a_base_of_another_grid_is_refused(tmp_path) -> None:
    path = tmp_path / "kb.json"
    open_knowledge_base(None, (512, 512)).save(path)
    with pytest.raises(ValueError, match="grid"):
        open_knowledge_base(path, (640, 480))


def test_without_a_base_the_session_grasps_by_trial_and_error() -> None:
    arm = FakeArm()
    session = GraspSession(arm, PinholeTurretCameras(arm), speed=4, strategy="trial-and-error")
    session.start()
    out = session.grasp()
    assert session.memory is None and not out.used_kb and out.test_motions >= 3


def test_open_arm_picks_the_backend_by_name(tmp_path) -> None:
    arm = open_arm("rvm2sim://?model=RV-M1", RV_M1)
    assert isinstance(arm, MovemasterArm) and arm.model.name == "RV-M1"
    with arm:
        arm.home()
        assert arm.where().z > 0
    from sim_twin.twin.arm import TwinArm

    with open_arm("inprocess", RV_M2) as twin_arm:
        assert isinstance(twin_arm, TwinArm)
    with pytest.raises(ValueError, match="serial options"):
        open_arm("twin", RV_M2, verify=False)
    with pytest.raises(ValueError, match="port name"):
        open_arm("", RV_M2)
