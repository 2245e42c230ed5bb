"""The partly hidden marker on the twin's rendered frames, against its ground truth, and
the detection's robustness to what real cameras do (sim_twin.twin.effects).

A fixed seeded set of twin views (tools.bench.occlusion.render_views) is rendered once;
painted occluders (the arm's greys) hide 0-60 % of the marker's pixels, counted with the
segmentation mask. Truth: the twin's image-of-sphere centre. The full figures, over
thousands of cases, are ``python -m tools.bench.occlusion``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pybullet")

from tools.bench import occlusion as B  # noqa: E402
from vision.config import VisionConfig  # noqa: E402
from vision.track import Tracker  # noqa: E402

CFG = VisionConfig()
#: The guarantee: up to 40 % hidden, every valid estimate within 0.5 px of the truth
#: and the median within 0.2 px (on the twin's frames, no effect). The seeded set here
#: stays inside it; bench_occlusion's thousands of cases put the 99th percentile at
#: ~0.45 px and the worst at ~0.5 px.
MAX_PX, MEDIAN_PX = 0.5, 0.2
#: Up to 40 % hidden, at most this fraction may be refused (no effect).
MAX_FLAGGED = 0.15
#: Poses of the seeded set (two cameras each).
POSES = 10


@pytest.fixture(scope="module")
def views() -> list[B.View]:
    return B.render_views(POSES, seed=3)


@pytest.fixture(scope="module")
def whole(views) -> list[B.View]:
    w = [v for v in views if v.hidden == 0.0]
    assert len(w) >= 8, "too few whole-marker views to test with"
    return w


def _painted(whole, effect: str = "none", fractions=B.FRACTIONS) -> list[B.Result]:
    return B.painted(whole, [effect], CFG, seed=5, fractions=fractions)


def test_up_to_40_percent_hidden_the_estimate_is_within_half_a_pixel(whole) -> None:
    res = [r for r in _painted(whole, fractions=(0.0, 0.1, 0.2, 0.3, 0.4))]
    assert len(res) >= 100
    valid = [r for r in res if r.detection.valid]
    errors = np.array([r.error for r in valid])
    print(f"{len(res)} cases, {len(valid)} valid: median {np.median(errors):.3f} px, max {errors.max():.3f} px")
    assert 1.0 - len(valid) / len(res) <= MAX_FLAGGED
    assert np.median(errors) <= MEDIAN_PX
    assert errors.max() <= MAX_PX, sorted(errors)[-5:]
    # Every refusal says why.
    for r in res:
        if not r.detection.valid:
            assert r.detection.kind in ("occluded", "shape", "size") and r.detection.reason


def test_whole_and_sliver_cut_markers_are_valid_with_a_small_sigma(whole) -> None:
    """The refusal that cost grasps: a finger takes a sliver off the marker."""
    res = _painted(whole, fractions=(0.0, 0.1))
    assert all(r.detection.valid for r in res), [r.detection.reason for r in res if not r.detection.valid]
    for r in res:
        assert 0.0 < r.detection.sigma < 0.2
        assert r.error < 0.45


def test_sigma_grows_with_the_hidden_fraction_and_is_honest(whole) -> None:
    res = _painted(whole, fractions=(0.0, 0.2, 0.4))
    by = {f: [r for r in res if r.nominal == f and r.detection.valid] for f in (0.0, 0.2, 0.4)}
    sig = {f: float(np.mean([r.detection.sigma for r in rs])) for f, rs in by.items()}
    assert sig[0.0] < sig[0.2] < sig[0.4]
    for f, rs in by.items():
        rms_axis = math.sqrt(np.mean([r.error**2 for r in rs]) / 2.0)
        print(f"{f:.0%} hidden: mean sigma {sig[f]:.3f} px, real rms per coordinate {rms_axis:.3f} px")
        assert 0.6 * sig[f] <= rms_axis <= 1.5 * sig[f]
        for r in rs:
            # The estimate: of the area or of the outline, whichever is larger (a bar
            # across the marker hides more outline than area).
            assert r.hidden - 0.1 <= r.detection.hidden <= r.hidden + 0.2


def test_beyond_what_can_be_estimated_it_is_flagged(whole) -> None:
    res = _painted(whole, fractions=(0.5, 0.6))
    flagged = [r for r in res if not r.detection.valid]
    assert len(flagged) >= 0.85 * len(res)
    assert all(r.detection.kind in ("occluded", "shape", "size") and r.detection.reason for r in flagged), \
        {r.detection.kind for r in flagged}
    assert sum(r.detection.kind == "occluded" for r in flagged) >= 0.5 * len(flagged)
    # What still passes is not a shifted centroid.
    for r in res:
        if r.detection.valid:
            assert r.error < 1.0


def test_natural_occlusion_by_the_fingers_is_measured(views) -> None:
    hidden = [v for v in views if v.hidden >= B.NATURAL_MIN]
    assert hidden, "the seeded poses have no natural occlusion: the test would prove nothing"
    res = B.natural(hidden, ["none"], CFG, seed=5)
    for r in res:
        if r.detection.valid:
            assert r.error < 0.6, (r.hidden, r.detection.summary())
        else:
            assert r.hidden > 0.2, (r.hidden, r.detection.reason)


# ---------------------------------------------------------------- what real cameras do
#: Per effect: largest median error (px) of whole and up-to-20 %-hidden markers, largest
#: fraction of those refused. JPEG 60 smears colour edges over 2-4 px (4:2:0): larger
#: errors, reported with larger sigmas (a partly hidden one is refused more often than not).
ROBUST = {
    "light +40%": (0.2, 0.02), "light -40%": (0.2, 0.02), "shadow": (0.2, 0.02), "noise": (0.2, 0.02),
    "defocus": (0.25, 0.05), "JPEG 60": (0.6, 0.5), "distractors": (0.2, 0.05),
}


@pytest.mark.parametrize("effect", list(ROBUST))
def test_one_tuning_survives_each_effect(whole, effect: str) -> None:
    res = _painted(whole, effect, fractions=(0.0, 0.1, 0.2))
    valid = [r for r in res if r.detection.valid]
    median, flagged = ROBUST[effect]
    errors = np.array([r.error for r in valid])
    print(f"{effect}: {len(valid)}/{len(res)} valid, median {np.median(errors):.3f} px, max {errors.max():.3f} px, "
          f"mean sigma {np.mean([r.detection.sigma for r in valid]):.3f} px")
    assert 1.0 - len(valid) / len(res) <= flagged
    assert np.median(errors) <= median
    # No look-alike is ever taken for the marker, and errors stay within a few sigma.
    for r in valid:
        assert r.error <= 4.0 * r.detection.sigma + 0.1, (effect, r.error, r.detection.sigma)


@pytest.mark.parametrize("effect", ["none", "light +40%", "light -40%", "shadow", "noise", "defocus", "JPEG 60"])
def test_the_object_survives_each_effect(views, effect: str) -> None:
    res = B.objects(views, [effect], CFG, seed=5)
    assert len(res) >= 6
    valid = [r for r in res if r.detection.valid]
    assert len(valid) >= 0.9 * len(res), [r.detection.reason for r in res if not r.detection.valid]
    errors = np.array([r.error for r in valid])
    assert np.median(errors) <= (0.4 if effect in ("defocus", "JPEG 60") else 0.2)
    assert errors.max() < 1.0
    # Its sigma: the configured floor, more for blurred or compressed edges (honest).
    assert all(r.detection.sigma >= CFG.object.centroid_sigma for r in valid)
    assert all(r.error <= 4.0 * r.detection.sigma for r in valid), [(r.error, r.detection.sigma) for r in valid]
    if effect in ("defocus", "JPEG 60"):
        assert np.mean([r.detection.sigma for r in valid]) >= 1.3 * CFG.object.centroid_sigma


def test_distractors_are_not_taken_for_the_marker_while_tracking(whole) -> None:
    """Look-alike discs (0.6-1.6 marker radii) and a cable of the marker's colour around
    the tracked marker: the window, the learned radius and the shape keep them out."""
    res = _painted(whole, "distractors", fractions=(0.0, 0.2, 0.4))
    assert all(r.error <= B.WRONG_PX for r in res if r.detection.valid)
    assert sum(r.detection.valid for r in res) >= 0.8 * len(res)


def test_a_primed_tracker_rejects_a_bigger_look_alike_in_a_full_search(whole) -> None:
    from sim_twin.twin import effects

    v = whole[0]
    tr = Tracker(CFG.gripper, CFG.tracker, sphere=CFG.sphere)
    assert tr.update(v.image).valid
    r = tr.expected_radius
    assert r is not None
    # A disc of the marker's colour, 1.5 times its radius, far from it; the tracker's
    # window is forgotten (a fresh full search) but its radius is not.
    far = (v.truth[0] + 60.0 if v.truth[0] < B.CROP / 2 else v.truth[0] - 60.0, v.truth[1])
    img = effects.paint_disc(v.image, far, 1.5 * r, B._bgr(B.GRIPPER_RGB))
    tr._last = None
    d = tr.update(img)
    assert d.valid and math.dist(d.uv, v.truth) < 0.5, d.summary()
