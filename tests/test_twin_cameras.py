"""The twin's cameras: conventions, rendered-vs-geometric agreement, occlusion, coverage,
the observer and the frame sources."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

pytest.importorskip("pybullet")

from movemaster.clock import SimulatedClock  # noqa: E402
from sim_twin.twin import GeometricObserver, Twin, TwinCameraSource  # noqa: E402
from sim_twin.twin.cameras import blob_centroid, flat, opencv_from_pybullet, projection_matrix_from_k  # noqa: E402
from sim_twin.twin.observer import geometric_observation  # noqa: E402
from sim_twin.twin.placement import hover_height_mm, vertical_ik  # noqa: E402
from sim_twin.twin.truth import ground_truth  # noqa: E402
from vision import pipeline  # noqa: E402

#: Rendered marker centroid vs the image-of-sphere centre (issue 3).
CENTROID_TOLERANCE_PX = 0.5
#: A blob below this fraction of the sphere's image area is partly hidden (by a finger).
FULL_BLOB_FRACTION = 0.85
#: Hue band (OpenCV 0..179) and saturation floor of the green marker.
GREEN_HUE = (45, 85)
MIN_SATURATION = 100


@pytest.fixture(scope="module")
def twin():  # type: ignore[no-untyped-def]
    with Twin(seed=21) as t:
        yield t


def _poses(twin: Twin, n: int, seed: int, z_range=(50.0, 160.0)) -> list[tuple[float, ...]]:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    out: list[tuple[float, ...]] = []
    while len(out) < n:
        r, a = rng.uniform(320.0, 450.0), math.radians(rng.uniform(-35.0, 35.0))
        j = vertical_ik(twin.model, r * math.sin(a), r * math.cos(a), rng.uniform(*z_range))
        if j is not None:
            out.append(j)
    return out


def test_opencv_intrinsics_agree_with_pybullet_projection(twin: Twin) -> None:
    cam = twin.cameras[0]
    twin.rig.update()
    proj = flat(projection_matrix_from_k(cam.k, cam.width, cam.height, cam.near, cam.far))
    k, rt = opencv_from_pybullet(cam.view_matrix, proj, cam.width, cam.height)
    assert np.allclose(k, cam.k, atol=1e-9)
    assert np.allclose(rt[:, :3], cam.r_cw, atol=1e-9) and np.allclose(rt[:, 3], cam.t, atol=1e-9)
    # PyBullet's own pipeline (clip = P V X, pixel from NDC) against cv2.projectPoints.
    pts = np.array([[0.0, 0.35, 0.0], [0.1, 0.42, 0.05], [-0.15, 0.3, 0.12]])
    v = np.array(cam.view_matrix).reshape(4, 4).T
    p = np.array(proj).reshape(4, 4).T
    clip = (p @ v @ np.c_[pts, np.ones(len(pts))].T).T
    ndc = clip[:, :3] / clip[:, 3:4]
    u = (ndc[:, 0] + 1) * cam.width / 2 - 0.5
    vv = (1 - ndc[:, 1]) * cam.height / 2 - 0.5
    uv, _ = cv2.projectPoints(pts, cam.rvec, cam.t, cam.k, None)
    assert np.allclose(uv.reshape(-1, 2), np.c_[u, vv], atol=1e-6)


def test_rendered_marker_centroid_matches_the_sphere_image_centre(twin: Twin) -> None:
    """Over random poses and both cameras (with the default scene's lens distortion and
    pixel noise), the green blob's centroid lies within 0.5 px of the image-of-sphere
    centre computed from the geometry."""
    r = twin.scene.marker.radius_mm * 1e-3
    checked, errors = 0, []
    for joints in _poses(twin, 8, seed=1):
        twin.set_joints(joints)
        centre = twin.gripper_position_mm() * 1e-3
        for ci, cam in enumerate(twin.cameras):
            image = twin.render(ci)
            hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
            mask = (hsv[:, :, 0] >= GREEN_HUE[0]) & (hsv[:, :, 0] <= GREEN_HUE[1]) & (hsv[:, :, 1] >= MIN_SATURATION)
            if mask.sum() < FULL_BLOB_FRACTION * cam.sphere_image_area(centre, r):
                continue  # a finger hides part of it: a detector must flag that, not average it
            got = blob_centroid(mask)
            assert got is not None
            err = np.subtract(got, cam.sphere_image_centroid(centre, r))
            errors.append(float(np.hypot(*err)))
            checked += 1
            # The sphere's image centre and the projection of its centre differ (pitfalls), a little.
            assert np.hypot(*np.subtract(cam.sphere_image_centroid(centre, r), cam.project(centre[None])[0])) < 1.0
    assert checked >= 12, checked
    assert max(errors) < CENTROID_TOLERANCE_PX, errors


def test_rendered_object_lies_at_its_projection(twin: Twin) -> None:
    x, y, _ = twin.object_position_mm()
    twin.set_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))
    truth = ground_truth(twin)
    for ci in range(2):
        _, seg = twin.render_with_segmentation(ci, noise=False)
        got = blob_centroid(seg == twin.object_id)
        assert got is not None
        assert np.hypot(*np.subtract(got, truth.object.uv[ci])) < 3.0  # a cylinder's centroid is near its centre's image


def _palm_on_sight_line(twin: Twin, camera: int) -> tuple[float, ...] | None:
    """Joints that put the palm on the line from the camera to the object. The cameras
    turn with the waist, so the line moves with the pose: iterate to the fixed point."""
    drop = np.array([0.0, 0.0, twin.model.tool_length_mm - twin.scene.gripper.palm_length_mm / 2])
    start = twin.commanded_joints
    for frac in np.linspace(0.25, 0.6, 8):
        twin.set_joints(start)
        j = None
        for _ in range(8):
            twin.rig.update()
            obj = twin.object_position_mm()
            palm = obj + frac * (twin.cameras[camera].centre * 1e3 - obj)
            j = vertical_ik(twin.model, *(palm - drop))
            if j is None:
                break
            twin.set_joints(j)
        if j is not None:
            return j
    return None


def test_occlusion_is_flagged_when_the_arm_hides_the_object() -> None:
    with Twin(seed=22) as twin:
        twin.set_joints((0.0, 20.0, -110.0, 0.0, 0.0))
        twin.place_object(0.0, 420.0)
        clear = [int((twin.render_with_segmentation(ci, noise=False)[1] == twin.object_id).sum()) for ci in range(2)]
        assert ground_truth(twin).object.valid and min(clear) > 300
        flagged = 0
        for ci in range(2):
            j = _palm_on_sight_line(twin, ci)
            assert j is not None
            twin.set_joints(j)
            truth = ground_truth(twin)
            seen = int((twin.render_with_segmentation(ci, noise=False)[1] == twin.object_id).sum())
            hidden = not truth.object.valid_in(ci)
            assert hidden == (seen < 0.5 * clear[ci]), (ci, truth.object.reasons, seen, clear[ci])
            if hidden:
                flagged += 1
                assert truth.object.reasons[ci].startswith("occluded by the ")
        assert flagged >= 1


def test_points_outside_the_image_are_invalid_with_a_reason(twin: Twin) -> None:
    twin.set_joints(twin.model.nest_joints_deg)  # tool point 485 mm up: far above the view
    truth = ground_truth(twin)
    assert not truth.gripper.valid_in(0) and not truth.gripper.valid_in(1)
    assert all(r in ("outside the image", "outside the field of view") for r in truth.gripper.reasons)
    obs = geometric_observation(twin)
    assert obs.gripper.uv == (None, None) and obs.gripper.reasons == truth.gripper.reasons


def test_cameras_see_the_whole_region_and_not_the_arm_body(twin: Twin) -> None:
    reg = twin.scene.object.region
    twin.set_joints(vertical_ik(twin.model, 0.0, 380.0, 110.0))
    twin.rig.update()
    # The table region (object bottom and top), and the gripper up to 160 mm where reachable.
    pts = [(r * math.sin(math.radians(a)), r * math.cos(math.radians(a)), z)
           for r in np.linspace(reg.r_min_mm, reg.r_max_mm, 5) for a in np.linspace(-reg.half_angle_deg, reg.half_angle_deg, 7)
           for z in (0.0, 40.0)]
    pts += [(r * math.sin(math.radians(a)), r * math.cos(math.radians(a)), z)
            for r in np.linspace(320.0, reg.r_max_mm, 3) for a in np.linspace(-reg.half_angle_deg, reg.half_angle_deg, 7)
            for z in (110.0, 160.0)]
    world = np.array(pts) * 1e-3
    for cam in twin.cameras:
        assert cam.visibility(world, margin_px=10.0) == [""] * len(world)
    body = {twin.arm_id + ((twin.joint_index[n] + 1) << 24) for n in ("waist", "shoulder")} | {twin.arm_id}
    for joints in _poses(twin, 3, seed=5, z_range=(50.0, 160.0)):
        twin.set_joints(joints)
        for ci in range(2):
            _, seg = twin.render_with_segmentation(ci, noise=False)
            seen = set(np.unique(seg).tolist()) & body  # base (-1 link), turret, upper arm
            assert not seen, (ci, joints, seen)


def test_stereo_geometry_and_no_roll(twin: Twin) -> None:
    twin.set_joints(vertical_ik(twin.model, 0.0, 380.0, 110.0))
    twin.rig.update()
    a, b = (cam.optical_axis for cam in twin.cameras)
    angle = math.degrees(math.acos(float(a @ b)))
    assert 60.0 <= angle <= 90.0, angle
    for cam in twin.cameras:
        low, high = cam.project(np.array([[0.0, 0.38, 0.0], [0.0, 0.38, 0.15]]))
        dv, du = high[1] - low[1], high[0] - low[0]
        assert dv < 0 and abs(du) < 0.2 * abs(dv)  # up in the world is up in the image


def test_geometric_observer_noise_and_clock() -> None:
    clock = SimulatedClock()
    with Twin(seed=23, clock=clock) as twin:
        x, y, _ = twin.object_position_mm()
        twin.set_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))
        exact = ground_truth(twin)
        obs = GeometricObserver(twin, seed=1, processing_time_s=0.01)
        assert obs.image_size == (512, 512)
        points = []
        t0 = clock.now()
        for k in range(200):
            o = obs.observe()
            assert o.timestamps[0] == o.timestamps[1] == pytest.approx(t0 + k * 0.05 + 0.04)
            points.append(o.gripper.point())
        assert clock.now() == pytest.approx(t0 + 200 * 0.05)
        dev = np.array(points) - exact.gripper.point()
        noise = twin.scene.cameras[0].noise_px
        assert np.abs(dev.mean(axis=0)).max() < 0.1
        assert np.allclose(dev.std(axis=0), noise, rtol=0.25)
        assert "gripper_mm" not in o.info and set(o.info) == {"source"}  # no ground truth leaks


def test_camera_sources_deliver_fresh_frames_on_frame_ticks() -> None:
    clock = SimulatedClock()
    with Twin(seed=24, clock=clock) as twin:
        src = [TwinCameraSource(twin, 0), TwinCameraSource(twin, 1)]
        with src[0], src[1]:
            f1, f2 = src[0].read(), src[1].read()
            assert f1.image.shape == (512, 512, 3) and f1.image.dtype == np.uint8
            assert f1.timestamp == f2.timestamp  # both cameras expose together
            g1, g2 = src[0].read(), src[1].read()
            assert g1.timestamp == pytest.approx(f1.timestamp + 0.04) and g1.index == f1.index + 1
            assert g2.timestamp == g1.timestamp
            assert src[0].name == "twin:camera1"
            clock.advance(0.5)  # a move happened: the next frame shows the scene after it
            x, y, _ = twin.object_position_mm()
            twin.set_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))
            h = src[0].read()
            assert h.timestamp >= clock.now() - 1e-9 and h.timestamp > g1.timestamp
            assert not np.array_equal(h.image, g1.image)


def test_vision_pipeline_consumes_rendered_frames() -> None:
    clock = SimulatedClock()
    with Twin(seed=3, clock=clock) as twin:
        x, y, _ = twin.object_position_mm()
        twin.set_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))
        truth = ground_truth(twin)
        observer = pipeline.VisionObserver.from_sources(TwinCameraSource(twin, 0), TwinCameraSource(twin, 1))
        with observer:
            obs = observer.observe()
        assert obs.gripper.valid and obs.object.valid, (obs.gripper.reasons, obs.object.reasons)
        blob = np.array([*truth.gripper_blob_uv[0], *truth.gripper_blob_uv[1]])
        assert np.abs(obs.gripper.point() - blob).max() < CENTROID_TOLERANCE_PX
        assert np.abs(obs.object.point() - truth.object.point()).max() < 2.0


def test_painted_table_equals_the_rendered_table() -> None:
    """The speed trick (render without the table, paint its lit colour into the
    background) gives the image that rendering the table gives."""
    with Twin(seed=3, render_table=True) as slow, Twin(seed=3) as fast:
        for t in (slow, fast):
            x, y, _ = t.object_position_mm()
            t.set_joints(vertical_ik(t.model, x, y, hover_height_mm(t.scene)))
        a, b = slow.render(0, noise=False), fast.render(0, noise=False)
        diff = np.abs(a.astype(int) - b.astype(int)).max(axis=2)
        assert (diff > 2).mean() < 1e-3  # only the object's contact line with the table
