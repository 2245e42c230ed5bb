"""The controller's observer tells the vision when the waist turned the cameras round the
object (its size in the images changes with its distance from them)."""

from __future__ import annotations

from vision.contract import check_observer
from vision.observation import Observation, Observer, TargetPoint

from kb.turret import TurretObserver
from movemaster.model import RV_M2

SEEN = TargetPoint(((100.0, 200.0), (300.0, 210.0)))
HIDDEN = TargetPoint(((100.0, 200.0), None), ("", "partially occluded"))


class Inner(Observer):
    """Scripted object sightings; records the hints it is given, in order."""

    def __init__(self, objects: list[TargetPoint]) -> None:
        self.objects = objects
        self.calls: list[tuple] = []

    @property
    def image_size(self):
        return (512, 512)

    def observe(self) -> Observation:
        k = sum(1 for c in self.calls if c[0] == "observe")
        self.calls.append(("observe",))
        return Observation(SEEN, self.objects[min(k, len(self.objects) - 1)], (0.0, 0.0), (512, 512))

    def depth_changed(self, target: str) -> None:
        self.calls.append(("depth", target))

    def predict(self, target, uv) -> None:
        self.calls.append(("predict", target, tuple(uv)))

    def reset(self) -> None:
        self.calls.append(("reset",))


class Waist:
    model = RV_M2

    def __init__(self) -> None:
        self.joints = RV_M2.inverse_vertical(0.0, 400.0, 150.0)

    def turn(self, deg: float) -> None:
        self.joints = (self.joints[0] + deg, *self.joints[1:])

    def lift(self, mm: float) -> None:
        x, y, z, _, _ = RV_M2.forward(self.joints)
        self.joints = RV_M2.inverse_vertical(x, y, z + mm)


def test_a_waist_turn_since_the_object_was_seen_is_told_before_the_next_look() -> None:
    inner, arm = Inner([SEEN, HIDDEN, HIDDEN, SEEN]), Waist()
    obs = TurretObserver(inner, arm)
    obs.observe()  # seen at waist 0
    arm.turn(2.0)
    obs.observe()  # 2 degrees: nothing said (hidden, so the sighting stays at 0)
    arm.turn(2.0)
    obs.observe()  # 4 degrees from the last sighting: said
    obs.observe()  # still 4 from it (seen now): said again
    obs.observe()  # seen here: nothing
    kinds = [c[0] if c[0] != "depth" else f"depth:{c[1]}" for c in inner.calls]
    assert kinds == ["observe", "observe", "depth:object", "observe", "depth:object", "observe", "observe"]


def test_a_long_tool_motion_since_the_marker_was_seen_is_told_before_the_next_look() -> None:
    inner, arm = Inner([SEEN]), Waist()
    obs = TurretObserver(inner, arm)
    obs.observe()
    arm.turn(20.0)  # the marker turns with the cameras: no change of its distance
    obs.observe()
    assert ("depth", "gripper") not in inner.calls
    arm.lift(30.0)
    obs.observe()  # a servo step's length: nothing said
    assert ("depth", "gripper") not in inner.calls
    arm.lift(80.0)  # a lift to look past the hand
    obs.observe()
    assert inner.calls[-2:] == [("depth", "gripper"), ("observe",)]


def test_a_reset_forgets_the_sighting_and_hints_pass_through() -> None:
    inner, arm = Inner([SEEN]), Waist()
    obs = TurretObserver(inner, arm)
    obs.observe()
    obs.reset()
    arm.turn(30.0)
    obs.observe()  # a new grasp: no sighting to compare with
    obs.predict("gripper", [(1.0, 2.0), None])
    assert ("depth", "object") not in inner.calls
    assert ("predict", "gripper", ((1.0, 2.0), None)) in inner.calls
    check_observer(TurretObserver(Inner([SEEN, HIDDEN]), arm))
