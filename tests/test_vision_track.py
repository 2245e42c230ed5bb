"""Window tracking with full-frame fallback, and the learned expected area."""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from vision import synthetic as S
from vision.config import TrackerConfig, VisionConfig
from vision.track import Tracker

CFG = VisionConfig()


def _frame(gripper=None, obj=None, seed=0, extra=None) -> np.ndarray:
    img = S.background()
    truth = {}
    if gripper is not None:
        truth["gripper"] = S.draw_sphere(img, gripper[:2], gripper[2])
    if obj is not None:
        truth["object"] = S.draw_cylinder(img, obj[:2], obj[2], obj[3])
    if extra is not None:
        extra(img)
    return S.add_noise(img, 2.0, np.random.default_rng(seed)), truth


def test_first_detection_searches_the_full_frame_then_the_window() -> None:
    tr = Tracker(CFG.gripper, CFG.tracker)
    path = [(100.0 + 9.3 * k, 300.0 - 4.1 * k) for k in range(15)]
    for k, (u, v) in enumerate(path):
        img, truth = _frame((u, v, 7.0), seed=k)
        d = tr.update(img)
        assert d.valid, d.reason
        assert math.dist(d.uv, truth["gripper"].centroid) < 0.3
        assert d.search == ("full" if k == 0 else "window")
        assert not d.fallback
        if k:
            prev = last
            x, y, w, h = d.window
            assert w == h == max(CFG.tracker.window, max(prev.bbox[2:]) + 2 * CFG.tracker.margin)
        last = d
    assert tr.fallbacks == 0


def test_window_ignores_a_look_alike_elsewhere_while_tracking() -> None:
    tr = Tracker(CFG.gripper, CFG.tracker)
    img, _ = _frame((200.0, 200.0, 7.0))
    assert tr.update(img).valid
    twin = lambda im: S.draw_sphere(im, (420.0, 400.0), 7.0)  # noqa: E731
    img, truth = _frame((204.0, 203.0, 7.0), extra=twin, seed=1)
    d = tr.update(img)
    assert d.valid and d.search == "window" and math.dist(d.uv, truth["gripper"].centroid) < 0.3


def test_lost_in_the_window_falls_back_to_full_frame_and_says_so(caplog) -> None:
    tr = Tracker(CFG.gripper, CFG.tracker, name="gripper@left")
    img, _ = _frame((100.0, 100.0, 7.0))
    tr.update(img)
    img, truth = _frame((400.0, 380.0, 7.0), seed=2)  # jumped far outside the window
    with caplog.at_level(logging.INFO, logger="vision.track"):
        d = tr.update(img)
    assert d.valid and math.dist(d.uv, truth["gripper"].centroid) < 0.3
    assert d.fallback and d.search == "full" and "lost in window" in d.note
    assert any("gripper@left" in r.getMessage() and "lost in window" in r.getMessage() for r in caplog.records)
    assert tr.fallbacks == 1
    img, _ = _frame((402.0, 381.0, 7.0), seed=3)
    d = tr.update(img)
    assert d.search == "window" and not d.fallback


def test_target_gone_then_back() -> None:
    tr = Tracker(CFG.gripper, CFG.tracker)
    tr.update(_frame((150.0, 150.0, 7.0))[0])
    gone = tr.update(_frame(None, seed=1)[0])
    assert gone.kind == "none" and gone.fallback and gone.uv is None
    assert tr.position is None
    back_img, truth = _frame((300.0, 320.0, 7.0), seed=2)
    back = tr.update(back_img)
    assert back.valid and back.search == "full" and "no previous position" in back.note


def test_ambiguous_never_locks_the_window_onto_one_look_alike() -> None:
    tr = Tracker(CFG.gripper, CFG.tracker)
    two = lambda im: S.draw_sphere(im, (350.0, 300.0), 7.0)  # noqa: E731
    d = tr.update(_frame((150.0, 150.0, 7.0), extra=two)[0])
    assert d.kind == "ambiguous" and tr.position is None
    d = tr.update(_frame((150.0, 150.0, 7.0), extra=two, seed=1)[0])
    assert d.kind == "ambiguous" and d.search == "full"


def test_learned_area_flags_partial_occlusion() -> None:
    tr = Tracker(CFG.object, CFG.tracker)
    obj = (250.0, 250.0, 12.0, 30.0)
    for k in range(4):
        d = tr.update(_frame(obj=obj, seed=k)[0])
        assert d.valid
    assert tr.expected_area is not None and abs(tr.expected_area - d.area) < 0.05 * d.area
    hide = lambda im: cv2.rectangle(im, (230, 225), (270, 246), (100, 100, 100), -1)  # noqa: E731
    d = tr.update(_frame(obj=obj, extra=hide, seed=9)[0])
    assert d.occluded and d.uv is None and "expected" in d.reason
    # A fresh tracker has no expectation yet, and this cut leaves a convex blob: it cannot tell.
    fresh = Tracker(CFG.object, CFG.tracker).update(_frame(obj=obj, extra=hide, seed=9)[0])
    assert fresh.valid


def test_a_depth_change_is_relearned_after_consistent_flags(caplog) -> None:
    cfg = TrackerConfig(relearn_after=3)
    tr = Tracker(CFG.gripper, cfg)
    for k in range(4):
        assert tr.update(_frame((250.0, 250.0, 10.0), seed=k)[0]).valid
    kinds = []
    with caplog.at_level(logging.WARNING, logger="vision.track"):
        for k in range(4):
            d = tr.update(_frame((250.0, 250.0, 6.0), seed=10 + k)[0])  # moved away: a third of the area
            kinds.append(d.kind)
    # The outline fit finds a round blob of 60 % the learned radius: a size flag (a
    # look-alike or a jump in depth), not an occlusion, even where it is tracked
    # (beyond TRACKED_RADIUS_SLACK); re-learned when it persists.
    assert kinds[:2] == ["size", "size"]
    assert kinds[2:] == ["ok", "ok"]
    assert any("new size" in r.getMessage() for r in caplog.records)


def test_a_whole_marker_read_smaller_where_it_is_tracked_is_still_the_marker() -> None:
    """Before the saturated object the marker's mask loses its edge (TRACKED_RADIUS_SLACK):
    70 % of the learned radius is taken where it is tracked, flagged anywhere else."""
    tr = Tracker(CFG.gripper, CFG.tracker)
    for k in range(4):
        assert tr.update(_frame((250.0, 250.0, 10.0), seed=k)[0]).valid
    d = tr.update(_frame((251.0, 250.0, 7.0), seed=20)[0])
    assert d.valid and d.search == "window", d.reason
    assert abs(d.uv[0] - 251.0) < 0.5 and abs(d.uv[1] - 250.0) < 0.5
    tr.forget_position()  # nothing says where it is: the learned radius's own tolerance
    assert tr.update(_frame((251.0, 250.0, 7.0), seed=21)[0]).kind == "size"


def test_reset_forgets_position_and_area() -> None:
    tr = Tracker(CFG.gripper, CFG.tracker)
    tr.update(_frame((150.0, 150.0, 7.0))[0])
    assert tr.position is not None and tr.expected_area is not None
    tr.reset()
    assert tr.position is None and tr.expected_area is None
    assert tr.update(_frame((150.0, 150.0, 7.0))[0]).search == "full"


def test_depth_invariant_shape_check_flags_what_the_area_check_cannot() -> None:
    tr = Tracker(CFG.object, CFG.tracker)
    for k in range(3):
        assert tr.update(_frame(obj=(250.0, 250.0, 12.0, 30.0), seed=k)[0]).valid
    closer = (250.0, 250.0, 13.2, 33.0)  # 10 % closer: 21 % more area, same shape
    d = tr.update(_frame(obj=closer, seed=5)[0])
    assert d.valid, d.reason
    # The arm hides a strip down the right side: the area is still what the history
    # expects (closer, minus the strip), but too small for the blob's own length.
    strip = lambda im: cv2.rectangle(im, (257, 200), (275, 300), (100, 100, 100), -1)  # noqa: E731
    d = tr.update(_frame(obj=closer, extra=strip, seed=6)[0])
    assert d.area > CFG.object.occlusion_fraction * tr.expected_area
    assert d.occluded and "expected for its size" in d.reason


def test_an_object_at_rest_does_not_take_a_persistent_occlusion_for_a_depth_change(caplog) -> None:
    """A finger over the object for many frames: the blob stays ~30 % smaller. It is
    flagged each time and never adopted as the object's new size."""
    tr = Tracker(CFG.object, TrackerConfig(relearn_after=3))
    obj = (250.0, 250.0, 12.0, 30.0)
    for k in range(4):
        assert tr.update(_frame(obj=obj, seed=k)[0]).valid
    learned = tr.expected_area
    hide = lambda im: cv2.rectangle(im, (230, 225), (270, 244), (100, 100, 100), -1)  # noqa: E731
    with caplog.at_level(logging.WARNING, logger="vision.track"):
        kinds = [tr.update(_frame(obj=obj, extra=hide, seed=20 + k)[0]).kind for k in range(8)]
    assert kinds == ["occluded"] * 8
    assert tr.expected_area == learned
    assert not any("new size" in r.getMessage() for r in caplog.records)


def test_an_object_at_rest_relearns_a_real_change_of_scale(caplog) -> None:
    tr = Tracker(CFG.object, TrackerConfig(relearn_after=3))
    for k in range(4):
        assert tr.update(_frame(obj=(250.0, 250.0, 12.0, 30.0), seed=k)[0]).valid
    farther = (250.0, 250.0, 9.6, 24.0)  # 20 % smaller in every direction: 36 % less area
    with caplog.at_level(logging.WARNING, logger="vision.track"):
        kinds = [tr.update(_frame(obj=farther, seed=30 + k)[0]).kind for k in range(4)]
    assert kinds[:2] == ["occluded", "occluded"] and kinds[2:] == ["ok", "ok"]
    assert any("new size" in r.getMessage() for r in caplog.records)


def test_told_the_depth_changed_an_object_relearns_its_scale_at_once() -> None:
    """The waist turned the cameras round the object: its first smaller whole view is
    its new size, not a partly hidden object (without the hint: two flags first)."""
    tr = Tracker(CFG.object, TrackerConfig(relearn_after=3))
    for k in range(4):
        assert tr.update(_frame(obj=(250.0, 250.0, 12.0, 30.0), seed=k)[0]).valid
    tr.expect_rescale()
    d = tr.update(_frame(obj=(250.0, 250.0, 9.6, 24.0), seed=30)[0])  # 36 % less area
    assert d.valid, d.reason
    assert tr.expected_area is not None and abs(tr.expected_area - d.area) < 0.05 * d.area


def test_told_the_depth_changed_an_object_shrunk_one_way_is_still_partly_hidden() -> None:
    tr = Tracker(CFG.object, TrackerConfig(relearn_after=3))
    obj = (250.0, 250.0, 12.0, 30.0)
    for k in range(4):
        assert tr.update(_frame(obj=obj, seed=k)[0]).valid
    learned = tr.expected_area
    tr.expect_rescale()
    hide = lambda im: cv2.rectangle(im, (230, 225), (270, 244), (100, 100, 100), -1)  # noqa: E731
    d = tr.update(_frame(obj=obj, extra=hide, seed=20)[0])
    assert d.occluded and d.uv is None
    assert tr.expected_area == learned
    # The hint holds until a valid view: the whole object seen again ends it.
    assert tr.update(_frame(obj=obj, seed=21)[0]).valid
    assert tr.update(_frame(obj=(250.0, 250.0, 9.6, 24.0), seed=22)[0]).occluded


def test_told_the_depth_changed_a_marker_relearns_its_radius_at_once() -> None:
    """A lift brought the marker nearer: a quarter larger, refused against the radius
    learned; told its depth changed, the tracker takes it."""
    for told in (False, True):
        tr = Tracker(CFG.gripper, TrackerConfig(relearn_after=3))
        for k in range(4):
            assert tr.update(_frame((250.0, 250.0, 8.0), seed=k)[0]).valid
        if told:
            tr.expect_rescale()
        d = tr.update(_frame((250.0, 200.0, 10.0), seed=40)[0])
        assert d.valid is told, d.reason


def test_valid_detections_carry_a_sigma() -> None:
    for target, scene in ((CFG.gripper, {"gripper": (200.0, 200.0, 8.0)}), (CFG.object, {"obj": (250.0, 250.0, 12.0, 30.0)})):
        d = Tracker(target, CFG.tracker).update(_frame(**scene)[0])
        assert d.valid and d.sigma is not None and 0.0 < d.sigma < 0.3


def test_after_the_cameras_turned_an_object_seen_from_a_new_angle_is_learned_anew(caplog) -> None:
    """The waist turned round the object: its outline of a new viewing angle (squatter)
    fails the depth-invariant shape check learned at the old one; with the turn told
    (``expect_rescale``) it is taken (``turned_shape_fraction``) and the shape learned
    from it, so the views after pass without the hint."""
    def squat(im):  # the cylinder seen more from above: its body's lower strip greyed out
        cv2.rectangle(im, (230, 262), (270, 300), (128, 128, 128), -1)  # 0.8 of its learned shape

    def fresh():
        tr = Tracker(CFG.object, CFG.tracker)
        for k in range(3):
            assert tr.update(_frame(obj=(250.0, 250.0, 12.0, 30.0), seed=k)[0]).valid
        return tr

    tr = fresh()
    assert tr.update(_frame(obj=(250.0, 250.0, 12.0, 30.0), extra=squat, seed=7)[0]).kind == "occluded"
    tr = fresh()
    tr.expect_rescale()
    with caplog.at_level(logging.INFO, logger="vision.track"):
        d = tr.update(_frame(obj=(250.0, 250.0, 12.0, 30.0), extra=squat, seed=7)[0])
    assert d.valid, d.reason
    assert any("shape seen anew" in r.getMessage() for r in caplog.records)
    assert tr.update(_frame(obj=(250.0, 250.0, 12.0, 30.0), extra=squat, seed=8)[0]).valid
