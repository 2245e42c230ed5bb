"""TwinArm (the Arm interface in-process) and TwinBackend (behind the virtual controller)."""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest

from movemaster import contract, driver
from movemaster.arm import Pose
from movemaster.clock import RealClock, SimulatedClock
from movemaster.model import RV_M1, RV_M2, RobotModel

pytest.importorskip("pybullet")

from sim_twin import sessions  # noqa: E402
from sim_twin.twin import GeometricObserver, Twin, TwinArm, TwinBackend, twin_backend_factory  # noqa: E402
from sim_twin.twin.placement import hover_height_mm  # noqa: E402


@pytest.mark.parametrize("model", [RV_M2, RV_M1], ids=lambda m: m.name)
def test_twin_arm_passes_the_arm_contract(model: RobotModel) -> None:
    arm = TwinArm(model=model, seed=1)
    contract.check_arm(arm)
    assert not arm.connected and arm.twin.client is None  # an arm that built its twin closes it


def test_motions_take_their_duration_on_the_simulated_clock() -> None:
    clock = SimulatedClock()
    with Twin(seed=2, clock=clock) as twin:
        arm = TwinArm(twin)
        arm.connect()
        assert clock.now() == 0.0 and twin.sim_time == 0.0  # connecting moves nothing
        arm.home()
        arm.set_speed(6)
        t0 = clock.now()
        delta = (20.0, -10.0, 15.0, -5.0, 30.0)
        arm.move_joints(delta)
        assert clock.now() - t0 == pytest.approx(RV_M2.move_duration(delta, 6), abs=1e-9)
        assert np.allclose(twin.physical_joints(), arm.joints, atol=0.01)
        t1 = clock.now()
        arm.close_gripper()
        assert clock.now() - t1 == pytest.approx(RV_M2.gripper_seconds)
        assert arm.where() == Pose(*(round(v, 1) + 0.0 for v in RV_M2.forward(arm.joints)))
        # The observer shares the clock and adds the frame time of a stereo pair.
        t2 = clock.now()
        GeometricObserver(twin).observe()
        assert clock.now() - t2 == pytest.approx(twin.scene.timing.frame_time_s + twin.scene.timing.processing_time_s)
        arm.close()
        assert twin.client is not None  # a shared twin stays open


def test_motions_really_take_their_time_on_a_scaled_real_clock() -> None:
    clock = RealClock(scale=10.0)
    with Twin(seed=3, clock=clock) as twin:
        arm = TwinArm(twin)
        arm.connect()
        arm.home()
        delta = (40.0, 0.0, 0.0, 0.0, 0.0)
        duration = RV_M2.move_duration(delta, arm.speed_level)
        t0, w0 = clock.now(), time.monotonic()
        arm.move_joints(delta)
        assert clock.now() - t0 >= duration - 1e-3
        wall = time.monotonic() - w0
        assert duration / 10.0 * 0.9 <= wall <= duration / 10.0 + 0.5


def test_grasp_and_lift_through_the_arm_interface() -> None:
    with Twin(seed=4) as twin:
        arm = TwinArm(twin)
        arm.connect()
        arm.home()
        x, y, _ = twin.object_position_mm()
        arm.move_pose(Pose(x, y, hover_height_mm(twin.scene), -90.0, 0.0))
        arm.open_gripper()
        arm.move_straight(0.0, 0.0, -twin.scene.grasp.hover_mm)
        arm.close_gripper()
        arm.move_vertical(0.0, 8.0, 0.0)  # shoulder up, wrist keeps the gripper vertical
        assert twin.object_held()
        assert twin.object_lifted()
        assert twin.object_position_mm()[2] > twin.scene.object.height_mm / 2 + 30.0


def test_backend_moves_the_twin_without_touching_a_simulated_clock() -> None:
    clock = SimulatedClock()
    with Twin(seed=5, clock=clock) as twin:
        backend = TwinBackend(twin)
        nest = tuple(RV_M2.nest_joints_deg)
        backend.home(nest)  # type: ignore[arg-type]
        target = (10.0, 80.0, -85.0, -85.0, 5.0)
        backend.move(nest, target, 0.8)  # type: ignore[arg-type]
        assert clock.now() == 0.0  # the emulator owns the simulated clock
        assert np.allclose(twin.physical_joints(), target, atol=0.01)
        assert twin.sim_time >= 0.8
        backend.gripper(False, 0.5)
        assert max(twin.finger_positions_mm()) < twin.geometry.closed_half_gap_mm + 0.5
        backend.close()
        assert twin.client is not None  # not owned


def test_driver_moves_the_twin_through_the_virtual_controller() -> None:
    clock = SimulatedClock()
    with Twin(seed=6, clock=clock) as twin:
        name = f"twin-{uuid.uuid4().hex[:8]}"
        sessions.register(name, backend=TwinBackend(twin), clock=clock)
        try:
            arm = driver.MovemasterArm(f"rvm2sim://?session={name}")
            arm.connect()
            arm.home()
            x, y, _ = twin.object_position_mm()
            arm.move_pose(Pose(x, y, hover_height_mm(twin.scene), -90.0, 0.0))
            assert np.linalg.norm(twin.gripper_position_mm() - (x, y, hover_height_mm(twin.scene))) < 0.5
            assert clock.now() > 0.5  # the emulator advanced the shared clock by the motions
            twin.apply_event("joint.elbow+3")  # a mechanical change: WH does not see it
            assert arm.where().distance_mm(Pose(x, y, hover_height_mm(twin.scene), -90.0, 0.0)) < 0.2
            assert np.linalg.norm(twin.gripper_position_mm() - (x, y, hover_height_mm(twin.scene))) > 5.0
            arm.close()
        finally:
            sessions.unregister(name)


def test_twin_factory_is_registered_for_rvm2sim_twin_urls() -> None:
    assert sessions.backend_factory("twin") is twin_backend_factory
    backend = sessions.make_backend("twin", RV_M1, SimulatedClock())
    try:
        assert isinstance(backend, TwinBackend) and backend.model is RV_M1
    finally:
        backend.close()
    assert backend.twin.client is None
