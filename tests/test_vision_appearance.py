"""The appearance learner (vision.appearance) learns the gripper's marker and the object
from stereo looks around known motions, of any hue, with look-alikes about; the learned
configuration finds both at their true centroids on fresh images under another light;
it refuses with a clear reason; and the learned model follows a drifting light within
bounds (vision.appearance_model).

The rig is synthetic (vision.synthetic): things drawn at known places in two 512x512
images, each on the gripper (moved by a gripper look), on the turret (never moved: the
cameras ride on it) or in the world (shifted by a turret look, a waist turn). The slow
tests learn from the twin's renders (default and realistic scenes) and compare with its
ground truth and with the built-in ranges, which are the twin's exact colours.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from vision import synthetic as S
from vision.appearance import (AmbiguousObjectError, Hint, LearningError, Look, MarkerNotFoundError, ObjectNotFoundError,
                               learn_appearance, parse_hint)
from vision.appearance_model import FLOOR_DARK, FOLLOW_DRIFT_MAX, LossWatch, TargetModel, detection_pixels, follow
from vision.config import GRIPPER_RGB, OBJECT_RGB, VisionConfig, default_gripper, load_config
from vision.detect import detect
from vision.errors import VisionError
from vision.lookalike import Appearance
from vision.saturated import colour_distance

#: Hues (degrees) of the sweep's markers; each object lies OBJECT_OFFSET further round.
MARKER_HUES = (0, 60, 120, 180, 240, 300)
OBJECT_OFFSET = 150
#: Look-alikes of other colours stand this far round from the target they resemble.
LOOKALIKE_OFFSET = 50
#: What the tests require of the learned configuration's detections (px from the drawn
#: centroid): the sphere's outline fit and the cylinder's mask centroid.
MARKER_PX = 0.15
OBJECT_PX = 0.4
#: ... and within this of the built-in configuration's on the twin's own colours.
SAME_PX = 0.03
#: The fresh images' lights: as learned, a 10 % red cast, 30 % dimmer.
LIGHTS = {"as learned": ((1.0, 1.0, 1.0), 1.0), "red cast": ((1.1, 1.0, 1.0), 1.0), "dimmer": ((1.0, 1.0, 1.0), 0.7)}
#: ... of which these come suddenly: a first look's blob test does not accept them yet
#: for every hue (vision.appearance_model.TOLERANCE_MIN).
SUDDEN = ("red cast",)
#: The sweep's hue that a red cast moves furthest (degrees), and the detections followed
#: before a first look accepts it (FOLLOW_RATE 0.2: 90 % of the way after ten).
YELLOW = 60
FOLLOWED = 10
#: Pixel noise of the synthetic images (grey levels, 1 sigma): the twin's.
NOISE = 2.0
#: A lamp dimmed to a quarter: the floor the noise asks for no longer fits below the
#: marker's darkest pixels.
DIMMED = 0.25


def rgb(hue: float) -> tuple[float, float, float]:
    """A saturated colour of ``hue`` degrees (HSV saturation and value 0.85)."""
    return colorsys.hsv_to_rgb((hue % 360) / 360.0, 0.85, 0.85)


def chromaticity(colour: tuple[float, float, float]) -> tuple[float, float]:
    return colour[0] / sum(colour), colour[1] / sum(colour)


@dataclass(frozen=True)
class Thing:
    """Something drawn in both images: a sphere (u, v, r) or a cylinder (u, v, r, height)
    per camera, of one colour, on the gripper, on the turret or in the world."""

    name: str
    kind: str
    where: tuple[tuple[float, ...], tuple[float, ...]]
    colour: tuple[float, float, float]
    on: str = "world"


Shift = tuple[tuple[float, float], tuple[float, float]]
NO_SHIFT: Shift = ((0.0, 0.0), (0.0, 0.0))
#: The gripper looks' marker motions (px, per camera) and the turret look's shift.
GRIPPER_MOTIONS: tuple[Shift, ...] = (((4.0, 1.0), (3.0, 2.0)), ((0.0, -5.0), (1.0, -4.0)), ((-3.0, 2.0), (-2.0, 3.0)))
TURRET_TURN: Shift = ((20.0, 3.0), (18.0, -2.0))
#: Where each station puts the marker (px, per camera, from its place in Thing) and how
#: lit it is there: one station in full light, one in shade.
STATIONS: tuple[tuple[Shift, float], ...] = ((NO_SHIFT, 1.0), (((30.0, 0.0), (25.0, 5.0)), 0.6))
#: With ``looks(heights=True)``: the tool's height over the table at every station, and
#: the gripper motion that is a lift (the marker rises 1 px per mm in camera 1's image).
HEIGHT_MM, LIFT_MM, LIFT_MOTION = 150.0, 5.0, 1


def image(things: list[Thing], cam: int, *, grip: Shift = NO_SHIFT, turn: Shift = NO_SHIFT, shade: float = 1.0,
          light: tuple[tuple[float, float, float], float] = LIGHTS["as learned"], seed: int = 0
          ) -> tuple[np.ndarray, dict[str, S.Drawn]]:
    """Camera ``cam``'s image (0 or 1) of ``things`` after the given motions, with noise."""
    img = S.background()
    truth = {}
    for t in things:
        u, v, *size = t.where[cam]
        colour = t.colour
        if t.on == "gripper":
            u, v, colour = u + grip[cam][0], v + grip[cam][1], tuple(c * shade for c in t.colour)
        elif t.on == "world":
            u, v = u + turn[cam][0], v + turn[cam][1]
        draw = S.draw_sphere if t.kind == "sphere" else S.draw_cylinder
        truth[t.name] = draw(img, (u, v), *size, colour) if t.kind == "sphere" else draw(img, (u, v), *size, rgb=colour)
    cast, gain = light
    lit = img.astype(np.float64) * gain * np.array(cast[::-1])
    return S.add_noise(np.clip(np.rint(lit), 0, 255).astype(np.uint8), NOISE, np.random.default_rng(seed)), truth


def looks(things: list[Thing], *, motions: tuple[Shift, ...] = GRIPPER_MOTIONS, turn: bool = True,
          heights: bool = False) -> list[Look]:
    """A learning session: at each station a reference look, the gripper looks and (at the
    first) a turret look. ``heights``: the references say the tool stands ``HEIGHT_MM``
    over the table and the second gripper motion is a lift of ``LIFT_MM``."""
    out: list[Look] = []
    seed = 100
    for n, (at, shade) in enumerate(STATIONS):
        def look(moved: str, grip: Shift = NO_SHIFT, shift: Shift = NO_SHIFT, at: Shift = at, shade: float = shade) -> Look:
            nonlocal seed
            seed += 1
            g = tuple((at[c][0] + grip[c][0], at[c][1] + grip[c][1]) for c in (0, 1))
            labels = {}
            if heights and moved == "none":
                labels = {"height_mm": HEIGHT_MM}
            elif heights and grip is motions[LIFT_MOTION]:
                labels = {"lift_mm": LIFT_MM}
            return Look(tuple(image(things, c, grip=g, turn=shift, shade=shade, seed=seed)[0] for c in (0, 1)), moved, **labels)

        out.append(look("none"))
        out += [look("gripper", grip=m) for m in motions]
        if turn and n == 0:
            out.append(look("turret", shift=TURRET_TURN))
    return out


def marker(hue: float) -> Thing:
    return Thing("gripper", "sphere", ((200.3, 160.7, 7.0), (260.2, 170.4, 7.5)), rgb(hue), "gripper")


#: Where the object stands in each image (u, v, radius, height).
OBJECT_AT = ((230.6, 330.2, 14.0, 24.0), (280.1, 320.9, 13.0, 23.0))


def target_object(hue: float, where: tuple[tuple[float, ...], tuple[float, ...]] = OBJECT_AT) -> Thing:
    return Thing("object", "cylinder", where, rgb(hue))


def scene(marker_hue: float, object_hue: float) -> list[Thing]:
    """Marker, object, a look-alike of each in another colour standing in the world
    further from the marker than the object, and one of the object's colour (smaller)
    fixed to the turret elsewhere."""
    return [marker(marker_hue), target_object(object_hue),
            Thing("marker look-alike", "sphere", ((80.3, 440.7, 7.0), (120.2, 430.4, 7.5)), rgb(marker_hue + LOOKALIKE_OFFSET)),
            Thing("object look-alike", "cylinder", ((440.5, 420.2, 14.0, 24.0), (470.3, 410.6, 13.0, 23.0)),
                  rgb(object_hue + LOOKALIKE_OFFSET)),
            Thing("on the turret", "cylinder", ((420.3, 90.7, 6.0, 8.0), (450.2, 80.4, 6.0, 8.0)), rgb(object_hue), "turret")]


def fresh(things: list[Thing]) -> list[Thing]:
    """The same things with the marker and the object somewhere new (a new pose, a new
    placement)."""
    def moved(t: Thing, du: float, dv: float) -> Thing:
        return replace(t, where=tuple((w[0] + du, w[1] + dv, *w[2:]) for w in t.where))
    return [moved(t, 40.3, 70.6) if t.name == "gripper" else moved(t, -60.7, 30.2) if t.name == "object" else t for t in things]


def errors(cfg: VisionConfig, things: list[Thing], light: tuple[tuple[float, float, float], float], *,
           judged: bool = True) -> dict[str, float]:
    """Each target's largest detection error (px) over both cameras' fresh images, without
    a prior and (``judged``) with the tracker's first-look prior too, which judges each
    blob's colour; infinite if a detection is not valid."""
    worst = {"gripper": 0.0, "object": 0.0}
    for cam in (0, 1):
        img, truth = image(things, cam, light=light, seed=7 + cam)
        for name in worst:
            target = getattr(cfg, name)
            for prior in (None, Appearance(target, cfg.tracker).prior(first_look=True, last=None))[: 2 if judged else 1]:
                d = detect(img, target, sphere=cfg.sphere, prior=prior)
                worst[name] = max(worst[name], math.dist(d.uv, truth[name].centroid) if d.valid else math.inf)
    return worst


@pytest.fixture(scope="module")
def sweep() -> dict[int, tuple]:
    """The learned appearance of each hue pair's scene (learned once, checked by several tests)."""
    out = {}
    for hue in MARKER_HUES:
        things = scene(hue, hue + OBJECT_OFFSET)
        out[hue] = (things, learn_appearance(looks(things)))
    return out


@pytest.mark.parametrize("hue", MARKER_HUES)
def test_learns_both_targets_of_any_hue_and_finds_them_under_another_light(sweep, hue) -> None:
    things, learned = sweep[hue]
    # What was learned is the targets' colour, not a look-alike's.
    assert colour_distance(learned.gripper.chroma, chromaticity(rgb(hue))) < 0.05
    assert colour_distance(learned.object.chroma, chromaticity(rgb(hue + OBJECT_OFFSET))) < 0.05
    assert learned.config.gripper.shape == "sphere" and learned.config.object.shape == "blob"
    assert learned.report.marker_stations == 2 and learned.report.gripper.views >= 12
    assert min(learned.report.confidence.values()) > 0.8
    for name, light in LIGHTS.items():
        # A sudden cast is followed (follow, the tracker) before a first look's blob test
        # accepts it everywhere round the circle: the pixel test alone finds both.
        err = errors(learned.config, fresh(things), light, judged=name not in SUDDEN)
        assert err["gripper"] < MARKER_PX and err["object"] < OBJECT_PX, (name, err)


def test_on_the_twins_colours_the_learned_ranges_are_as_exact_as_the_built_in_ones() -> None:
    things = [replace(t, colour=GRIPPER_RGB) if t.name == "gripper" else replace(t, colour=OBJECT_RGB) if t.name == "object" else t
              for t in scene(0, 180)]
    learned = learn_appearance(looks(things)).config
    for name, light in LIGHTS.items():
        ours, built_in = errors(learned, fresh(things), light), errors(VisionConfig(), fresh(things), light)
        assert all(ours[k] <= built_in[k] + SAME_PX for k in ours), (name, ours, built_in)


def test_the_sweep_covers_the_colour_circle() -> None:
    hues = {h % 360 for h in MARKER_HUES} | {(h + OBJECT_OFFSET) % 360 for h in MARKER_HUES}
    assert len({h % 360 for h in MARKER_HUES}) >= 6 and len({(h + OBJECT_OFFSET) % 360 for h in MARKER_HUES}) >= 6
    assert 60 <= OBJECT_OFFSET <= 300 and len(hues) == 12


def test_the_learned_configuration_loads_back_from_its_toml(sweep, tmp_path) -> None:
    _, learned = sweep[MARKER_HUES[0]]
    path = tmp_path / "learned.toml"
    path.write_text(learned.toml())
    cfg = load_config(path)
    assert cfg.gripper == learned.config.gripper and cfg.object == learned.config.object
    assert cfg.gripper.colour_model == "chroma" and cfg.gripper.chroma.chroma == learned.config.gripper.chroma.chroma


def test_the_base_configuration_lends_no_colour() -> None:
    # A base whose colours are wrong (the marker's set to the object's) learns the same.
    things = scene(120, 20)
    session = looks(things)
    default = VisionConfig()
    wrong = replace(default, gripper=replace(default.gripper, chroma=default.object.chroma, colour=default.object.colour))
    a, b = learn_appearance(session), learn_appearance(session, base=wrong)
    assert a.config.gripper.chroma == b.config.gripper.chroma and a.config.object.chroma == b.config.object.chroma


def test_a_hint_picks_the_object_among_candidates_of_other_colours() -> None:
    # Two things stand in the world as near the marker as each other: no rule can choose.
    other = target_object(300, ((170.5, 330.4, 14.0, 24.0), (230.2, 322.0, 13.0, 23.0)))
    things = [marker(120), target_object(20, ((230.6, 330.2, 14.0, 24.0), (290.1, 320.9, 13.0, 23.0))), replace(other, name="other")]
    session = looks(things)
    with pytest.raises(AmbiguousObjectError) as err:
        learn_appearance(session)
    assert len(err.value.candidates) == 2 and "hint" in str(err.value)
    for hint, hue in ((Hint(1, 170.0, 331.0), 300), (parse_hint("2:290,321"), 20)):
        learned = learn_appearance(session, hint=hint)
        assert colour_distance(learned.object.chroma, chromaticity(rgb(hue))) < 0.05, hint
    with pytest.raises(ObjectNotFoundError, match="no object candidate at the hint"):
        learn_appearance(session, hint=Hint(1, 400.0, 50.0))


def test_the_nearest_rule_is_followed_or_refused() -> None:
    things = scene(120, 20)
    session = looks(things)
    with pytest.raises(AmbiguousObjectError):  # three things stand in the world
        learn_appearance(session, rule="refuse")
    assert colour_distance(learn_appearance(session, rule="nearest").object.chroma, chromaticity(rgb(20))) < 0.05


def test_the_nearest_rule_measures_from_the_point_below_the_tool() -> None:
    # A look-alike of another colour stands nearer the marker than the object does; the
    # object stands below the tool (the lift look's image velocity, extrapolated down the
    # tool's 150 mm: about 150 px below the marker in both images here).
    below = ((205.0, 318.0, 14.0, 24.0), (232.0, 300.0, 13.0, 23.0))
    other = Thing("other", "cylinder", ((215.0, 200.0, 14.0, 24.0), (275.0, 205.0, 13.0, 23.0)), rgb(300))
    things = [marker(120), target_object(20, below), other]
    learned = learn_appearance(looks(things, heights=True))
    assert colour_distance(learned.object.chroma, chromaticity(rgb(20))) < 0.05
    # Without the heights the rule measures from the marker, and the look-alike is nearer.
    assert colour_distance(learn_appearance(looks(things)).object.chroma, chromaticity(rgb(300))) < 0.05


def test_the_ready_view_holds_the_markers_place_and_the_look_alikes_the_detector_weighs() -> None:
    # A sphere of the marker's own colour in the world: the detector cannot reject it by
    # colour, so the ready view remembers where it stands (a paler one it rejects anyway).
    twin = Thing("twin", "sphere", ((80.0, 420.0, 7.0), (120.0, 430.0, 7.5)), rgb(120))
    paler = Thing("paler", "sphere", ((420.0, 300.0, 9.0), (430.0, 290.0, 9.0)), colorsys.hsv_to_rgb(1 / 3, 0.4, 0.85))
    things = [marker(120), target_object(20), twin, paler]
    ready = learn_appearance(looks(things)).ready
    for cam in (0, 1):
        assert math.dist(ready.homes["gripper"][cam], marker(120).where[cam][:2]) < 0.5
        (u, v, area), = ready.statics["gripper"][cam]
        assert math.dist((u, v), twin.where[cam][:2]) < 0.5 and area > 100
        assert ready.statics["object"][cam] == ()  # the object itself is not its look-alike


def test_a_marker_touching_a_paler_look_alike_of_its_hue_is_still_found() -> None:
    # At the second station camera 1 sees the marker in front of a paler sphere of its
    # hue (one saturated blob): found again within the colour the first station saw.
    paler = Thing("paler", "sphere", ((243.0, 163.0, 9.0), (420.0, 60.0, 9.0)), colorsys.hsv_to_rgb(1 / 3, 0.45, 0.85), "turret")
    things = [paler, marker(120), target_object(20)]
    learned = learn_appearance(looks(things))
    assert learned.report.marker_stations == 2, learned.report.notes
    assert colour_distance(learned.gripper.chroma, chromaticity(rgb(120))) < 0.05
    assert learned.config.gripper.shape == "sphere"


def test_a_thing_of_the_markers_colour_is_not_taken_for_the_object() -> None:
    # Nearer the marker than the object, standing in the world, of the marker's colour.
    twin = Thing("marker look-alike", "sphere", ((215.0, 230.0, 8.0), (275.0, 235.0, 8.5)), rgb(120))
    learned = learn_appearance(looks([marker(120), target_object(20), twin]))
    assert colour_distance(learned.object.chroma, chromaticity(rgb(20))) < 0.05


def test_refuses_when_no_marker_motion_is_seen() -> None:
    things = scene(120, 20)
    still = looks(things, motions=(NO_SHIFT, NO_SHIFT))
    with pytest.raises(MarkerNotFoundError, match="marker was not found") as err:
        learn_appearance(still)
    assert isinstance(err.value, LearningError) and isinstance(err.value, VisionError)
    with pytest.raises(MarkerNotFoundError, match="no gripper look"):
        learn_appearance([look for look in looks(things) if look.moved != "gripper"])


def test_refuses_without_a_turret_look() -> None:
    with pytest.raises(ObjectNotFoundError, match="no turret look"):
        learn_appearance(looks(scene(120, 20), turn=False))


def test_bad_input_is_refused_clearly() -> None:
    img = S.background()
    with pytest.raises(ValueError, match="moved must be one of"):
        Look((img, img), "wrist")
    with pytest.raises(ValueError, match="BGR uint8"):
        Look((img, img[..., 0]))
    with pytest.raises(ValueError, match="first look must be a reference"):
        learn_appearance([Look((img, img), "gripper")])
    with pytest.raises(ValueError, match="one size"):
        learn_appearance([Look((img, img)), Look((img, img[:100]), "gripper")])
    with pytest.raises(ValueError, match="height_mm is a reference"):
        Look((img, img), "gripper", height_mm=100.0)
    with pytest.raises(ValueError, match="lift_mm is a gripper look"):
        Look((img, img), "gripper", lift_mm=float("nan"))
    with pytest.raises(ValueError, match="CAM:U,V"):
        parse_hint("left:3,4")
    with pytest.raises(ValueError, match="camera is 1 or 2"):
        parse_hint("3:10,20")


# ------------------------------------------------------------------ following the light
def _model(sweep) -> tuple[TargetModel, list[Thing]]:
    things, learned = sweep[120]
    return learned.gripper, things


def _marker_pixels(model: TargetModel, things: list[Thing], light) -> np.ndarray:
    img, _ = image(things, 0, light=light, seed=3)
    target = model.target_config(default_gripper())
    d = detect(img, target)
    assert d.valid, d.reason
    return detection_pixels(img, d, target)


def test_follow_tracks_a_drifting_white_balance_within_its_bound(sweep) -> None:
    model, things = _model(sweep)
    learned = model.chroma
    for step in range(1, 31):  # red up 1 % a detection, to 30 %
        light = ((1.0 + 0.01 * step, 1.0, 1.0), 1.0)
        got = follow(model, _marker_pixels(model, things, light))
        assert got.moved, got.reason
        model = got.model
    seen = np.array(_marker_pixels(model, things, ((1.3, 1.0, 1.0), 1.0)), np.float64).sum(axis=0)
    now = (seen[2] / seen.sum(), seen[1] / seen.sum())
    # Followed: nearer the colour under the cast than the learned one is, and within bounds.
    assert colour_distance(model.chroma, now) < 0.5 * colour_distance(learned, now)
    assert colour_distance(model.chroma, model.learned_chroma) <= FOLLOW_DRIFT_MAX + 1e-9


def test_following_a_sudden_cast_lets_a_first_look_accept_it(sweep) -> None:
    # Yellow moves furthest under a red cast: the blob test refuses the marker at first,
    # and accepts it once a few detections (pixel test only, as when tracking) were followed.
    things, learned = sweep[YELLOW]
    cast = LIGHTS["red cast"]
    assert errors(learned.config, fresh(things), cast)["gripper"] == math.inf
    model = learned.gripper
    for k in range(FOLLOWED):
        img, _ = image(fresh(things), k % 2, light=cast, seed=50 + k)
        target = model.target_config(learned.base.gripper)
        got = follow(model, detection_pixels(img, detect(img, target), target))
        assert got.moved, got.reason
        model = got.model
    assert errors(learned.with_models(gripper=model).config, fresh(things), cast)["gripper"] < MARKER_PX


def test_follow_lowers_the_floor_for_a_dimming_lamp(sweep) -> None:
    model, things = _model(sweep)
    lit, dim = model, model
    for _ in range(20):  # each detection valid (_marker_pixels) as the lamp dims to a quarter
        lit = follow(lit, _marker_pixels(lit, things, LIGHTS["as learned"])).model
        dim = follow(dim, _marker_pixels(dim, things, ((1.0, 1.0, 1.0), DIMMED))).model
    assert dim.brightness[0] < 1.25 * DIMMED * lit.brightness[0]
    assert dim.brightness_floor < lit.brightness_floor and dim.brightness_floor <= FLOOR_DARK * dim.brightness[0]


def test_follow_holds_its_bound_and_ignores_look_alikes(sweep) -> None:
    learned, _ = _model(sweep)
    # A hue turning 1 degree a detection is followed, but never further than the bound,
    # where the follower says to relearn.
    model, held = learned, []
    for step in range(1, 41):
        got = follow(model, np.tile(np.array(rgb(120 + step)[::-1]) * 255.0, (50, 1)))
        model = got.model
        assert colour_distance(model.chroma, model.learned_chroma) <= FOLLOW_DRIFT_MAX + 1e-9
        held += [step] if got.at_bound and "relearn" in got.reason else []
    assert held and colour_distance(model.chroma, chromaticity(rgb(120 + held[0]))) < learned.colour_tolerance
    # Pixels of a colour far off (a look-alike 40 degrees round) are not followed.
    refused = follow(learned, np.tile(np.array(rgb(120 + 40)[::-1]) * 255.0, (50, 1)))
    assert not refused.moved and refused.model == learned and "not followed" in refused.reason


def test_losing_both_targets_for_a_few_observations_calls_for_relearning() -> None:
    watch = LossWatch()
    for _ in range(watch.after - 1):
        watch = watch.seen((False, False), (False, False))
    assert not watch.due
    assert not watch.seen((True, False), (False, False)).due  # one target still seen: no change of light
    assert watch.seen((False, False), (False, False)).due


# ------------------------------------------------------------------ the twin's renders
#: Learning poses on the twin (tool point x, y, z in mm; the first is the campaign's ready
#: pose) and the motions made at each: wrist pitch (deg) and tool height (mm) steps, a
#: waist turn (deg).
TWIN_STATIONS = ((0.0, 400.0, 150.0), (-50.0, 370.0, 110.0))
TWIN_PITCH_DEG, TWIN_LIFT_MM, TWIN_TURN_DEG = 4.0, 8.0, 2.0
#: On the default scene, the learned configuration's detections on fresh renders against
#: the twin's ground truth (px): the pipeline's own bounds there (tests/test_vision_twin.py).
TWIN_MEDIAN_PX, TWIN_MAX_PX = 0.3, 1.0
#: Under the realistic scene's lamp and camera both configurations err ~0.5 px on the
#: object: the learned one's median may exceed the built-in ranges' (the twin's exact
#: colours) by this much.
TWIN_SAME_PX = 0.1
#: Seeds of the realistic scene: one the learner decides alone, one whose look-alikes
#: stand as near the marker as the object (it asks for a hint, then learns with it).
REALISTIC_ALONE, REALISTIC_HINTED = 5, 1


@dataclass(frozen=True)
class Fresh:
    """A fresh stereo render with the twin's ground truth per camera (None: not seen)."""

    images: tuple[np.ndarray, np.ndarray]
    gripper: tuple[tuple[float, float] | None, tuple[float, float] | None]
    object: tuple[tuple[float, float] | None, tuple[float, float] | None]


def twin_session(scene: str | None, seed: int) -> tuple[list[Look], tuple[float, float], list[Fresh]]:
    """The one place that drives the twin (keep its API here). A learning session as the
    campaign would make it (looks labelled with the motions the arm made), where camera 1
    sees the object in the first look (an operator's click), and fresh renders of new
    object placements at the learning poses with ground truth (the marker's
    image-of-sphere centroid, the object's segmentation centroid)."""
    pytest.importorskip("pybullet")
    from sim_twin.twin import Twin, ground_truth, place_object_random
    from sim_twin.twin.placement import vertical_ik

    def render(twin: Twin) -> tuple[tuple[np.ndarray, np.ndarray], list[tuple[float, float] | None], list[tuple[float, float] | None]]:
        renders = [twin.render_with_segmentation(c) for c in (0, 1)]
        gt = ground_truth(twin)
        seg = [np.nonzero(s == twin.object_id) for _, s in renders]
        return (tuple(img for img, _ in renders), [gt.gripper_blob_uv[c] if gt.gripper.valid_in(c) else None for c in (0, 1)],
                [(float(xs.mean()), float(ys.mean())) if len(xs) else None for ys, xs in seg])

    def look(twin: Twin, joints, moved: str, lift: float | None = None) -> Look:
        twin.set_joints(joints)
        return Look((twin.render(0), twin.render(1)), moved, lift_mm=lift)

    path = None if scene is None else str(Path(__file__).resolve().parent.parent / "sim_twin" / "scenes" / f"{scene}.toml")
    with Twin(scene=path, seed=seed) as twin:
        rng = np.random.default_rng(seed)
        place_object_random(twin, rng)
        session: list[Look] = []
        clicks = []
        for x, y, z in TWIN_STATIONS:
            base = vertical_ik(twin.model, x, y, z)
            twin.set_joints(base)
            images, _, obj = render(twin)
            clicks.append(obj[0])
            session.append(Look(images, "none", height_mm=z))
            for pitch in (TWIN_PITCH_DEG, -TWIN_PITCH_DEG):
                session.append(look(twin, (*base[:3], base[3] + pitch, base[4]), "gripper"))
            for lift in (TWIN_LIFT_MM, -TWIN_LIFT_MM):
                session.append(look(twin, vertical_ik(twin.model, x, y, z + lift), "gripper", lift))
            session.append(look(twin, (base[0] + TWIN_TURN_DEG, *base[1:]), "turret"))
        fresh_views = []
        for _ in range(3):
            place_object_random(twin, rng)
            for x, y, z in TWIN_STATIONS:
                twin.set_joints(vertical_ik(twin.model, x, y, z))
                images, gripper, obj = render(twin)
                fresh_views.append(Fresh(images, tuple(gripper), tuple(obj)))
    assert clicks[0] is not None, "camera 1 does not see the object at the ready pose"
    return session, clicks[0], fresh_views


def _twin_errors(cfg: VisionConfig, views: list[Fresh]) -> dict[str, list[float]]:
    """Each target's detection errors (px) on the fresh renders where the twin says it is
    seen, with the tracker's first-look prior; infinite where not validly detected."""
    out: dict[str, list[float]] = {"gripper": [], "object": []}
    for view in views:
        for cam in (0, 1):
            for name, truth in (("gripper", view.gripper[cam]), ("object", view.object[cam])):
                if truth is None:
                    continue
                target = getattr(cfg, name)
                prior = Appearance(target, cfg.tracker).prior(first_look=True, last=None)
                d = detect(view.images[cam], target, sphere=cfg.sphere, prior=prior)
                out[name].append(math.dist(d.uv, truth) if d.valid else math.inf)
    return out


@pytest.mark.slow
def test_learns_from_the_twins_renders_and_finds_both_targets_at_their_true_places() -> None:
    session, _, views = twin_session(None, seed=5)
    learned = learn_appearance(session)
    assert learned.config.gripper.shape == "sphere" and learned.report.marker_stations == len(TWIN_STATIONS)
    ours, built_in = _twin_errors(learned.config, views), _twin_errors(VisionConfig(), views)
    for name in ours:
        # Valid wherever the built-in ranges (the twin's exact colours) are, and as exact.
        seen = [e for e, b in zip(ours[name], built_in[name]) if math.isfinite(b)]
        assert len(seen) >= len(views) and all(math.isfinite(e) for e in seen), (name, ours[name], built_in[name])
        assert np.median(seen) <= TWIN_MEDIAN_PX and max(seen) < TWIN_MAX_PX, (name, seen)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [REALISTIC_ALONE, REALISTIC_HINTED])
def test_learns_on_the_realistic_scene_alone_or_asks_for_a_hint(seed) -> None:
    session, click, views = twin_session("realistic", seed)
    if seed == REALISTIC_HINTED:
        with pytest.raises(AmbiguousObjectError, match="give a hint"):
            learn_appearance(session)
        learned = learn_appearance(session, hint=Hint(1, *click))
    else:
        learned = learn_appearance(session)
    ours, built_in = _twin_errors(learned.config, views), _twin_errors(VisionConfig(), views)
    for name in ours:
        mine, theirs = [e for e in ours[name] if math.isfinite(e)], [e for e in built_in[name] if math.isfinite(e)]
        assert len(mine) >= len(theirs) - 1, (name, ours[name], built_in[name])
        assert np.median(mine) <= np.median(theirs) + TWIN_SAME_PX, (name, ours[name], built_in[name])


def test_the_follower_hands_the_detector_the_followed_colour_and_calls_for_relearning(sweep) -> None:
    # vision.following: a sudden red cast that the first look's blob test refuses (yellow,
    # as above) is followed from the whole detections the pixel test gives, and the
    # detector's settings follow; losing both targets three looks in a row calls for
    # relearning, one look seeing either does not.
    from vision.following import AppearanceFollower

    things, learned = sweep[YELLOW]
    cast = LIGHTS["red cast"]
    follower = AppearanceFollower({"gripper": learned.gripper, "object": learned.object}, {
        "gripper": learned.base.gripper, "object": learned.base.object})
    assert follower.target("gripper") == learned.config.gripper
    updates = []
    for k in range(FOLLOWED):
        images = [image(fresh(things), c, light=cast, seed=60 + 2 * k + c)[0] for c in (0, 1)]
        dets = {name: [detect(img, follower.target(name), sphere=learned.config.sphere) for img in images]
                for name in ("gripper", "object")}
        assert all(d.valid for ds in dets.values() for d in ds)
        updates.append(follower.observed(images, dets))
    assert any("gripper" in u for u in updates) and follower.state()["gripper"]["moved"] > 0
    followed = replace(learned.config, gripper=follower.target("gripper"), object=follower.target("object"))
    assert errors(followed, fresh(things), cast)["gripper"] < MARKER_PX
    blank = [S.background(), S.background()]
    lost = {name: [detect(img, follower.target(name)) for img in blank] for name in ("gripper", "object")}
    for n in range(1, 4):
        follower.observed(blank, lost)
        assert follower.relearn_due == (n >= 3)
    follower.observed(images, dets)
    assert not follower.relearn_due


def test_the_nearest_rule_measures_in_the_one_image_that_has_a_reference() -> None:
    """A station whose marker was found in camera 1 only (a look-alike behind it in camera
    2): the "nearest" rule sums the distances in camera 1 alone; the candidate nearest
    there is taken when the others are NEAREST_MARGIN times as far, else none."""
    from types import SimpleNamespace

    from vision.appearance import NEAREST_MARGIN, _nearest

    def pair(uv1, uv2):
        return tuple(SimpleNamespace(blob=SimpleNamespace(centroid=uv)) for uv in (uv1, uv2))

    near, far = pair((220.0, 310.0), (260.0, 240.0)), pair((160.0, 210.0), (250.0, 245.0))
    ref = ((225.0, 300.0), None)  # camera 2's candidates would tie: it has no say
    assert _nearest([far, near], ref) == [near]
    close = pair((230.0 + 40.0 * NEAREST_MARGIN / 2, 300.0), (0.0, 0.0))
    assert _nearest([near, close], ((225.0, 300.0), None)) is None


def test_a_marker_split_off_a_look_alike_is_not_followed(sweep) -> None:
    """vision.following: the same whole detections under a red cast, each marked as
    split from a look-alike (the split keeps the pixels nearest the colour in use, which
    read purer), lend nothing to the gripper's model; the object, whole, is followed."""
    from vision.detect import SPLIT_NOTE
    from vision.following import AppearanceFollower

    things, learned = sweep[YELLOW]
    cast = LIGHTS["red cast"]
    follower = AppearanceFollower({"gripper": learned.gripper, "object": learned.object}, {
        "gripper": learned.base.gripper, "object": learned.base.object})
    for k in range(FOLLOWED):
        images = [image(fresh(things), c, light=cast, seed=60 + 2 * k + c)[0] for c in (0, 1)]
        dets = {name: [detect(img, follower.target(name), sphere=learned.config.sphere) for img in images]
                for name in ("gripper", "object")}
        assert all(d.valid for ds in dets.values() for d in ds)
        dets["gripper"] = [replace(d, note=SPLIT_NOTE) for d in dets["gripper"]]
        follower.observed(images, dets)
    assert follower.state()["gripper"]["moved"] == 0
    assert follower.state()["object"]["moved"] > 0


@pytest.mark.parametrize("far", [True, False])
def test_a_target_lost_for_long_goes_back_to_its_learned_colour(sweep, monkeypatch, far) -> None:
    """vision.following: a colour followed away under a red cast, then the marker seen in
    neither camera UNFOLLOW_AFTER observations in a row: the detector gets the learned
    colour back when the followed one lies UNFOLLOW_DRIFT or more from it (a colour
    followed onto a look-alike would otherwise never let the marker fit again; here the
    drift is set below the cast's); one observation fewer, or a drift short of it, keeps
    the followed one."""
    import vision.following as F
    from vision.following import UNFOLLOW_AFTER, AppearanceFollower

    monkeypatch.setattr(F, "UNFOLLOW_DRIFT", 0.0 if far else 1.0)

    things, learned = sweep[YELLOW]
    cast = LIGHTS["red cast"]
    follower = AppearanceFollower({"gripper": learned.gripper, "object": learned.object}, {
        "gripper": learned.base.gripper, "object": learned.base.object})
    for k in range(FOLLOWED):
        images = [image(fresh(things), c, light=cast, seed=60 + 2 * k + c)[0] for c in (0, 1)]
        follower.observed(images, {name: [detect(img, follower.target(name), sphere=learned.config.sphere) for img in images]
                                   for name in ("gripper", "object")})
    followed = follower.target("gripper")
    assert followed != learned.config.gripper
    objects = [detect(img, follower.target("object"), sphere=learned.config.sphere) for img in images]
    lost = [replace(d, kind="none", uv=None) for d in objects]  # the object seen, the marker in neither camera
    for n in range(1, UNFOLLOW_AFTER + 1):
        changed = follower.observed(images, {"gripper": lost, "object": objects})
        if n < UNFOLLOW_AFTER or not far:
            assert follower.target("gripper") == followed and "gripper" not in changed
    if far:
        assert "gripper" in changed and follower.target("gripper") == learned.gripper.target_config(learned.base.gripper)
