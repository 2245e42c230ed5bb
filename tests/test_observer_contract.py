"""check_observer on every observer: the twin's geometric cameras, the vision pipeline on
rendered twin frames and on a replayed recording of them.

Also checks that check_observer itself catches broken observers (these need no twin).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from vision.contract import check_observer
from vision.observation import Observation, Observer, TargetPoint

SIZE = (512, 512)
GOOD = TargetPoint(((100.0, 200.0), (300.5, 211.25)))
WITH_SIGMA = TargetPoint(((100.0, 200.0), (300.5, 211.25)), sigma=(0.1, 0.25))
HIDDEN = TargetPoint(((100.0, 200.0), None), ("", "occluded by the forearm"), (None, (301.0, 210.0)))


class Scripted(Observer):
    """Observations from a list (the last one repeats), with counters."""

    def __init__(self, targets: list[tuple[TargetPoint, TargetPoint]] | None = None, *, size=SIZE,
                 observation_size=None, times: list[float] | None = None) -> None:
        self.targets = targets or [(GOOD, HIDDEN)]
        self.size = size
        self.observation_size = observation_size or size
        self.times = times
        self.count = self.resets = self.closes = 0

    @property
    def image_size(self):
        return self.size

    def observe(self) -> Observation:
        k = self.count
        self.count += 1
        gripper, obj = self.targets[min(k, len(self.targets) - 1)]
        t = self.times[min(k, len(self.times) - 1)] if self.times else 0.1 * k
        return Observation(gripper, obj, (t, t), self.observation_size)

    def reset(self) -> None:
        self.resets += 1

    def close(self) -> None:
        self.closes += 1


def test_sigmas_are_optional_and_checked_where_given() -> None:
    check_observer(Scripted([(WITH_SIGMA, HIDDEN), (GOOD, WITH_SIGMA)]))
    assert GOOD.sigma == (None, None) and WITH_SIGMA.sigma_in(1) == 0.25
    assert TargetPoint.from_point((1, 2, 3, 4), sigma=(0.1, None)).sigma == (0.1, None)


def test_a_correct_observer_passes_and_is_reset_and_closed() -> None:
    obs = Scripted([(GOOD, HIDDEN), (HIDDEN, GOOD), (TargetPoint.invalid("nothing found", "out of view"), GOOD)])
    check_observer(obs)
    assert obs.count == 3 and obs.resets == 1 and obs.closes == 2


def test_the_interface_is_abstract_with_no_op_reset_close_and_a_context_manager() -> None:
    with pytest.raises(TypeError):
        Observer()  # type: ignore[abstract]

    class Minimal(Observer):
        image_size = SIZE

        def observe(self) -> Observation:
            return Observation(GOOD, GOOD, (0.0, 0.0), SIZE)

    with Minimal() as m:
        assert isinstance(m, Minimal)
        m.reset()
    check_observer(Minimal())


class _PointNeverRaises(TargetPoint):
    def point(self, name: str = "target") -> np.ndarray:
        return np.zeros(4)


class _NotIdempotentClose(Scripted):
    def close(self) -> None:
        super().close()
        if self.closes > 1:
            raise RuntimeError("already closed")


class _NoObservation(Scripted):
    def observe(self):  # type: ignore[override]
        return {"gripper": GOOD}


class _NotAnObserver:
    image_size = SIZE

    def observe(self) -> Observation:
        return Observation(GOOD, GOOD)


BROKEN = {
    "not an Observer": (lambda: _NotAnObserver(), "not a vision.observation.Observer"),
    "image_size of floats": (lambda: Scripted(size=(512.0, 512)), "positive whole numbers"),
    "image_size disagrees": (lambda: Scripted(size=(640, 480), observation_size=SIZE), r"observation says \(512, 512\)"),
    "not an Observation": (lambda: _NoObservation(), "dict, not an Observation"),
    "position outside the image": (lambda: Scripted([(TargetPoint(((512.6, 10.0), (5.0, 5.0))), GOOD)]),
                                   r"gripper in camera 1: the position \(512.60, 10.00\) is outside the 512x512 image"),
    "negative position": (lambda: Scripted([(GOOD, TargetPoint(((5.0, 5.0), (5.0, -1.0))))]), "object in camera 2: .* outside"),
    "NaN position": (lambda: Scripted([(TargetPoint(((np.nan, 10.0), (5.0, 5.0))), GOOD)]), "not finite"),
    "invalid without a reason": (lambda: Scripted([(GOOD, TargetPoint((None, (5.0, 5.0)), ("", "")))]),
                                 "object in camera 1: not valid, but no reason"),
    "valid with a reason": (lambda: Scripted([(TargetPoint(((5.0, 5.0), (5.0, 5.0)), ("occluded", "")), GOOD)]),
                            "valid, but with the reason 'occluded'"),
    "point() without NotVisibleError": (lambda: Scripted([(GOOD, _PointNeverRaises(((5.0, 5.0), None), ("", "hidden")))]),
                                        "point\\(\\) returned"),
    "timestamps go backwards": (lambda: Scripted(times=[5.0, 4.0]), "timestamp went backwards, from 5.0 to 4.0"),
    "timestamps go backwards across reset": (lambda: Scripted(times=[1.0, 2.0, 0.0]), "after reset.*backwards"),
    "infinite timestamp": (lambda: Scripted(times=[np.inf]), "timestamps .* not finite"),
    "close not idempotent": (lambda: _NotIdempotentClose(), "close\\(\\) a second time raised RuntimeError"),
    "zero sigma": (lambda: Scripted([(TargetPoint(((5.0, 5.0), (5.0, 5.0)), sigma=(0.0, 0.2)), GOOD)]),
                   "gripper in camera 1: the sigma is 0.0, expected a finite number > 0"),
    "NaN sigma": (lambda: Scripted([(GOOD, TargetPoint(((5.0, 5.0), (5.0, 5.0)), sigma=(0.1, np.nan)))]),
                  "object in camera 2: the sigma is nan"),
    "sigma of a string": (lambda: Scripted([(TargetPoint(((5.0, 5.0), (5.0, 5.0)), sigma=("0.1", None)), GOOD)]),
                          "the sigma is '0.1'"),
    "sigma without a position": (lambda: Scripted([(GOOD, TargetPoint((None, (5.0, 5.0)), ("hidden", ""), sigma=(0.2, 0.1)))]),
                                 "object in camera 1: not valid, but with a sigma"),
}


@pytest.mark.parametrize("name", list(BROKEN))
def test_check_observer_catches_a_broken_observer(name: str) -> None:
    make, message = BROKEN[name]
    with pytest.raises(AssertionError, match=message):
        check_observer(make())


# ---------------------------------------------------------------- on the twin
@pytest.fixture(scope="module")
def twin() -> Iterator:
    pytest.importorskip("pybullet")
    from sim_twin.twin import Twin
    from sim_twin.twin.placement import hover_height_mm, vertical_ik

    with Twin(seed=31) as t:
        x, y, _ = t.object_position_mm()
        t.set_joints(vertical_ik(t.model, x, y, hover_height_mm(t.scene)))  # gripper and object in view
        yield t


def _twin_sources(twin):
    from sim_twin.twin.observer import TwinCameraSource

    return TwinCameraSource(twin, 0), TwinCameraSource(twin, 1)


def test_contract_of_the_geometric_observer(twin) -> None:
    from sim_twin.twin.observer import GeometricObserver

    obs = GeometricObserver(twin, seed=4)
    check_observer(obs)
    assert obs.count == 3


def test_contract_of_the_vision_pipeline_on_rendered_frames(twin) -> None:
    from vision.pipeline import VisionObserver

    obs = VisionObserver.from_sources(*_twin_sources(twin), threaded=False)
    first = obs.observe()
    assert first.gripper.valid and first.object.valid, (first.gripper.reasons, first.object.reasons)
    assert all(0.0 < s < 0.3 for s in (*first.gripper.sigma, *first.object.sigma)), (first.gripper.sigma, first.object.sigma)
    check_observer(obs)
    assert not obs.grabber.running


def test_contract_of_the_vision_pipeline_on_a_replayed_recording(twin, tmp_path) -> None:
    from vision.pipeline import VisionObserver
    from vision.record import load_session, record, session_sources
    from vision.stereo import StereoGrabber

    with StereoGrabber(*_twin_sources(twin)) as grabber:
        assert record(grabber, tmp_path / "session", count=4) == 4
    assert len(load_session(tmp_path / "session")) == 4
    obs = VisionObserver.from_sources(*session_sources(tmp_path / "session"))
    check_observer(obs)
    assert obs.last is not None and obs.last.gripper.valid and obs.last.object.valid


def test_a_refusal_is_told_by_its_kind_where_given_else_by_its_reason() -> None:
    both = TargetPoint((None, (3.0, 4.0)), ("two candidates of similar size", ""), kinds=("ambiguous", ""))
    assert both.refused_as(0, "ambiguous") and not both.refused_as(1, "ambiguous")
    worded = TargetPoint((None, None), ("ambiguous: 2 candidates", "partly hidden"))
    assert worded.refused_as(0, "ambiguous") and not worded.refused_as(1, "ambiguous")
    assert not TargetPoint((None, None), ("ambiguous?", ""), kinds=("occluded", "")).refused_as(0, "ambiguous")


def test_a_wrapper_passes_every_call_and_hint_through() -> None:
    from vision.observation import ObserverWrapper

    class Hinted(Scripted):
        def __init__(self) -> None:
            super().__init__()
            self.hints: list[tuple] = []

        def predict(self, target, uv) -> None:
            self.hints.append(("predict", target))

        def depth_changed(self, target) -> None:
            self.hints.append(("depth", target))

    inner = Hinted()
    wrapped = ObserverWrapper(inner)
    check_observer(wrapped)
    wrapped.predict("gripper", [(1.0, 2.0), None])
    wrapped.depth_changed("object")
    assert inner.hints == [("predict", "gripper"), ("depth", "object")]
    assert wrapped.image_size == SIZE and inner.resets >= 1 and inner.closes >= 1
