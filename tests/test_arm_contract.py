"""check_arm on every backend: rvm2sim://, the pseudo-terminal virtual port, a real arm.

Also checks that check_arm itself catches broken backends.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Iterator

import pytest

from movemaster.arm import Arm, JointVector, Pose
from movemaster.contract import check_arm
from movemaster.driver import MovemasterArm
from movemaster.errors import ControllerError, MovemasterError, NotConnectedError
from movemaster.model import RV_M1, RV_M2, get_model

sim_twin = pytest.importorskip("sim_twin", reason="the virtual controller (sim_twin) is not there yet")

URLS = {
    "sim-clock": ("rvm2sim://", RV_M2),
    "sim-clock-rv-m1": ("rvm2sim://?model=RV-M1", RV_M1),
    "real-clock-x50": ("rvm2sim://?clock=real&scale=50", RV_M2),
    "wire-9600-x20": ("rvm2sim://?clock=real&scale=20&wire=1", RV_M2),
}


@pytest.mark.parametrize("name", list(URLS))
def test_contract_over_the_url_handler(name: str) -> None:
    url, model = URLS[name]
    arm = MovemasterArm(url, model)
    check_arm(arm)
    assert not arm.connected


def test_contract_over_a_session_and_connect_does_not_move() -> None:
    from movemaster.clock import SimulatedClock

    name = f"contract-{uuid.uuid4().hex[:8]}"
    clock = SimulatedClock()
    controller = sim_twin.sessions.register(name, clock=clock)
    try:
        before, t0 = controller.joints, clock.now()
        arm = MovemasterArm(f"rvm2sim://?session={name}")
        arm.connect()
        assert controller.lines_received == 1  # the ER probe only
        assert not controller.homed
        assert controller.joints == before and clock.now() == t0  # nothing moved, no motion time
        arm.close()
        check_arm(MovemasterArm(f"rvm2sim://?session={name}"))
        assert controller.error_status == 0
    finally:
        sim_twin.sessions.unregister(name)


def test_contract_over_the_virtual_controller_a_program_builds_on_its_twin() -> None:
    from sim_twin.twin import Twin
    from tools.arms import open_arm

    twin = Twin(RV_M2, seed=1)
    try:
        arm = open_arm("rvm2sim://", twin.model, twin=twin, wire=True, name="contract")
        assert arm.transport.port == "rvm2sim://#contract"  # a label: no URL carries the controller
        check_arm(arm)
        assert not arm.connected
        with pytest.raises(NotConnectedError, match="closed"):  # closing the arm closed its controller
            arm.connect()
        for port, options in (("rvm2sim://?wire=1", {"twin": twin}), ("inprocess", {"wire": True}),
                              ("rvm2sim://", {"faults": sim_twin.FaultPlan(drop=0.1)})):
            with pytest.raises(ValueError):
                open_arm(port, twin.model, **options)
    finally:
        twin.close()


@pytest.fixture(params=["sim", "real-x50"])
def pty_path(request: pytest.FixtureRequest) -> Iterator[str]:
    pty_port = pytest.importorskip("sim_twin.pty_port", reason="sim_twin.pty_port is not there yet")
    from movemaster.clock import RealClock, SimulatedClock

    clock = SimulatedClock() if request.param == "sim" else RealClock(scale=50)
    controller = sim_twin.VirtualController(clock=clock)
    with pty_port.PtyPort(controller, close_controller=True) as port:
        yield port.path


def test_contract_over_the_pseudo_terminal(pty_path: str) -> None:
    arm = MovemasterArm(pty_path, reply_timeout=2.0)
    check_arm(arm)
    # reconnecting works although the pty refuses 7E2 on a second open
    arm2 = MovemasterArm(pty_path)
    arm2.connect()
    assert arm2.transport.fell_back or arm2.transport.framing.bytesize == 7
    assert arm2.error_status() == 0
    arm2.close()


# -- faults the virtual controller injects, seen through the driver ------------------------------
def test_error_mode_one_is_fatal() -> None:
    arm = MovemasterArm("rvm2sim://?errmode1=1")
    arm.connect()
    assert arm.status_on_connect == 1
    with pytest.raises(ControllerError) as info:
        arm.home()
    assert info.value.fatal
    arm.close()


def test_a_vanishing_port_is_not_connected() -> None:
    arm = MovemasterArm("rvm2sim://?vanish_after=12")
    arm.connect()
    arm.home()
    with pytest.raises(NotConnectedError):
        for _ in range(20):
            arm.move_joints((1, 0, 0, 0, 0))
    arm.close()
    assert not arm.connected


#: Homing attempts through the lossy line before the test fails (each seed homes at the first).
HOME_TRIES = 10


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_lossy_line_never_makes_the_arm_move_twice(seed: int, caplog: pytest.LogCaptureFixture) -> None:
    """Replies lost or garbled at random: read-outs are asked again (or errors raised), no
    MJ is ever repeated, and whenever the driver still claims to know the joints, they
    are the controller's."""
    name = f"lossy-{uuid.uuid4().hex[:8]}"
    faults = sim_twin.FaultPlan(drop=0.01, garble=0.01, seed=seed)
    controller = sim_twin.sessions.register(name, faults=faults)
    try:
        arm = MovemasterArm(f"rvm2sim://?session={name}", reply_timeout=0.05, probe=False)
        arm.connect()
        for _ in range(HOME_TRIES):  # home through the noise (the seeds home at the first try; the noise is seeded)
            try:
                arm.home()
                break
            except MovemasterError:
                continue
        assert arm.homed, f"could not home through the noise with seed {seed} in {HOME_TRIES} tries"
        waist0 = controller.joints[0]
        calls = errors = 0
        for _ in range(25):
            calls += 1
            try:
                arm.move_joints((1.0, 0.0, 0.0, 0.0, 0.0))
            except MovemasterError:
                errors += 1
            executed = round(controller.joints[0] - waist0, 1)
            assert executed <= calls, f"the controller moved {executed} times for {calls} requests"
            if not arm.homed:
                break
            assert arm.joints == pytest.approx(controller.joints, abs=0.051), (arm.joints, controller.joints)
        asked_again = sum("asking again" in r.getMessage() for r in caplog.records)
        assert errors + asked_again > 0, "the fault plan injected no fault: the test proves nothing"
        arm.close()
    finally:
        sim_twin.sessions.unregister(name)


# -- real arm ----------------------------------------------------------------------------------------
@pytest.mark.realport
@pytest.mark.skipif(not os.environ.get("RVM2_PORT"), reason="set RVM2_PORT to a port with a real RV-M2 to run")
def test_contract_on_a_real_arm() -> None:
    model = get_model(os.environ.get("RVM2_MODEL") or None)
    check_arm(MovemasterArm(os.environ["RVM2_PORT"], model))


# -- check_arm catches broken backends ------------------------------------------------------------------
class MemoryArm(Arm):
    """A perfect in-memory backend."""

    def __init__(self) -> None:
        super().__init__(RV_M2)
        self.state: JointVector = RV_M2.nest_joints_deg  # type: ignore[assignment]
        self.status = 0

    def _do_connect(self) -> None: ...
    def _do_close(self) -> None: ...
    def _do_home(self) -> None:
        self.state = self.model.nest_joints_deg  # type: ignore[assignment]

    def _do_move_joints(self, delta: JointVector, target: JointVector) -> None:
        self.state = target

    def _do_move_pose(self, pose: Pose, target: JointVector) -> None:
        self.state = target

    def _do_move_straight(self, delta_xyz, target: JointVector) -> None:
        self.state = target

    def _do_gripper(self, open_: bool) -> None: ...
    def _do_grip_force(self, start: int, retained: int, start_time: int) -> None: ...
    def _do_speed(self, level: int, high_accel: bool) -> None: ...
    def _do_tool_length(self, mm: float) -> None: ...
    def _do_where(self) -> Pose:
        return Pose(*self.model.forward(self.state))

    def _do_error_status(self) -> int:
        return self.status

    def _do_reset(self) -> None:
        self.status = 0


def test_check_arm_passes_a_correct_backend() -> None:
    check_arm(MemoryArm())


class StuckArm(MemoryArm):
    def _do_move_joints(self, delta: JointVector, target: JointVector) -> None:
        pass  # claims to move, does not


class MovesOnConnect(MemoryArm):
    """Drifts whenever it is touched: connecting again changes where() too."""

    def _do_where(self) -> Pose:
        pose = super()._do_where()
        self.state = tuple(v + 1 for v in self.state)  # type: ignore[assignment]
        return pose


class SticksInErrorMode(MemoryArm):
    def _do_home(self) -> None:
        super()._do_home()
        self.status = 2


class LeakyClose(MemoryArm):
    def close(self) -> None:  # forgets to disconnect
        pass


@pytest.mark.parametrize(
    ("arm", "message"),
    [
        (StuckArm(), r"after move_joints\(\)"),
        (MovesOnConnect(), r"connect\(\) moved the arm"),
        (SticksInErrorMode(), r"error_status\(\) is 2 after home"),
        (LeakyClose(), r"connected is True after close\(\)"),
    ],
    ids=["stuck", "moves-on-connect", "error-mode", "leaky-close"],
)
def test_check_arm_catches_a_broken_backend(arm: Arm, message: str) -> None:
    with pytest.raises(AssertionError, match=message):
        check_arm(arm)


def test_check_arm_refuses_a_homed_arm() -> None:
    arm = MemoryArm()
    arm.connect()
    arm.home()
    with pytest.raises(AssertionError, match="fresh arm"):
        check_arm(arm)


def test_a_slow_move_in_real_time_outlasts_the_reply_timeout() -> None:
    """At SP 0 a 10 degree waist move takes ~0.8 s; the reply timeout is 0.2 s."""
    arm = MovemasterArm("rvm2sim://?clock=real", reply_timeout=0.2)
    with arm:
        arm.home()
        arm.set_speed(0)
        expected = RV_M2.move_duration((10, 0, 0, 0, 0), 0)
        assert expected > 3 * arm.transport.reply_timeout
        t0 = time.monotonic()
        arm.move_joints((10.0, 0.0, 0.0, 0.0, 0.0))
        elapsed = time.monotonic() - t0
        assert elapsed >= 0.9 * expected
        assert arm.joints[0] == 10.0
