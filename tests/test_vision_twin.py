"""The vision pipeline on frames rendered by the PyBullet twin, against its ground truth.

For several random object placements the arm first stands folded out of view (the
trackers learn the object's unoccluded size), then visits random vertical-gripper poses
near the object. Every observation goes through :class:`VisionObserver` over two
:class:`TwinCameraSource` frame sources, exactly as real frames would. Ground truth:

* gripper: the twin's image-of-sphere centroid of the marker (not the projection of its
  centre, which differs by up to 0.6 px);
* object: the centroid of the object's pixels in the twin's segmentation mask, and the
  same with the arm folded away (same waist angle, so the same camera poses): the
  difference says how much the arm hides and how far that moves the visible centroid.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sim_twin.twin import Twin  # noqa: E402
from sim_twin.twin.observer import TwinCameraSource  # noqa: E402
from sim_twin.twin.placement import grasp_height_mm, place_object_random, vertical_ik  # noqa: E402
from sim_twin.twin.truth import ground_truth  # noqa: E402
from vision.pipeline import VisionObserver  # noqa: E402

PLACEMENTS = 6
POSES_PER_PLACEMENT = 7
#: Pose offsets around the object (mm) and tool-point heights above the grasp height.
NEAR_MM, ABOVE_MM = 70.0, 140.0
#: Issue 4: median agreement with ground truth.
MEDIAN_PX = 0.3
#: An occlusion that moves the visible object centroid this far must be flagged. Smaller
#: ones (about 5 % of the object hidden, ~1 px) are within the spread of whole objects'
#: area-for-size ratio over the viewing angles and cannot be told apart reliably.
MUST_FLAG_SHIFT_PX = 1.2


def _seg_centroid(mask: np.ndarray) -> tuple[float, float] | None:
    ys, xs = np.nonzero(mask)
    return (float(xs.mean()), float(ys.mean())) if len(xs) else None


def _away(twin: Twin, waist: float) -> tuple[float, ...]:
    """The arm folded up out of both cameras' view, the turret (and cameras) unchanged."""
    nest = twin.model.nest_joints_deg
    return (waist, *nest[1:])


@pytest.fixture(scope="module")
def records() -> list[dict]:
    out: list[dict] = []
    with Twin(seed=11) as twin:
        # Keep the segmentation of the very render each TwinCameraSource read makes.
        segmentation: dict[int, np.ndarray] = {}
        render_with_segmentation = twin.render_with_segmentation

        def render(camera: int, *, noise: bool = True) -> np.ndarray:
            image, segmentation[camera] = render_with_segmentation(camera, noise=noise)
            return image

        twin.render = render  # type: ignore[method-assign]
        # Whole images (windows=False): the segmentation kept is of the whole image.
        obs = VisionObserver.from_sources(TwinCameraSource(twin, 0), TwinCameraSource(twin, 1), threaded=False, windows=False)
        assert not obs.grabber.threaded
        rng = np.random.default_rng(2024)
        marker_id = twin.arm_id + ((twin.tool_link + 1) << 24)
        with obs:
            for _ in range(PLACEMENTS):
                ox, oy = place_object_random(twin, rng)
                # (no obs.reset(): as in a session, the trackers keep what they learned)
                poses = [("away", _away(twin, math.degrees(math.atan2(ox, oy))))]
                while len(poses) < 1 + POSES_PER_PLACEMENT:
                    j = vertical_ik(twin.model, ox + rng.uniform(-NEAR_MM, NEAR_MM), oy + rng.uniform(-NEAR_MM, NEAR_MM),
                                    grasp_height_mm(twin.scene) + rng.uniform(0.0, ABOVE_MM))
                    if j is not None:
                        poses.append(("near", j))
                for kind, joints in poses:
                    twin.set_joints(joints)
                    o = obs.observe()
                    gt = ground_truth(twin)
                    segs = [segmentation[0], segmentation[1]]
                    twin.set_joints(_away(twin, joints[0]))
                    full = [twin.render_with_segmentation(c, noise=False)[1] for c in (0, 1)]
                    twin.set_joints(joints)
                    for c in (0, 1):
                        vis = segs[c] == twin.object_id
                        whole = full[c] == twin.object_id
                        out.append({
                            "pose": kind, "camera": c,
                            "gripper": o.info["detections"]["gripper"][c], "object": o.info["detections"]["object"][c],
                            "gripper_truth": gt.gripper_blob_uv[c] if gt.gripper.valid_in(c) else None,
                            "marker_px": int((segs[c] == marker_id).sum()),
                            "marker_area": twin.cameras[c].sphere_image_area(twin.gripper_position_mm() * 1e-3, twin.scene.marker.radius_mm * 1e-3),
                            "object_truth": _seg_centroid(vis), "object_whole": _seg_centroid(whole),
                            "hidden": 1.0 - vis.sum() / max(whole.sum(), 1),
                        })
    return out


def _dist(a, b) -> float:
    return math.dist(a, b)


def test_gripper_centroids_agree_with_the_image_of_sphere_centre(records) -> None:
    seen = [r for r in records if r["pose"] == "near" and r["gripper_truth"] is not None and r["marker_px"] >= 0.9 * r["marker_area"]]
    assert len(seen) >= 0.6 * len([r for r in records if r["pose"] == "near"])
    valid = [r for r in seen if r["gripper"].valid]
    assert len(valid) >= 0.9 * len(seen), [r["gripper"].reason for r in seen if not r["gripper"].valid]
    errs = [_dist(r["gripper"].uv, r["gripper_truth"]) for r in valid]
    print(f"gripper: {len(errs)} detections, median {np.median(errs):.3f} px, 90% {np.percentile(errs, 90):.3f}, max {max(errs):.3f}")
    assert np.median(errs) <= MEDIAN_PX
    assert max(errs) < 1.0


def test_object_centroids_agree_with_the_segmentation_mask(records) -> None:
    clear = [r for r in records if r["object_truth"] is not None and r["hidden"] < 0.005]
    assert len(clear) >= 0.4 * len(records)
    valid = [r for r in clear if r["object"].valid]
    assert len(valid) >= 0.9 * len(clear), [r["object"].reason for r in clear if not r["object"].valid]
    errs = [_dist(r["object"].uv, r["object_truth"]) for r in valid]
    print(f"object: {len(errs)} detections, median {np.median(errs):.3f} px, 90% {np.percentile(errs, 90):.3f}, max {max(errs):.3f}")
    assert np.median(errs) <= MEDIAN_PX
    assert max(errs) < 1.0


def test_occlusion_by_the_arm_is_flagged_where_the_twin_says_it_hides_the_object(records) -> None:
    occluded = [r for r in records if r["object_whole"] is not None and r["object_truth"] is not None
                and _dist(r["object_truth"], r["object_whole"]) >= MUST_FLAG_SHIFT_PX]
    assert occluded, "no occluded cases drawn: the test would prove nothing"
    missed = [(round(r["hidden"], 3), r["object"].summary()) for r in occluded if r["object"].valid]
    shifts = [_dist(r["object_truth"], r["object_whole"]) for r in occluded]
    print(f"occluded (visible centroid moved >= {MUST_FLAG_SHIFT_PX} px, up to {max(shifts):.1f} px): {len(occluded)}, "
          f"flagged {len(occluded) - len(missed)}")
    assert not missed
    flagged = [r for r in occluded if not r["object"].valid]
    clear = [r for r in records if r["object_truth"] is not None and r["hidden"] < 0.005]
    false_flags = sum(r["object"].kind == "occluded" for r in clear)
    print(f"unoccluded objects flagged as occluded: {false_flags} of {len(clear)}")
    assert false_flags <= 0.05 * len(clear)
    assert all(r["object"].kind in ("occluded", "shape", "size", "ambiguous", "none") for r in flagged)
    # Whatever is passed on as valid lies within a pixel of the unoccluded object's centroid.
    passed = [r for r in records if r["object"].valid and r["object_whole"] is not None]
    worst = max(_dist(r["object"].uv, r["object_whole"]) for r in passed)
    print(f"valid object detections: {len(passed)}, worst distance from the unoccluded centroid {worst:.2f} px")
    assert worst < MUST_FLAG_SHIFT_PX + MEDIAN_PX


def test_a_partly_hidden_marker_is_flagged_or_still_accurate(records) -> None:
    near = [r for r in records if r["pose"] == "near" and r["gripper_truth"] is not None]
    hidden = [r for r in near if r["marker_px"] < 0.9 * r["marker_area"]]
    valid = [r for r in near if r["gripper"].valid]
    worst = max(_dist(r["gripper"].uv, r["gripper_truth"]) for r in valid)
    print(f"marker partly hidden in {len(hidden)} of {len(near)} views, flagged {sum(not r['gripper'].valid for r in hidden)}; "
          f"worst valid gripper error {worst:.2f} px")
    assert worst < MUST_FLAG_SHIFT_PX


def test_no_false_detection_on_twin_frames_without_markers() -> None:
    with Twin(seed=5) as twin:
        twin.place_object(0.0, -2000.0)  # far behind the turret: out of view
        twin.set_joints(_away(twin, 0.0))
        # Whole images (windows=False): the segmentation kept is of the whole image.
        obs = VisionObserver.from_sources(TwinCameraSource(twin, 0), TwinCameraSource(twin, 1), threaded=False, windows=False)
        with obs:
            for _ in range(3):
                o = obs.observe()
                for name in ("gripper", "object"):
                    for det in o.info["detections"][name]:
                        assert det.kind == "none", det.summary()
                assert not o.gripper.valid_in(0) and not o.object.valid_in(1)
