"""Colour-blob detection on synthetic images with exactly known ground truth."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from movemaster.tomlconf import ConfigError
from vision import synthetic as S
from vision.config import (
    GRIPPER_RGB,
    OBJECT_RGB,
    HSVRange,
    VisionConfig,
    load_config,
    rgb_to_opencv_hsv,
    to_toml,
)
from vision.detect import ImageView, detect
from vision.draw import draw_detections

CFG = VisionConfig()
GRIPPER = CFG.gripper
OBJECT = CFG.object
CHROMA = dataclasses.replace(GRIPPER, centroid="chroma")


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


#: Accuracy loops use small images: the detector does not care, the test runs faster.
SMALL = (192, 192)
SLOPE = 30.0 * 192 / 512  # the brightness gradient of a 512 px background


def _centre(rng: np.random.Generator, margin: float = 60.0, side: int = 512) -> tuple[float, float]:
    return (margin + rng.random() * (side - 2 * margin), margin + rng.random() * (side - 2 * margin))


# ---------------------------------------------------------------- colours and config
def test_default_ranges_contain_the_scene_colours_and_exclude_grey() -> None:
    g, o = rgb_to_opencv_hsv(GRIPPER_RGB), rgb_to_opencv_hsv(OBJECT_RGB)
    assert GRIPPER.colour.contains(*g) and not OBJECT.colour.contains(*g)
    assert OBJECT.colour.contains(*o) and not GRIPPER.colour.contains(*o)
    # Shaded versions (darker) stay inside; anything with saturation below 0.25 is outside.
    for k in (0.5, 0.75):
        assert GRIPPER.colour.contains(*rgb_to_opencv_hsv(tuple(c * k for c in GRIPPER_RGB)))
        assert OBJECT.colour.contains(*rgb_to_opencv_hsv(tuple(c * k for c in OBJECT_RGB)))
    for hue in range(0, 180, 5):
        grey_ish = (hue, 63, 200)
        assert not GRIPPER.colour.contains(*grey_ish) and not OBJECT.colour.contains(*grey_ish)


def test_hue_range_wrapping_through_zero_finds_reds_on_both_sides() -> None:
    red = HSVRange(hue=(170, 10))
    assert red.wraps
    img = S.background()
    S.draw_disc(img, (150.0, 200.0), 9, (0.9, 0.05, 0.12))  # hue ~176
    S.draw_disc(img, (350.0, 200.0), 9, (0.9, 0.12, 0.05))  # hue ~3
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    mask = red.mask(hsv)
    assert mask[200, 150] == 255 and mask[200, 350] == 255 and mask[100, 100] == 0


def test_config_loads_from_toml_and_round_trips(tmp_path) -> None:
    path = tmp_path / "vision.toml"
    path.write_text('[gripper]\nhue = [50, 80]\nmin_area = 30\n\n[tracker]\nwindow = 96\n\n[stereo]\ntolerance = 0.005\n')
    cfg = load_config(path)
    assert cfg.gripper.colour.hue == (50, 80) and cfg.gripper.min_area == 30
    assert cfg.gripper.colour.saturation == GRIPPER.colour.saturation  # untouched default
    assert cfg.tracker.window == 96 and cfg.stereo.tolerance == 0.005
    assert cfg.object == OBJECT
    _assert_round_trip(tmp_path, cfg)
    bad = tmp_path / "bad.toml"
    bad.write_text("[gripper]\nhue_range = [1, 2]\n")
    with pytest.raises(ValueError, match="hue_range"):
        load_config(bad)
    with pytest.raises(ValueError):
        HSVRange(hue=(0, 200))


def _assert_round_trip(tmp_path, cfg: VisionConfig) -> None:
    """The configuration written as TOML loads back equal."""
    again = tmp_path / "again.toml"
    again.write_text(to_toml(cfg.to_dict()))
    assert load_config(again) == cfg


@pytest.mark.parametrize(
    "text, words",
    [
        ("[gripper]\nmin_area = \"30\"\n", ["[gripper] min_area", "whole number", "'30'"]),
        ("[gripper]\nmin_area = 12.5\n", ["[gripper] min_area", "whole number"]),
        ("[object]\nhue = [0, 200]\n", ["[object] hue[1]", "<= 179", "200"]),
        ("[object]\nhue = 9\n", ["[object] hue", "list of 2"]),
        ("[gripper]\nsaturation = [-1, 255]\n", ["[gripper] saturation[0]", ">= 0"]),
        ("[gripper]\nmin_solidity = 1.5\n", ["[gripper] min_solidity", "<= 1", "1.5"]),
        ("[gripper]\nmin_area = 0\n", ["[gripper] min_area", "> 0"]),
        ("[gripper]\nmin_area = 500\nmax_area = 100\n", ["[gripper]", "min_area <= max_area"]),
        ("[gripper]\nshape = \"cube\"\n", ["[gripper] shape", "'sphere'"]),
        ("[gripper]\nname = \"marker\"\n", ["[gripper]", "unknown key", "name", "hue"]),
        ("[gripper]\nhue_range = [1, 2]\n", ["[gripper]", "unknown key", "hue_range", "known: hue, saturation, value"]),
        ("[tracker]\nwindow = 0\n", ["[tracker] window", "> 0"]),
        ("[tracker]\nwindwo = 64\n", ["[tracker]", "unknown key", "windwo"]),
        ("[stereo]\ntolerance = -0.01\n", ["[stereo] tolerance", ">= 0"]),
        ("[stereo]\ntimeout = true\n", ["[stereo] timeout", "a number"]),
        ("image_size = [512]\n", ["image_size", "2 values"]),
        ("image_size = [640, -480]\n", ["image_size[1]", "> 0"]),
        ("[camera]\nfps = 30\n", ["top level", "unknown key", "camera"]),
        ("gripper = 3\n", ["gripper", "table"]),
        ("[vision.tracker]\nmargin = -1\n", ["[vision.tracker] margin", ">= 0"]),
        ("[gripper\n", ["not valid TOML"]),
    ],
)
def test_bad_config_files_name_the_file_and_the_key(tmp_path, text: str, words: list[str]) -> None:
    path = tmp_path / "bad-vision.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert str(path) in message and "Traceback" not in message
    for w in words:
        assert w in message, (w, message)


def test_config_under_a_vision_table_and_a_missing_file(tmp_path) -> None:
    path = tmp_path / "rig.toml"
    path.write_text("[vision]\nimage_size = [640, 480]\n\n[vision.gripper]\nvalue = [60, 255]\n")
    cfg = load_config(path)
    assert cfg.image_size == (640, 480) and cfg.gripper.colour.value == (60, 255)
    assert cfg.gripper.colour.hue == GRIPPER.colour.hue and cfg.object == OBJECT
    with pytest.raises(ConfigError, match="cannot read .*missing.toml"):
        load_config(tmp_path / "missing.toml")


# ---------------------------------------------------------------- sub-pixel accuracy
def test_flat_discs_subpixel_exact_with_chroma_weighting() -> None:
    rng = _rng(1)
    mask_err, chroma_err = [], []
    for _ in range(40):
        img = S.background(SMALL, gradient=SLOPE)
        truth = S.draw_disc(img, _centre(rng, 30, SMALL[0]), 3.5 + rng.random() * 12)
        img = S.add_noise(img, 2.0, rng)
        d, dc = detect(img, GRIPPER), detect(img, CHROMA)
        assert d.valid and dc.valid, (d.reason, dc.reason)
        mask_err.append(math.dist(d.uv, truth.centroid))
        chroma_err.append(math.dist(dc.uv, truth.centroid))
    assert max(chroma_err) < 0.06
    assert np.median(mask_err) < 0.15 and max(mask_err) < 0.3


def test_shaded_spheres_with_noise_and_blur() -> None:
    rng = _rng(2)
    errs = []
    for _ in range(30):
        img = S.background(SMALL, gradient=SLOPE)
        truth = S.draw_sphere(img, _centre(rng, 30, SMALL[0]), 4 + rng.random() * 12)
        img = S.add_noise(S.blur(img, 0.8), 3.0, rng)
        d = detect(img, GRIPPER)
        assert d.valid, d.reason
        errs.append(math.dist(d.uv, truth.centroid))
    assert np.median(errs) < 0.15 and max(errs) < 0.35


def test_cylinders_with_noise_and_blur() -> None:
    rng = _rng(3)
    errs = []
    for _ in range(20):
        img = S.background(SMALL, gradient=SLOPE)
        r = 8 + rng.random() * 10
        truth = S.draw_cylinder(img, _centre(rng, 60, SMALL[0]), r, r * (1 + rng.random() * 1.5), tilt=0.3 + rng.random() * 0.4)
        img = S.add_noise(S.blur(img, 0.8), 3.0, rng)
        d = detect(img, OBJECT)
        assert d.valid, d.reason
        errs.append(math.dist(d.uv, truth.centroid))
    assert np.median(errs) < 0.15 and max(errs) < 0.4


def test_full_scene_both_targets_share_one_hsv_view() -> None:
    img, truth = S.scene(noise=3.0, blur_sigma=0.7, seed=4)
    view = ImageView(img)
    for t in (GRIPPER, OBJECT):
        d = detect(view, t)
        assert d.valid and math.dist(d.uv, truth[t.name].centroid) < 0.3
        assert abs(d.area - truth[t.name].area) < 0.1 * truth[t.name].area


# ---------------------------------------------------------------- nothing there
def test_no_false_detection_on_frames_without_markers() -> None:
    rng = _rng(5)
    for k in range(8):
        img = S.background(gradient=80.0)
        # Clutter as the scene allows it (saturation below 0.25): bars of every hue and
        # brightness, and a dark noisy corner.
        for _ in range(12):
            hsv = np.uint8([[[rng.integers(0, 180), rng.integers(0, 60), rng.integers(25, 245)]]])
            colour = tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
            S.draw_bar(img, _centre(rng, 10), _centre(rng, 10), 3 + rng.random() * 20, colour)
        img[:60, :60] = 15
        if k % 2:
            img = S.blur(img, 0.6)
        img = S.add_noise(img, 4.0, rng)
        for t in (GRIPPER, OBJECT):
            d = detect(img, t)
            assert not d.valid and d.uv is None
            assert d.kind == "none", d.reason
            assert d.reason.startswith("nothing found")


# ---------------------------------------------------------------- distractors
def test_similar_distractor_of_similar_size_is_ambiguous_not_averaged() -> None:
    img = S.background()
    S.draw_sphere(img, (200.4, 250.2), 8)
    S.draw_sphere(img, (330.0, 180.0), 7, (0.2, 0.75, 0.1))  # a slightly different green
    img = S.add_noise(img, 2.0, _rng(6))
    d = detect(img, GRIPPER)
    assert d.kind == "ambiguous" and d.uv is None and not d.valid
    assert "2 candidates" in d.reason and "at (200." in d.reason and ("at (329." in d.reason or "at (330." in d.reason)


def test_elongated_distractor_is_rejected_and_the_marker_found() -> None:
    img = S.background()
    truth = S.draw_sphere(img, (200.4, 250.2), 8)
    S.draw_bar(img, (300, 100), (420, 160), 9, (51, 204, 26))  # same green, a cable
    img = S.add_noise(img, 2.0, _rng(7))
    d = detect(img, GRIPPER)
    assert d.valid and math.dist(d.uv, truth.centroid) < 0.3
    assert d.candidates == 2 and "ignored" in d.note


def test_small_distractor_is_ignored_without_pulling_the_centroid() -> None:
    img = S.background()
    truth = S.draw_sphere(img, (260.2, 240.7), 10)
    S.draw_disc(img, (400.0, 400.0), 2.6)  # a speck of the same colour, far smaller
    d = detect(S.add_noise(img, 2.0, _rng(8)), GRIPPER)
    assert d.valid and math.dist(d.uv, truth.centroid) < 0.3


def test_object_and_gripper_colours_do_not_confuse_each_other() -> None:
    img = S.background()
    S.draw_sphere(img, (200.0, 200.0), 9)
    d = detect(img, OBJECT)
    assert d.kind == "none"


def test_absolute_size_limits_reject() -> None:
    img = S.background()
    S.draw_disc(img, (200.0, 200.0), 1.6)  # ~8 px: above noise, below min_area
    d = detect(img, GRIPPER)
    assert not d.valid and d.kind in ("size", "none")
    img = S.background()
    S.draw_disc(img, (256.0, 256.0), 60.0)  # ~11000 px > max_area 8000
    d = detect(img, GRIPPER)
    assert d.kind == "size" and "maximum" in d.reason


# ---------------------------------------------------------------- occlusion and border
def test_partial_occlusion_never_passes_a_shifted_centroid() -> None:
    """An unsaturated bar slides over the sphere: every detection is either flagged or accurate."""
    rng = _rng(9)
    flagged = 0
    for k in range(30):
        img = S.background(SMALL, gradient=SLOPE)
        centre = (90.3, 100.6)
        truth = S.draw_sphere(img, centre, 9)
        edge = centre[0] + 12 - k * 0.8  # bar's left edge from outside to beyond the middle
        S.draw_bar(img, (edge + 10, 40), (edge + 10, 160), 20, (90, 92, 95))
        d = detect(S.add_noise(img, 2.0, rng), GRIPPER)
        if d.valid:
            assert math.dist(d.uv, truth.centroid) < 0.6, (k, d.uv, truth.centroid)
        else:
            flagged += 1
            assert d.kind in ("occluded", "shape", "size", "none"), d.reason
    assert flagged >= 15


def test_occlusion_with_straight_edge_flagged_by_expected_area() -> None:
    img = S.background()
    S.draw_cylinder(img, (250.0, 250.0), 12, 30)
    whole = detect(img, OBJECT)
    assert whole.valid
    cv2.rectangle(img, (230, 225), (270, 246), (100, 100, 100), -1)  # hides the upper part
    cut = detect(img, OBJECT)
    assert cut.valid and math.dist(cut.uv, whole.uv) > 3.0  # the shift occlusion causes
    flagged = detect(img, OBJECT, expected_area=whole.area)
    assert flagged.kind == "occluded" and flagged.occluded and flagged.uv is None
    assert "expected" in flagged.reason


def test_blob_touching_the_image_border_is_invalid() -> None:
    img = S.background()
    S.draw_sphere(img, (3.0, 250.0), 8)
    d = detect(img, GRIPPER)
    assert d.kind == "border" and d.uv is None and "border" in d.reason


def test_window_search_and_window_edge() -> None:
    img = S.background()
    truth = S.draw_sphere(img, (200.3, 210.6), 8)
    S.draw_sphere(img, (400.0, 400.0), 8)  # outside the window: not seen there
    d = detect(img, GRIPPER, roi=(170, 180, 64, 64))
    assert d.valid and d.search == "window" and math.dist(d.uv, truth.centroid) < 0.3
    edge = detect(img, GRIPPER, roi=(200, 180, 64, 64))
    assert edge.kind == "window" and edge.uv is None


def test_draw_detections_marks_valid_and_invalid() -> None:
    img, _ = S.scene()
    g, o = detect(img, GRIPPER), detect(img, dataclasses.replace(OBJECT, expected_area=10_000.0))
    out = draw_detections(img, [g, o], label="cam")
    assert out.shape == img.shape and not np.array_equal(out, img)
    assert (out != img).any(axis=2).sum() > 50


# ---------------------------------------------------------------- the chromaticity model
def test_chroma_ranges_survive_light_changes_and_exclude_grey() -> None:
    from vision.config import ChromaRange

    for t, rgb, other in ((GRIPPER, GRIPPER_RGB, OBJECT), (OBJECT, OBJECT_RGB, GRIPPER)):
        assert t.colour_model == "chroma" and isinstance(t.classifier, ChromaRange)
        for gain in (0.25, 0.6, 1.0, 1.4):
            b, g, r = (min(255.0, 255.0 * c * gain) for c in rgb[::-1])
            assert t.chroma.contains(b, g, r), (t.name, gain)
            assert not other.chroma.contains(b, g, r)
        for grey in (20, 90, 160, 250):
            for tint in ((0, 0, 0), (12, 0, -12), (-12, 6, 6)):
                px = [min(max(grey + d, 0), 255) for d in tint]
                assert not t.chroma.contains(*px), (t.name, px)
        # Too dark to judge: below the brightness floor.
        assert not t.chroma.contains(*(c * 255.0 * 0.02 for c in rgb[::-1]))


def test_old_hsv_files_keep_the_hsv_model_and_chroma_keys_load(tmp_path, caplog) -> None:
    old = tmp_path / "old.toml"
    old.write_text("[gripper]\nhue = [50, 80]\nmin_fill = 0.85\n")
    with caplog.at_level("WARNING", logger="vision.config"):
        cfg = load_config(old)
    assert cfg.gripper.colour_model == "hsv" and cfg.gripper.classifier == cfg.gripper.colour
    assert cfg.object.colour_model == "chroma"
    assert any("min_fill" in r.getMessage() and "no longer used" in r.getMessage() for r in caplog.records)
    new = tmp_path / "new.toml"
    new.write_text("[gripper]\nchroma = [0.1, 0.7]\nchroma_min = 0.35\nbrightness_floor = 8\n")
    cfg = load_config(new)
    assert cfg.gripper.colour_model == "chroma" and cfg.gripper.chroma.chroma == (0.1, 0.7)
    assert cfg.gripper.chroma.chroma_min == 0.35 and cfg.gripper.chroma.brightness_floor == 8.0
    _assert_round_trip(tmp_path, cfg)
    both = tmp_path / "both.toml"
    both.write_text("[gripper]\nhue = [50, 80]\nchroma = [0.1, 0.7]\n")
    with pytest.raises(ConfigError, match="colour_model"):
        load_config(both)
    grey = tmp_path / "grey.toml"
    grey.write_text("[gripper]\nchroma = [0.333, 0.333]\n")
    with pytest.raises(ConfigError, match="grey"):
        load_config(grey)
    explicit = tmp_path / "explicit.toml"
    explicit.write_text('[gripper]\ncolour_model = "chroma"\nhue = [50, 80]\nchroma = [0.1, 0.7]\n')
    assert load_config(explicit).gripper.colour_model == "chroma"


def test_the_hsv_model_still_detects(tmp_path) -> None:
    hsv = dataclasses.replace(GRIPPER, colour_model="hsv")
    img, truth = S.scene(noise=2.0, seed=2)
    d = detect(img, hsv)
    assert d.valid and math.dist(d.uv, truth["gripper"].centroid) < 0.3 and d.sigma > 0


def test_a_sliver_off_the_marker_is_measured_with_a_sigma() -> None:
    """The failure that cost grasps: an occluder takes a sliver off the marker."""
    img = S.background(SMALL, gradient=SLOPE)
    truth = S.draw_sphere(img, (90.3, 100.6), 9)
    whole = detect(img, GRIPPER)
    S.draw_bar(img, (100.0, 40.0), (100.0, 160.0), 6, (90, 92, 95))  # hides the right edge
    d = detect(S.add_noise(img, 2.0, _rng(3)), GRIPPER)
    assert d.valid, d.reason
    assert math.dist(d.uv, truth.centroid) < 0.3
    assert d.sigma > whole.sigma and d.hidden > 0.02
