"""Look-alikes of the targets (vision.lookalike): rejected by their colour, split off a
target they touch, and told apart by where they stand when their colour is the
target's; a genuinely ambiguous view stays refused with its reason.

Synthetic scenes (vision.synthetic): the marker a shaded sphere, the object a shaded
cylinder, look-alikes in the realistic scene's paler orange and green
(sim_twin's DistractorSpec) or in the targets' own colours.
"""

from __future__ import annotations

import math

import numpy as np

from vision import synthetic as S
from vision.config import (
    GRIPPER_RGB,
    OBJECT_RGB,
    TrackerConfig,
    VisionConfig,
    default_gripper,
)
from vision.detect import detect
from vision.lookalike import Appearance, TargetPrior, blob_chroma, colour_core
from vision.track import Tracker

CFG = VisionConfig()
#: The realistic scene's look-alikes' colours (sim_twin/twin/scene.py DistractorSpec).
PALE_ORANGE, PALE_GREEN = (0.85, 0.40, 0.10), (0.25, 0.70, 0.25)


def _scene(gripper=(200.3, 260.7, 8.0), obj=(330.6, 300.2, 14.0, 24.0), extras=(), noise: float = 2.0, seed: int = 0):
    return S.scene(gripper=gripper, obj=obj, extras=extras, noise=noise, seed=seed)


def _configured(name: str) -> TargetPrior:
    return Appearance(getattr(CFG, name), CFG.tracker).prior(first_look=True, last=None)


def test_a_look_alike_of_another_hue_is_rejected_by_its_colour() -> None:
    img, truth = _scene(extras=[("sphere", (380.0, 120.0, 8.5), PALE_GREEN), ("cylinder", (120.0, 400.0, 13.0, 22.0), PALE_ORANGE)])
    # Without what the tracker knows, two candidates of similar size are ambiguous ...
    assert detect(img, CFG.gripper).kind == "ambiguous"
    assert detect(img, CFG.object).kind == "ambiguous"
    # ... with the configured colours (the first grasp's rule), the look-alikes are not
    # the targets' colour.
    for name in ("gripper", "object"):
        d = detect(img, getattr(CFG, name), prior=_configured(name))
        assert d.valid, d.reason
        assert math.dist(d.uv, truth[name].centroid) < 0.5


def test_the_colour_rejection_says_why() -> None:
    img, _ = _scene(gripper=None, extras=[("sphere", (380.0, 120.0, 8.5), PALE_GREEN)])
    d = detect(img, CFG.gripper, prior=_configured("gripper"))
    assert d.kind == "colour"
    assert "not the gripper's colour" in d.reason and "configured" in d.reason


def test_blob_colour_ignores_light_level() -> None:
    img, _ = _scene(obj=None)
    mask = (CFG.gripper.chroma.mask(img) > 0).astype(np.uint8)
    bright = blob_chroma(img, mask, (0, 0), 8)
    dark = blob_chroma((img * 0.6).astype(np.uint8), mask, (0, 0), 8)
    assert bright is not None and dark is not None
    assert math.dist(bright, dark) < 0.01
    # A blob of a few pixels has no interior to measure.
    assert blob_chroma(img, np.ones((3, 3), np.uint8), (195, 255), 8) is None


def test_a_marker_merged_with_a_touching_look_alike_is_measured_alone() -> None:
    centre = (200.3, 260.7, 8.0)
    img, truth = _scene(gripper=None, obj=None, extras=[("sphere", (209.0, 270.0, 10.0), PALE_GREEN)])
    S.draw_sphere(img, centre[:2], centre[2])  # in front of the look-alike
    d = detect(img, CFG.gripper, expected_radius=8.0, prior=_configured("gripper"))
    assert d.valid, d.reason
    assert math.dist(d.uv, centre[:2]) < 0.6
    assert "split from a look-alike" in d.note


def test_colour_core_needs_two_populations() -> None:
    img, _ = _scene(obj=None)
    mask = (CFG.gripper.chroma.mask(img) > 0).astype(np.uint8)
    assert colour_core(img, mask, CFG.gripper.chroma.chroma, CFG.gripper.split_contrast) is None


def test_same_colour_look_alikes_are_ambiguous_at_the_first_grasp_and_known_at_the_next() -> None:
    """The object placed anew each grasp; a look-alike of its own colour and size stands
    still. The first look of the first grasp is refused (never a guess); the look-alike
    is known as fixed from the next grasp on."""
    tracker = Tracker(CFG.object, CFG.tracker)
    still = ("cylinder", (120.0, 400.0, 14.0, 24.0), OBJECT_RGB)
    placements = [(330.6, 300.2), (300.1, 210.4), (380.5, 260.9), (260.2, 330.3)]
    kinds = []
    for k, (u, v) in enumerate(placements):
        tracker.reset()
        img, truth = _scene(gripper=None, obj=(u, v, 14.0, 24.0), extras=[still], seed=k)
        d = tracker.update(img)
        kinds.append(d.kind)
        if k == 0:
            assert d.kind == "ambiguous" and d.reason.startswith("ambiguous")
        else:
            assert d.valid, d.reason
            assert math.dist(d.uv, truth["object"].centroid) < 0.5
            assert "look-alike stood" in d.note
    assert kinds[0] == "ambiguous"


def test_a_seeded_ready_view_tells_look_alikes_apart_at_the_very_first_grasp() -> None:
    """What appearance learning saw at the ready pose (vision.lookalike.ReadyView): a
    look-alike of the object's colour and size standing there is fixed, and a marker
    look-alike away from the marker's ready place is not taken for it, from the first
    look of the first grasp on (unseeded, both are refused as ambiguous)."""
    still = ("cylinder", (120.0, 400.0, 14.0, 24.0), OBJECT_RGB)
    twin = ("sphere", (400.0, 100.0, 8.2), GRIPPER_RGB)
    img, truth = _scene(extras=[still, twin])
    statics = {name: Tracker(getattr(CFG, name), CFG.tracker) for name in ("gripper", "object")}
    assert all(t.update(img).kind == "ambiguous" for t in statics.values())
    area = Tracker(CFG.object, CFG.tracker).update(_scene(gripper=None, obj=(120.0, 400.0, 14.0, 24.0))[0]).area
    for name, tracker in statics.items():
        seeded = Tracker(getattr(CFG, name), CFG.tracker)
        seeded.appearance.seed((200.3, 260.7) if name == "gripper" else None, [(120.0, 400.0, float(area))])
        seeded.reset()  # a grasp's start: what was seeded is kept
        d = seeded.update(img)
        assert d.valid, (name, d.reason)
        assert math.dist(d.uv, truth[name].centroid) < 0.5


def test_the_marker_is_preferred_at_home() -> None:
    """The marker at its ready pose every grasp: a look-alike of its colour that appears
    elsewhere later is not taken for it at a first look."""
    tracker = Tracker(CFG.gripper, CFG.tracker)
    img, truth = _scene(obj=None)
    tracker.reset()
    assert tracker.update(img).valid  # alone: chosen, its home learned
    img, truth = _scene(obj=None, gripper=(201.0, 261.5, 8.0), extras=[("sphere", (400.0, 100.0, 8.2), GRIPPER_RGB)], seed=3)
    tracker.reset()
    d = tracker.update(img)
    assert d.valid, d.reason
    assert math.dist(d.uv, truth["gripper"].centroid) < 0.5
    assert "where earlier grasps first found it" in d.note


def test_continuity_in_the_window() -> None:
    """Two candidates of the target's colour in the tracking window: the one where the
    target was is taken, the other is beyond the window's margin."""
    tracker = Tracker(CFG.gripper, CFG.tracker)
    img, truth = _scene(obj=None)
    assert tracker.update(img).valid
    img, truth = _scene(obj=None, gripper=(202.0, 262.0, 8.0), extras=[("sphere", (230.0, 290.0, 8.0), GRIPPER_RGB)], seed=5)
    d = tracker.update(img)
    assert d.search == "window"
    assert d.valid, d.reason
    assert math.dist(d.uv, truth["gripper"].centroid) < 0.5
    assert "last position" in d.note


def test_appearance_survives_a_reset_and_learns_the_colour() -> None:
    cfg = TrackerConfig(appearance_min=2)
    tracker = Tracker(CFG.gripper, cfg)
    for k in range(3):
        tracker.reset()
        img, _ = _scene(obj=None, seed=k)
        assert tracker.update(img).valid
    colour, source = tracker.appearance.colour()
    assert source == "learned" and colour is not None
    assert math.dist(colour, CFG.gripper.chroma.chroma) < 0.1
    tracker.reset()
    assert tracker.appearance.colour()[1] == "learned"


def test_the_hsv_model_has_no_configured_colour() -> None:
    import dataclasses
    hsv = dataclasses.replace(default_gripper(), colour_model="hsv")
    colour, source = Appearance(hsv, CFG.tracker).colour()
    assert colour is None and source == ""


def test_a_predicted_position_finds_the_target_again_after_an_ambiguous_view() -> None:
    """Two markers' look-alikes of the same size, the tracker's window lost to an
    ambiguous view: told where the marker should be (the controller predicts it from
    its motion), the next update takes the one there; without the hint it stays refused."""
    decoy = ("sphere", (330.0, 150.0, 8.0), GRIPPER_RGB)
    first, _ = _scene(obj=None, gripper=(120.0, 380.0, 8.0), extras=[decoy], seed=7)
    moved, truth = _scene(obj=None, gripper=(200.3, 260.7, 8.0), extras=[decoy], seed=8)
    for hint in (None, (196.0, 257.0)):
        tracker = Tracker(CFG.gripper, CFG.tracker)
        assert tracker.update(first).kind == "ambiguous"  # the first grasp's first look: never a guess
        if hint is not None:
            tracker.predict(hint)  # 4-5 px off, as a Broyden Jacobian's prediction is
        d = tracker.update(moved)
        if hint is None:
            assert d.kind == "ambiguous"
        else:
            assert d.valid, d.reason
            assert math.dist(d.uv, truth["gripper"].centroid) < 0.5


def test_a_wrong_prediction_does_not_lose_the_target_where_it_was_seen() -> None:
    """The controller predicted a step the arm did not make (the marker stayed where it
    was seen) and a look-alike of the marker's colour stands 29 px from the prediction:
    the candidate at the last sighting is the marker (the realistic scene's failure at
    a vertical probe); a stale sighting (``seen_updates`` looks old) no longer counts."""
    decoy = ("sphere", (176.0, 300.0, 8.0), GRIPPER_RGB)
    img, truth = _scene(obj=None, gripper=(200.3, 260.7, 8.0), extras=[decoy], seed=3)
    for stale in (False, True):
        tracker = Tracker(CFG.gripper, CFG.tracker)
        tracker.predict((200.0, 261.0))  # found first near its home, as at a grasp's start
        assert tracker.update(img).valid
        if stale:
            for _ in range(CFG.tracker.seen_updates):
                tracker.update(np.full_like(img, 128))  # looks that do not see it
        tracker.predict((205.0, 288.0))  # 28 px below it (31 px from the look-alike): a step predicted, not made
        d = tracker.update(img)
        if stale:
            assert d.kind == "ambiguous", d.reason
        else:
            assert d.valid, d.reason
            assert math.dist(d.uv, truth["gripper"].centroid) < 0.5
            assert "last seen or is expected" in d.note


def test_a_marker_in_front_of_a_look_alike_is_measured_from_its_own_outline() -> None:
    """A pale-green cylinder (the realistic scene's look-alike) behind the marker, its
    edge 6 px behind the marker's, on every side, under blur and noise: the marker is
    measured (the look-alike's pixels are taken out of the colour signal its outline's
    rays run on, so they end at the marker's edge) and lies within 1 px of the truth."""
    prior = Appearance(CFG.gripper, CFG.tracker).prior(first_look=False, last=(200.0, 260.0))
    errors = []
    for ang in range(0, 360, 45):
        for seed in (0, 1):
            img = S.background()
            d = 8.5 + 14.0 - 6.0
            a = math.radians(ang)
            S.draw_cylinder(img, (200.3 + d * math.cos(a), 260.7 + d * math.sin(a)), 14.0, 22.0, rgb=PALE_GREEN)
            truth = S.draw_sphere(img, (200.3, 260.7), 8.5)
            img = S.add_noise(S.blur(img, 1.25), 5.0, np.random.default_rng(seed))
            det = detect(img, CFG.gripper, expected_radius=8.8, sphere=CFG.sphere, prior=prior)
            assert det.valid, (ang, seed, det.reason)
            errors.append(math.dist(det.uv, truth.centroid))
    assert max(errors) < 1.0 and float(np.median(errors)) < 0.6, errors  # blur 1.25 and noise 5: "lab hard"



def test_a_flat_look_alike_is_split_off_even_where_otsu_lands_on_its_value() -> None:
    """Two flat populations (a sharp image): Otsu's threshold lands on the paler one's
    quantised value, whose true value can lie just above it; it must still count as the
    look-alike's side (the realistic green at gain 0.83 behind a marker, clean render)."""
    marker = np.array(CFG.gripper.chroma.chroma)
    colour = (float(marker[0]), float(marker[1]))
    found = None
    for g in range(140, 200):  # a pale green whose fraction toward the marker's colour sits above its bin
        bgr = np.array([60.0, float(g), 64.0])
        e = np.array([1.0 - colour[0] - colour[1], colour[1], colour[0]]) - 1.0 / 3.0
        frac = float(bgr @ (e / (e @ e)) / bgr.sum())
        if 0.1 < (frac / 1.5 * 255.0) % 1.0 < 0.4:
            found = bgr
            break
    assert found is not None
    crop = np.zeros((20, 20, 3), np.uint8)
    crop[:, :14] = found.astype(np.uint8)
    crop[:, 14:] = (51, 204, 25)  # the marker's green (BGR)
    comp = np.ones((20, 20), np.uint8)
    core = colour_core(crop, comp, colour, CFG.gripper.split_contrast)
    assert core is not None
    assert core[:, 16:19].all() and not core[:, :12].any()


def test_a_tracked_target_may_read_purer_or_off_to_the_side_but_never_paler() -> None:
    """Where the target is tracked, a colour read off by JPEG's ringing at a saturated
    neighbour still fits (TRACKED_COLOUR_SLACK); elsewhere, or paler, it does not."""
    from vision.config import GREY_CHROMA
    from vision.lookalike import TRACKED_COLOUR_SLACK

    prior = TargetPrior(colour=(0.23, 0.65), colour_tolerance=0.08, colour_purer=0.3, colour_source="learned",
                        last=(100.0, 100.0), continuity_px=30.0)
    e = np.subtract(prior.colour, GREY_CHROMA)
    side = np.array([-e[1], e[0]])

    def at(along: float, off: float) -> tuple[float, float]:
        return tuple(np.add(GREY_CHROMA, along * e + off * side))

    purer, aside, paler = at(1.36, 0.0), at(1.0, 0.1), at(0.85, 0.0)
    for chroma in (purer, aside):
        assert prior.colour_problem(chroma, "gripper")  # anywhere: refused
        assert prior.colour_problem(chroma, "gripper", tracked=True) == ""
    assert "where it is tracked" in prior.colour_problem(paler, "gripper", tracked=True)
    assert prior.colour_problem(at(1.0 + 0.3 * TRACKED_COLOUR_SLACK + 0.02, 0.0), "gripper", tracked=True)

    class Blob:
        area, per_length, per_width = 100, 1.0, 1.0

        def __init__(self, uv):
            self.centroid = uv

    assert prior.tracked_here(Blob((110.0, 110.0))) and not prior.tracked_here(Blob((150.0, 100.0)))
    assert not TargetPrior().tracked_here(Blob((0.0, 0.0)))  # nothing says where it is


def test_forgetting_the_position_searches_the_full_frame_and_keeps_the_first_look() -> None:
    tracker = Tracker(CFG.gripper, CFG.tracker)
    img, _ = _scene(obj=None)
    assert tracker.update(img).valid
    assert tracker.update(img).search == "window"
    tracker.forget_position()
    img, truth = _scene(obj=None, gripper=(300.0, 150.0, 8.0), seed=3)  # moved far: beyond any window
    d = tracker.update(img)
    assert d.search == "full" and d.valid, d.reason
    assert math.dist(d.uv, truth["gripper"].centroid) < 0.5
    assert tracker.appearance.epoch == 0  # the same grasp: no new first look


def test_a_marker_with_a_look_alike_close_beside_it_is_crowded_and_one_far_off_is_not() -> None:
    """A small cylinder of the marker's own green standing 30 px from it: the marker is
    found (tracked), and crowded (its clearance, centre distance over the radii summed,
    below CROWDED_SPAN); a pale-green one touching it, split off, crowded too; the
    cylinder 120 px off leaves it clear, and with no look-alike in view its clearance
    is infinite."""
    from vision.observation import CROWDED_SPAN

    prior = Appearance(CFG.gripper, CFG.tracker).prior(first_look=False, last=(200.0, 260.0))
    clearances = {}
    for name, offset in (("near", 30.0), ("touching", 8.5 + 14.0 - 6.0), ("far", 120.0), ("none", None)):
        img = S.background()
        if name == "touching":
            S.draw_cylinder(img, (200.3 + offset, 260.7), 14.0, 22.0, rgb=PALE_GREEN)
        elif offset is not None:
            S.draw_cylinder(img, (200.3 + offset, 260.7), 7.0, 14.0, rgb=GRIPPER_RGB)
        S.draw_sphere(img, (200.3, 260.7), 8.5)
        img = S.add_noise(S.blur(img, 1.0), 3.0, np.random.default_rng(1))
        det = detect(img, CFG.gripper, expected_radius=8.8, sphere=CFG.sphere, prior=prior)
        assert det.valid, (name, det.reason)
        clearances[name] = det.clearance
        assert det.crowded == (det.clearance < CROWDED_SPAN)
    assert clearances["near"] < CROWDED_SPAN and clearances["touching"] < CROWDED_SPAN, clearances
    assert CROWDED_SPAN < clearances["far"] < math.inf and clearances["none"] == math.inf, clearances


def test_back_at_a_seen_pose_a_look_alike_a_few_pixels_off_is_not_the_marker() -> None:
    """The arm back at a pose where the marker was seen (``exact``): the candidate at
    that sighting is the marker even with a look-alike of its colour and size 18 px
    away, and where it was seen since (at the pose left, between the two) says nothing;
    a prediction from a motion keeps the 20 px floor and stays ambiguous."""
    decoy = ("sphere", (215.0, 271.0, 8.0), GRIPPER_RGB)
    img, truth = _scene(obj=None, gripper=(200.3, 260.7, 8.0), extras=[decoy], seed=5)
    assert 17.0 < math.dist((200.3, 260.7), decoy[1][:2]) < 19.0
    for exact in (False, True):
        tracker = Tracker(CFG.gripper, CFG.tracker)
        tracker.predict((205.0, 264.0))
        tracker.update(np.full_like(img, 128))  # nothing seen there
        tracker.predict((201.0, 261.5), exact=exact)
        d = tracker.update(img)
        if exact:
            assert d.valid, d.reason
            assert math.dist(d.uv, truth["gripper"].centroid) < 0.6
            assert "clearly nearest" in d.note
        else:
            assert d.kind == "ambiguous", d.reason


def test_the_exact_anchor_ignores_a_stale_sighting_and_keeps_its_margin() -> None:
    """TargetPrior.nearest_anchor: exact trusts ``last`` alone, with the 8 px floor
    and the 2.5 margin; without exact, a sighting between the two candidates leaves
    them undecided."""

    class B:
        def __init__(self, u: float, v: float) -> None:
            self.area, self.centroid, self.per_length, self.per_width = 160, (u, v), 0.7, 0.7

    marker, cylinder = B(296.0, 143.0), B(297.0, 172.0)
    prior = TargetPrior(last=(298.5, 144.0), seen=(293.0, 159.4))
    assert prior.nearest_anchor([marker, cylinder]) is None  # 17 px from the sighting: under the 20 px floor
    prior.exact = True
    assert prior.nearest_anchor([marker, cylinder]) is marker
    near = B(301.0, 150.0)  # 6.5 px from the anchor, not 2.5 times as far as the marker
    assert prior.nearest_anchor([marker, near]) is None


def test_a_blob_cut_by_the_window_does_not_make_a_whole_marker_ambiguous() -> None:
    """In a window search, a look-alike of the marker's colour larger than the marker
    and cut by the window's edge (coming into view) is no rival of the whole marker
    inside it; the whole image, where it is whole, still leaves the two ambiguous."""
    decoy = ("sphere", (200.0, 292.0, 14.0), GRIPPER_RGB)
    img, truth = _scene(obj=None, gripper=(200.3, 260.7, 8.0), extras=[decoy], seed=11)
    window = (170, 230, 60, 60)  # cuts the look-alike at its top
    d = detect(img, CFG.gripper, roi=window)
    assert d.valid, d.reason
    assert math.dist(d.uv, truth["gripper"].centroid) < 0.6
    assert detect(img, CFG.gripper, expected_radius=None).kind in ("ambiguous", "ok")
