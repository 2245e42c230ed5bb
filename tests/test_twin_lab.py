"""Lab conditions in the twin's images: light level and direction, shadows, exposure
drift, defocus, JPEG, table texture, distractors, dropped frames and camera 2's delay,
their events, the realistic scene, and the default scene's frames left as they were."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import cv2
import numpy as np
from sim_twin.twin.bullet import pb
import pytest

from movemaster.clock import SimulatedClock
from sim_twin.twin import Twin, TwinCameraSource, effects, load_scene
from sim_twin.twin.events import Event
from sim_twin.twin.lighting import SHADOW_DIRECT_FACTOR, table_gain, unit_light
from sim_twin.twin.placement import hover_height_mm, random_object_position, vertical_ik
from sim_twin.twin.scene import DEFAULT_SCENE_PATH, Scene, TableSpec, distractor_inner_radius_mm
from sim_twin.twin.sensor import CameraSensor
from sim_twin.twin.tabletop import texture_pattern
from vision.stereo import StereoGrabber

from test_twin_scene import _assert_refused  # the same check of a refused file

REALISTIC = DEFAULT_SCENE_PATH.parent / "realistic.toml"
#: Digests of seeded default-scene frames made before the lab options existed
#: (pybullet 3.2.7, API 202010061): the options off leave every pixel as it was.
DEFAULT_DIGESTS = ["71e6d7c8a5c4ad9afeb1", "4232d7e3b1d1203eb92d", "c17342a8eb7ed5754744"]
DIGEST_API = 202010061


def _scene(path: Path | None = None, **sections: dict) -> Scene:
    """The default (or ``path``'s) scene with some keys of some sections changed."""
    scene = load_scene(path)
    return dataclasses.replace(scene, **{k: dataclasses.replace(getattr(scene, k), **v) for k, v in sections.items()})


def _hover(twin: Twin, dz: float = 0.0) -> None:
    x, y, _ = twin.object_position_mm()
    twin.set_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene) + dz))


def _digest(img: np.ndarray) -> str:
    return hashlib.sha256(img.tobytes()).hexdigest()[:20]


# -- the default scene -----------------------------------------------------------------------
@pytest.mark.skipif(pb.getAPIVersion() != DIGEST_API, reason="digests recorded with another pybullet")
def test_default_scene_frames_are_unchanged() -> None:
    with Twin(seed=5) as t:
        _hover(t)
        got = [_digest(t.render(0)), _digest(t.render(1, noise=False))]
    with Twin(seed=6, clock=SimulatedClock()) as t:
        src = [TwinCameraSource(t, 0), TwinCameraSource(t, 1)]
        frames = [src[k % 2].read() for k in range(4)]
        got.append(_digest(frames[3].image))
    assert got == DEFAULT_DIGESTS
    assert [f.timestamp for f in frames] == [0.0, 0.0, 0.04, 0.04]


def test_realistic_scene_is_the_default_one_with_lab_keys() -> None:
    lab = {"cameras": {"pixel_noise"}, "table": {"texture", "texture_contrast", "texture_scale_mm", "texture_seed"},
           "distractors": {"count"}, "timing": {"drop_probability", "camera2_delay_s"},
           "render": {"ambient", "diffuse", "shadows", "exposure_drift", "exposure_frames", "defocus_px", "jpeg_quality"}}
    real, default = load_scene(REALISTIC), load_scene()
    for a, b in zip(real.cameras, default.cameras):
        assert {f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)} == lab["cameras"]
    for f in dataclasses.fields(Scene):
        if f.name in ("cameras", "origin", "events", "objects"):
            continue
        a, b = getattr(real, f.name), getattr(default, f.name)
        changed = {g.name for g in dataclasses.fields(a) if getattr(a, g.name) != getattr(b, g.name)}
        assert changed == lab.get(f.name, set()), f.name
    assert real.objects == default.objects == ()


# -- light -------------------------------------------------------------------------------------
def _before_after(twin: Twin, event: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(image, segmentation) of camera 1 without noise, and its image after ``event``."""
    before, seg = twin.render_with_segmentation(0, noise=False)
    twin.apply_event(event)
    return before, seg, twin.render(0, noise=False)


def test_light_level_dims_table_and_object_by_its_factor() -> None:
    with Twin(seed=7) as t:
        _hover(t)
        bright, seg, dim = _before_after(t, "light.level*0.6")
    for where in (seg == -1, seg == t.object_id):
        ratio = dim[where].astype(float).sum() / bright[where].astype(float).sum()
        assert ratio == pytest.approx(0.6, abs=0.01)


def test_light_direction_events_turn_the_lamp() -> None:
    with Twin(seed=7) as t:
        _hover(t)
        before, seg, turned = _before_after(t, "light.azimuth+90")
        # The table (facing up) only sees the elevation; the cylinder's sides the azimuth.
        table = cv2.erode((seg == -1).view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)  # not the edges' blend
        assert np.array_equal(turned[table], before[table])
        assert np.abs(turned[seg == t.object_id].astype(int) - before[seg == t.object_id]).mean() > 5
        t.apply_event("light.elevation=30")
        low = t.render(0, noise=False)
        assert unit_light(t.scene.render)[2] == pytest.approx(0.5)
        assert low[seg == -1].mean() < turned[seg == -1].mean() - 5


def _shadow_twins(**render: object) -> tuple[Twin, Twin]:
    scene = _scene(render={"shadows": True, "ambient": 0.35, "diffuse": 0.75, **render})
    return Twin(scene=dataclasses.replace(scene, render=dataclasses.replace(scene.render, paint_table=False)), seed=3), Twin(scene=scene, seed=3)


def test_painted_shadow_agrees_with_ray_tests_and_the_rendered_table() -> None:
    """The painted table's shadow (light view warped onto the table) against ray tests
    from table points to the light, and against the renderer's shadow on a rendered table."""
    rendered, painted = _shadow_twins()
    with rendered, painted:
        for t in (rendered, painted):
            _hover(t)
        r = painted.scene.render
        eye = unit_light(r) * r.light_distance_m
        for ci in range(2):
            img, seg = painted.render_with_segmentation(ci, noise=False)
            shaded = np.all(img == painted.rig.table.shadow_bgr, axis=2)
            cam = painted.cameras[ci]
            # The table points 4000 random background pixels see (the image is distorted: undistort).
            rows, cols = np.nonzero(seg == -1)
            pick = np.random.default_rng(ci).choice(len(rows), 4000, replace=False)
            pix = np.stack([cols[pick], rows[pick]], 1).astype(np.float64)
            und = cv2.undistortPoints(pix.reshape(-1, 1, 2), cam.k, cam.dist).reshape(-1, 2)
            rays = np.c_[und, np.ones(len(und))] @ cam.r_cw  # world directions
            s = -cam.centre[2] / rays[:, 2]
            points = cam.centre + s[:, None] * rays
            points[:, 2] = 1e-4
            hits = painted.client.rayTestBatch(points.tolist(), [eye.tolist()] * len(points))
            truth = np.array([h[0] >= 0 for h in hits])
            assert 0.1 < truth.mean() < 0.9  # the arm's shadow lies across the table here
            assert (shaded[rows[pick], cols[pick]] == truth).mean() > 0.985
            slow = rendered.render(ci, noise=False)
            assert (np.abs(slow.astype(int) - img).max(axis=2) > 3).mean() < 0.025  # the shadow's jagged edges
        gain, dark = table_gain(r), table_gain(r, shadowed=True)
        lambert = unit_light(r)[2]
        assert dark[0] / gain[0] == pytest.approx((r.ambient + SHADOW_DIRECT_FACTOR * r.diffuse * lambert) / (r.ambient + r.diffuse * lambert))


def test_shadows_can_be_switched_by_an_event() -> None:
    with Twin(seed=3) as t:
        _hover(t)
        plain, _, shadowed = _before_after(t, "light.shadows=1")
        t.apply_event("light.shadows=0")
        assert np.array_equal(t.render(0, noise=False), plain)
    assert (np.abs(shadowed.astype(int) - plain).max(axis=2) > 3).mean() > 0.05


# -- the camera's own effects -------------------------------------------------------------------
def test_exposure_gain_walks_about_one() -> None:
    sensor = CameraSensor(_scene(render={"exposure_drift": 0.05, "exposure_frames": 20.0}).render, np.random.default_rng(1))
    gains = np.array([sensor.next_gain() for _ in range(20000)])
    assert np.mean(gains) == pytest.approx(1.0, abs=0.01) and np.std(gains) == pytest.approx(0.05, rel=0.15)
    lag1 = np.corrcoef(gains[:-1], gains[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-1 / 20.0), abs=0.02)
    with Twin(scene=_scene(render={"exposure_drift": 0.05}), seed=2) as t:
        _hover(t)
        clean, seg = t.render_with_segmentation(0, noise=False)
        frames = [t.render(0) for _ in range(3)]
    table = seg == -1
    means = [f[table].mean() / clean[table].mean() for f in frames]
    assert len({round(m, 4) for m in means}) == 3 and all(abs(m - 1.0) < 0.25 for m in means)


def test_defocus_and_jpeg_are_the_effects_functions_applied_to_the_frame() -> None:
    with Twin(seed=4) as sharp, Twin(scene=_scene(render={"defocus_px": 1.5, "jpeg_quality": 40}), seed=4) as soft:
        for t in (sharp, soft):
            _hover(t)
        a, b = sharp.render(1, noise=False), soft.render(1, noise=False)
    assert np.array_equal(b, effects.jpeg(effects.defocus(a, 1.5), 40))


def _blockiness(img: np.ndarray) -> float:
    """Mean step across 8x8 block edges over the mean step inside blocks (1: no blocks)."""
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)
    steps = np.abs(np.diff(grey, axis=1)).mean(axis=0)
    edge = (np.arange(steps.size) % 8) == 7
    return float(steps[edge].mean() / steps[~edge].mean())


def test_jpeg_quality_shows_as_blockiness() -> None:
    """On a textured table (a flat one leaves JPEG nothing to lose) block edges show the
    more, the lower the quality."""
    values = []
    with Twin(scene=_scene(table={"texture": "concrete"}), seed=4) as t:
        _hover(t)
        for quality in (0, 90, 60, 30):
            t.apply_event(f"render.jpeg={quality}")
            values.append(_blockiness(t.render(0)))
    assert values[0] < 1.1 and values[2] > 1.5
    assert values == sorted(values)


# -- table texture ---------------------------------------------------------------------------------
def test_table_texture_is_fixed_to_the_table_and_unsaturated() -> None:
    scene = _scene(table={"texture": "concrete", "texture_contrast": 0.1, "texture_scale_mm": 30.0})
    with Twin(scene=scene, seed=8) as t:
        t.set_joints(vertical_ik(t.model, 0.0, 380.0, 150.0))
        flat = t.rig.table.lit_bgr
        # Table points both cameras see: their image brightness must agree (same texel).
        g = np.random.default_rng(0)
        pts = np.c_[g.uniform(-0.25, 0.25, 3000), g.uniform(0.5, 0.7, 3000), np.zeros(3000)]
        samples, seen = [], np.ones(len(pts), bool)
        for ci, cam in enumerate(t.cameras):
            img, seg = t.render_with_segmentation(ci, noise=False)
            uv = cam.project(pts)
            seen &= np.array([r == "" for r in cam.visibility(pts, uv, margin_px=1.0)])
            u, v = (np.clip(np.rint(c), 0, n - 1).astype(int) for c, n in ((uv[:, 0], cam.width), (uv[:, 1], cam.height)))
            seen &= seg[v, u] == -1
            grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
            samples.append(cv2.remap(grey, uv[:, 0].astype(np.float32)[None], uv[:, 1].astype(np.float32)[None], cv2.INTER_LINEAR)[0])
            table = img[seg == -1].astype(float)
            hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[seg == -1]
            assert np.percentile(hsv[:, 1], 99) < 64  # unsaturated: no colour threshold sees it
            rel = table.mean(axis=1) / np.mean(flat)
            assert rel.mean() == pytest.approx(1.0, abs=0.03) and rel.std() == pytest.approx(0.1, rel=0.3)
    assert seen.sum() > 1000
    assert np.corrcoef(samples[0][seen], samples[1][seen])[0, 1] > 0.85


def test_texture_patterns_are_seeded_by_the_scene() -> None:
    def pattern(seed: int, kind: str = "wood") -> np.ndarray:
        return texture_pattern(TableSpec(texture=kind, texture_seed=seed), (300, 200), 2.0)

    a = pattern(1)
    assert a.shape == (300, 200) and abs(a.mean()) < 1e-5 and a.std() == pytest.approx(1.0, abs=1e-4)
    assert np.array_equal(a, pattern(1)) and not np.array_equal(a, pattern(2))
    assert not np.array_equal(a, pattern(1, "concrete"))


# -- distractors -------------------------------------------------------------------------------------
def test_distractors_lie_seeded_outside_the_placement_region_and_are_seen() -> None:
    scene = _scene(distractors={"count": 6})
    with Twin(scene=scene, seed=11) as t, Twin(scene=scene, seed=11) as same, Twin(scene=scene, seed=12) as other:
        assert t.distractors == same.distractors != other.distractors and len(t.distractors) == 6
        inner = distractor_inner_radius_mm(scene)
        for i, d in enumerate(t.distractors):
            assert math.hypot(d.x_mm, d.y_mm) - d.footprint_mm >= inner - 1e-9
            for e in t.distractors[i + 1:]:
                assert math.hypot(d.x_mm - e.x_mm, d.y_mm - e.y_mm) >= d.footprint_mm + e.footprint_mm + scene.distractors.gap_mm
        assert {d.colour for d in t.distractors} == set(scene.distractors.colours)
        t.set_joints(t.model.nest_joints_deg)  # the arm out of the views: nothing hides a distractor
        seen = 0
        for ci, cam in enumerate(t.cameras):
            _, seg = t.render_with_segmentation(ci, noise=False)
            for d, body in zip(t.distractors, t.distractor_ids):
                mask = seg == body
                if mask.sum() < 50:
                    continue
                seen += 1
                centre = np.array([[d.x_mm, d.y_mm, d.top_mm / 2.0]]) * 1e-3
                rows, cols = np.nonzero(mask)
                # The blob's centroid lies near the image of the body's centre (a fraction of its size).
                uv = cam.project(centre)[0]
                assert np.hypot(cols.mean() - uv[0], rows.mean() - uv[1]) < 0.3 * math.sqrt(mask.sum())
        assert seen >= 6
        # Random object placements never come near one.
        region_out = scene.object.region.r_max_mm + scene.object.radius_mm
        for _ in range(30):
            x, y = random_object_position(t)
            assert math.hypot(x, y) + scene.object.radius_mm <= region_out + 1e-9
            assert all(math.hypot(x - d.x_mm, y - d.y_mm) > d.footprint_mm + scene.object.radius_mm for d in t.distractors)


# -- frame timing --------------------------------------------------------------------------------------
def _ticks(scene: Scene, n: int) -> tuple[list[int], int]:
    """Frame ticks of camera 1's first ``n`` reads, and the ticks it dropped."""
    with Twin(scene=scene, seed=9, clock=SimulatedClock()) as t:
        src = TwinCameraSource(t, 0)
        return [round(src.read().timestamp / 0.04) for _ in range(n)], src.dropped


def test_dropped_frames_skip_a_tick_and_the_grabber_pairs_the_next() -> None:
    scene = _scene(timing={"drop_probability": 0.3, "camera2_delay_s": 0.006})
    ticks, dropped = _ticks(scene, 12)
    assert sum(b - a - 1 for a, b in zip(ticks, ticks[1:])) + ticks[0] == dropped and dropped >= 1
    assert _ticks(scene, 12) == (ticks, dropped)  # seeded by the twin's seed
    with Twin(scene=scene, seed=9, clock=SimulatedClock()) as t:
        a, b = TwinCameraSource(t, 0), TwinCameraSource(t, 1)
        with StereoGrabber(a, b) as grabber:
            pairs = [grabber.grab(1.0) for _ in range(12)]
    assert all(p.skew == pytest.approx(0.006) for p in pairs)
    starts = [round(p.timestamps[0] / 0.04) for p in pairs]
    assert all(n > m for m, n in zip(starts, starts[1:]))
    assert starts[-1] - starts[0] > 11 and a.dropped + b.dropped > 0  # ticks were skipped, the next one paired


def test_camera2_frames_come_later_by_its_delay() -> None:
    with Twin(scene=_scene(timing={"camera2_delay_s": 0.008}), seed=9, clock=SimulatedClock()) as t:
        a, b = TwinCameraSource(t, 0), TwinCameraSource(t, 1)
        for _ in range(3):
            fa, fb = a.read(), b.read()
            assert fb.timestamp - fa.timestamp == pytest.approx(0.008)
            assert t.clock.now() == pytest.approx(fb.timestamp)


# -- events and bad values ---------------------------------------------------------------------------------
def test_lab_events_apply_at_their_trial() -> None:
    events = tuple(Event.parse(e) for e in ("render.jpeg=60@2", "light.level*0.6@3", "timing.drop=0.1@3", "render.defocus=1@4"))
    with Twin(scene=dataclasses.replace(load_scene(), events=events), seed=7) as t:
        _hover(t)
        first, seg = t.render_with_segmentation(0, noise=False)
        assert t.apply_events_for_trial(1) == []
        assert [str(e) for e in t.apply_events_for_trial(2)] == ["render.jpeg=60@2"]
        assert t.scene.render.jpeg_quality == 60 and t.scene.render.light_level == 1.0
        t.apply_events_for_trial(3)
        r = t.scene.render
        assert (r.light_level, t.scene.timing.drop_probability, r.defocus_px) == (0.6, 0.1, 0.0)
        dim = t.render(0, noise=False)
        assert dim[seg == -1].astype(float).mean() / first[seg == -1].mean() == pytest.approx(0.6, abs=0.02)
        t.apply_events_for_trial(4)
        assert t.scene.render.defocus_px == 1.0


@pytest.mark.parametrize("event, words", [
    ("light.colour=1", ["light field", "level"]),
    ("render.jpeg=101", ["[render] jpeg_quality", "<= 100"]),
    ("light.level=-1", ["[render] light_level", ">= 0"]),
    ("light.elevation+80", ["elevation", "-90..90"]),
    ("timing.delay=0.03", ["[timing] camera2_delay_s", "frame_time_s"]),
])
def test_bad_lab_events_are_refused(event: str, words: list[str]) -> None:
    with Twin(seed=1) as t, pytest.raises(ValueError) as info:
        t.apply_event(event)
    assert all(w in str(info.value) for w in words), str(info.value)


@pytest.mark.parametrize("old, new, words", [
    ("jpeg_quality = 75", "jpeg_quality = 101", ["[render] jpeg_quality", "<= 100"]),
    ("jpeg_quality = 75", "jpeg_quality = 75.5", ["[render] jpeg_quality", "whole number"]),
    ("defocus_px = 1.0", "defocus_px = -1.0", ["[render] defocus_px", ">= 0"]),
    ("shadows = true", "shadows = 1", ["[render] shadows", "true or false"]),
    ("shadows = true", "shadows = true\nlight_level = 5.0", ["[render] light_level", "<= 4"]),
    ("exposure_frames = 25.0", "exposure_frames = 0.5", ["[render] exposure_frames", ">= 1"]),
    ("light_direction = [0.4, -0.6, 1.0]", "light_direction = [0.0, 0.001, 1.0]", ["[render] light_direction", "off the vertical"]),
    ('texture = "wood"', 'texture = "marble"', ["[table] texture", "'marble'"]),
    ("texture_contrast = 0.06", "texture_contrast = 0.9", ["[table] texture_contrast", "<= 0.5"]),
    ("shadows = true", "shadows = true\npaint_table = false", ["[table] texture", "paint_table"]),
    ("count = 4", "count = -1", ["[distractors] count", ">= 0"]),
    ("count = 4", "count = 4\nradius_mm = [30.0, 10.0]", ["[distractors] radius_mm", "least"]),
    ("count = 4", "count = 4\ncolours = [[2.0, 0.0, 0.0]]", ["[distractors] colours[0][0]", "<= 1"]),
    ("count = 4", 'count = 4\nshapes = ["cone"]', ["[distractors] shapes[0]", "'cone'"]),
    ("count = 4", "count = 4\nshapes = []", ["[distractors] shapes", "at least one"]),
    ("count = 4", "count = 4\nr_far_mm = 500.0", ["[distractors] r_far_mm", "no room"]),
    ("drop_probability = 0.02", "drop_probability = 0.9", ["[timing] drop_probability", "<= 0.5"]),
    ("camera2_delay_s = 0.006", "camera2_delay_s = 0.03", ["[timing] camera2_delay_s", "< frame_time_s / 2"]),
    ('name = "camera1"', 'name = "light"', ["cameras", "'light'", "event target"]),
])
def test_bad_lab_values_name_the_file_and_the_key(tmp_path: Path, old: str, new: str, words: list[str]) -> None:
    text = REALISTIC.read_text(encoding="utf-8")
    assert old in text, old
    path = tmp_path / "lab.toml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    _assert_refused(str(path), words, load_scene, path)


def test_realistic_scene_renders_everything_at_once() -> None:
    with Twin(scene=REALISTIC, seed=2, clock=SimulatedClock()) as t:
        _hover(t)
        a, b = TwinCameraSource(t, 0), TwinCameraSource(t, 1)
        fa, fb = a.read(), b.read()
        assert fa.image.shape == (512, 512, 3) and fb.timestamp - fa.timestamp == pytest.approx(0.006, abs=0.04)
        _, seg = t.render_with_segmentation(0)
        assert len(t.distractor_ids) == 4 and any((seg == d).any() for d in t.distractor_ids)
        assert t.rig.sensors[0].active and t.rig.table.shadow is not None
