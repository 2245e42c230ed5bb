"""Benchmark: the marker's and the object's detection accuracy on the twin's rendered
frames, against its ground truth, with parts of the marker hidden and what real cameras
do to images (run: ``python -m tools.bench.occlusion``; prints figures, no pass/fail).
About 600 lines, and kept whole: one program printing one report; its occluders, camera
effects and tables are used nowhere else, and its views (:func:`render_views`, with
:func:`outline_mask`, which :mod:`tools.bench.roll` borrows) stay beside the cases they
are rendered for.

Cases, all from frames the twin renders with the arm placed at poses near the object
(:meth:`Twin.set_joints`: vertical gripper, random wrist roll and finger gap):

* **painted**: frames whose marker is whole get a grey polygon (the arm's light or dark
  grey, shaded) painted over a chosen fraction of the marker's pixels (0-60 %, counted
  with the segmentation mask): a straight edge, a corner, or a bar across the marker;
* **natural**: frames where the arm itself (fingers, hand) hides part of the marker,
  the hidden fraction measured against the rasterised image-of-sphere outline;
* **behind**: frames whose marker is whole get a disc of the realistic scene's green
  look-alike painted behind it (the marker's pixels kept), touching it or reaching
  behind it: the marker seen in front of a distractor, as a camera looking down past
  the gripper at the bench sees it.

Truth: the twin's image-of-sphere centre (``GroundTruth.gripper_blob_uv``) for the
marker; the object's segmentation centroid with the arm folded away for the object.
Effects (:mod:`sim_twin.twin.effects`): none, light +-40 %, a shadow (half the light)
whose edge crosses the marker, sensor noise, defocus, JPEG 60, distractor discs and
bars of both targets' exact colours elsewhere in the view, look-alikes of the realistic
scene's paler orange and green, and all of a lab camera at once: ``lab`` (the realistic
scene's defocus, noise and JPEG 75) and ``lab hard`` (the strengths above: defocus 1.25,
noise 5, JPEG 60). A second set of views is rendered under the realistic scene's lamp
(``sim_twin/scenes/realistic.toml``: strong directional light, shadows, the wooden
bench; its camera effects off, so that occluders are painted before them) and run
under the effects in LAB_LIT_EFFECTS. Painted cases go through a
:class:`~vision.track.Tracker` that first saw the same frame without the occluder (so
it knows the marker's radius and where it is, as during a grasp); natural cases through
a fresh one (no prior: the harder case).

Per hidden fraction and effect: cases, the fraction flagged (refused), valid estimates
of the wrong blob (more than WRONG_PX off: a look-alike taken), the median,
99th-percentile and largest error (px) of the other valid estimates, and beside them
the mean reported sigma and the real rms error per coordinate (an honest sigma has the
two alike). ``--quick`` runs a smaller set; ``--fit`` also fits the marker's
uncertainty model (:mod:`vision.calibrate`) to every valid estimate up to ESTIMATED
hidden and prints the constants for :class:`~vision.config.SphereFitConfig` with the
honesty they give per effect.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from sim_twin.twin import Twin, effects, load_scene
from sim_twin.twin.placement import grasp_height_mm, place_object_random, vertical_ik
from sim_twin.twin.scene import Scene
from sim_twin.twin.truth import ground_truth
from sim_twin.twin.urdf import ARM_DARK, ARM_LIGHT
from vision.calibrate import FITTED, fit_sigma_model, honesty, negative_log_likelihood
from vision.config import GRIPPER_RGB, OBJECT_RGB, VisionConfig, load_config
from vision.detect import Detection
from vision.track import Tracker

#: Hidden fractions of the painted cases; those above ESTIMATED may be flagged.
FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
ESTIMATED = 0.4
#: Occluder shapes of the painted cases.
KINDS = ("edge", "corner", "bar")
#: Side of the square crop around the marker the detector sees (px): a 64-px tracking
#: window and the distractors around it; multiple of 16 so JPEG blocks keep their grid.
CROP = 160
CROP_ALIGN = 16
#: A frame's marker is whole if its segmentation covers all of its rasterised
#: image-of-sphere outline eroded by a pixel (hidden fraction 0).
#: Supersampling of the outline's rasterisation.
OUTLINE_SUPERSAMPLE = 4
#: Natural cases: at least this much hidden to count.
NATURAL_MIN = 0.02
#: Poses: around the object within this (mm) and up to this above the grasp height.
NEAR_MM, ABOVE_MM = 45.0, 70.0
#: Wrist roll range (deg) and waist offset (deg) of the sampled poses.
ROLL_DEG, WAIST_DEG = 90.0, 8.0
#: Effects' strengths: light gain, shadow factor, noise (grey levels), blur (px), JPEG.
LIGHT_UP, LIGHT_DOWN, SHADOW, NOISE, BLUR, JPEG_QUALITY = 1.4, 0.6, 0.5, 5.0, 1.25, 60
#: The realistic scene's camera (realistic.toml): defocus (px), noise (grey levels), JPEG.
LAB_BLUR, LAB_NOISE, LAB_JPEG = 1.0, 3.0, 75
#: The realistic scene's look-alikes' colours (sim_twin DistractorSpec's defaults).
LOOKALIKE_RGB = ((0.85, 0.40, 0.10), (0.25, 0.70, 0.25))
#: The lab-lit views: the scene, and the effects they are run under.
LAB_SCENE = "sim_twin/scenes/realistic.toml"
LAB_LIT_EFFECTS = ("none", "light -40%", "lab", "lab hard", "look-alikes")
#: Occluder shading: the arm's grey at this range of brightness.
SHADE = (0.6, 1.0)
#: Distractors: at least this far (px) from the marker's centre (outside the tracking
#: window), radii relative to the marker's.
DISTRACTOR_GAP = 46.0
DISTRACTOR_RADII = (0.6, 1.6)


@dataclass
class View:
    """One rendered camera image around the marker, with its truth (crop coordinates)."""

    image: np.ndarray
    marker: np.ndarray  # bool, the marker's segmentation pixels
    outline: np.ndarray  # bool, the rasterised image-of-sphere outline
    truth: tuple[float, float]
    hidden: float  # the hidden fraction of the marker (0: its outline's core all seen)
    object_truth: tuple[float, float] | None = None  # object's centroid, arm folded away
    object_image: np.ndarray | None = None  # the crop with the arm folded away
    core_hidden: float = 0.0  # fraction of the outline's core (eroded 1 px) not covered
    ratio: float = 1.0  # segmentation pixels / outline pixels


@dataclass
class Result:
    """One detection against its truth."""

    group: str  # e.g. "painted", "natural", "object"
    effect: str
    hidden: float
    detection: Detection
    truth: tuple[float, float]
    nominal: float = 0.0  # the bin (painted: the fraction asked for)

    @property
    def error(self) -> float:
        return math.dist(self.detection.uv, self.truth) if self.detection.valid else math.nan


def _crop_origin(u: float, v: float, w: int, h: int) -> tuple[int, int]:
    x = int(round(u - CROP / 2)) // CROP_ALIGN * CROP_ALIGN
    y = int(round(v - CROP / 2)) // CROP_ALIGN * CROP_ALIGN
    return min(max(x, 0), w - CROP), min(max(y, 0), h - CROP)


def _seg_centroid(mask: np.ndarray) -> tuple[float, float] | None:
    ys, xs = np.nonzero(mask)
    return (float(xs.mean()), float(ys.mean())) if len(xs) else None


def lab_scene(path: str = LAB_SCENE) -> Scene:
    """The realistic scene's light, shadows and bench without its camera effects (they
    are applied after the occluders are painted), distractors or dropped frames."""
    s = load_scene(path)
    return dataclasses.replace(
        s, render=dataclasses.replace(s.render, jpeg_quality=0, defocus_px=0.0, exposure_drift=0.0),
        cameras=tuple(dataclasses.replace(c, pixel_noise=0.0) for c in s.cameras),
        distractors=dataclasses.replace(s.distractors, count=0), timing=dataclasses.replace(s.timing, drop_probability=0.0))


def render_views(poses: int, seed: int, scene: Scene | str | None = None) -> list[View]:
    """Views of the marker (both cameras) at ``poses`` random poses near random object
    placements in ``scene`` (default: the twin's); each view also carries the object's
    truth with the arm folded away."""
    out: list[View] = []
    rng = np.random.default_rng(seed)
    with Twin(scene=scene, seed=seed) as twin:
        marker_id = twin.arm_id + ((twin.tool_link + 1) << 24)
        radius_m = twin.scene.marker.radius_mm * 1e-3
        gg = twin.geometry
        nest = twin.model.nest_joints_deg
        done = 0
        while done < poses:
            ox, oy = place_object_random(twin, rng)
            for _ in range(3):
                j = vertical_ik(twin.model, ox + rng.uniform(-NEAR_MM, NEAR_MM), oy + rng.uniform(-NEAR_MM, NEAR_MM),
                                grasp_height_mm(twin.scene) + rng.uniform(0.0, ABOVE_MM))
                if j is None:
                    continue
                joints = list(j)
                joints[0] += rng.uniform(-WAIST_DEG, WAIST_DEG)
                joints[4] = rng.uniform(-ROLL_DEG, ROLL_DEG)
                if not twin.model.within_limits(joints):
                    continue
                # Fingers with nothing between them stay clear of the marker (closer, they
                # would be gripping something smaller than it).
                narrowest = max(gg.closed_half_gap_mm, twin.scene.marker.radius_mm + 1.0)
                twin._set_fingers(rng.uniform(narrowest, gg.open_half_gap_mm) * 1e-3, reset=True)
                twin.set_joints(joints)
                gt = ground_truth(twin)
                frames = [(c, *twin.render_with_segmentation(c)) for c in (0, 1) if gt.gripper_blob_uv[c] is not None]
                g = twin.gripper_position_mm() * 1e-3
                outlines = {c: twin.cameras[c].sphere_outline(g, radius_m) for c, _, _ in frames}
                twin.set_joints((joints[0], *nest[1:]))  # arm folded away: the object whole
                away = {c: twin.render_with_segmentation(c) for c, _, _ in frames}
                twin.set_joints(joints)
                for c, img, seg in frames:
                    u, v = gt.gripper_blob_uv[c]  # type: ignore[misc]
                    h, w = img.shape[:2]
                    x0, y0 = _crop_origin(u, v, w, h)
                    sl = (slice(y0, y0 + CROP), slice(x0, x0 + CROP))
                    poly = outlines[c] - (x0, y0)
                    if poly.min() < 1 or poly.max() > CROP - 2:
                        continue  # the marker's outline is not inside the crop
                    marker = seg == marker_id
                    o = outline_mask(poly, (CROP, CROP))
                    m = marker[sl]
                    core = cv2.erode(o.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
                    obj = away[c][1][sl] == twin.object_id
                    view = View(img[sl].copy(), m.copy(), o, (u - x0, v - y0), 0.0,
                                _seg_centroid(obj) if obj.any() and not _touches_border(obj) else None, away[c][0][sl].copy())
                    view.core_hidden = 1.0 - float((m & core).sum()) / max(float(core.sum()), 1.0)
                    view.ratio = float(m.sum()) / float(o.sum())
                    out.append(view)
                done += 1
    # The renderer draws the marker slightly smaller than its analytic outline (by the
    # ratio of whole views' pixel counts): hidden fractions are relative to that.
    whole = [v.ratio for v in out if v.core_hidden <= 0.0]
    scale = float(np.median(whole)) if whole else 1.0
    for v in out:
        v.hidden = max(0.0, 1.0 - v.ratio / scale) if v.core_hidden > 0.0 else 0.0
    return out


def outline_mask(poly: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The pixels (bool, ``shape``) whose centre lies inside the polygon ``poly`` (N, 2),
    from its coverage on a supersampled grid (at least half covered)."""
    k = OUTLINE_SUPERSAMPLE
    pts = np.round(((poly + 0.5) * k - 0.5) * 16).astype(np.int32).reshape(-1, 1, 2)
    fine = np.zeros((shape[0] * k, shape[1] * k), np.uint8)
    cv2.fillPoly(fine, [pts], 255, cv2.LINE_8, 4)
    cover = cv2.resize(fine, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    return cover >= 128


def _touches_border(mask: np.ndarray) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


# ------------------------------------------------------------------ painted occluders
def occluder(marker: np.ndarray, fraction: float, kind: str, rng: np.random.Generator) -> tuple[np.ndarray | None, float]:
    """A polygon (N, 2) covering ``fraction`` of the ``marker`` pixels (as near as the
    pixel grid allows), of ``kind`` edge / corner / bar at a random angle, and the
    fraction it covers. None for a fraction of 0."""
    if fraction <= 0:
        return None, 0.0
    ys, xs = np.nonzero(marker)
    c = np.array([xs.mean(), ys.mean()])
    r = math.sqrt(len(xs) / math.pi)
    th = rng.uniform(0.0, 2.0 * math.pi)
    n = np.array([math.cos(th), math.sin(th)])
    t = np.array([-n[1], n[0]])
    big = 4.0 * r + 20.0
    if kind == "edge":
        def poly(d: float) -> np.ndarray:
            p0 = c + n * d
            return np.array([p0 - t * big, p0 + t * big, p0 + t * big + n * big, p0 - t * big + n * big])
        lo, hi = -1.5 * r, 1.5 * r
    elif kind == "corner":
        half = rng.uniform(math.radians(30.0), math.radians(60.0))
        a1 = np.array([math.cos(th + half), math.sin(th + half)])
        a2 = np.array([math.cos(th - half), math.sin(th - half)])

        def poly(d: float) -> np.ndarray:
            apex = c + n * d
            return np.array([apex, apex + a1 * big, apex + (a1 + a2) * big * 0.7, apex + a2 * big])
        lo, hi = -2.5 * r, 1.5 * r
    elif kind == "bar":
        w = rng.uniform(0.3, 0.8) * r

        def poly(d: float) -> np.ndarray:
            p0 = c + n * d
            return np.array([p0 - t * big - n * w, p0 + t * big - n * w, p0 + t * big + n * w, p0 - t * big + n * w])
        lo, hi = 0.0, 1.5 * r + w
    else:
        raise ValueError(f"occluder kind {kind!r} not one of {KINDS}")
    total = float(marker.sum())

    def covered(p: np.ndarray) -> float:
        m = np.zeros(marker.shape, np.uint8)
        cv2.fillPoly(m, [np.round(p * 16).astype(np.int32).reshape(-1, 1, 2)], 1, cv2.LINE_8, 4)
        return float((m.astype(bool) & marker).sum()) / total

    for _ in range(24):  # coverage falls as d grows
        mid = (lo + hi) / 2.0
        if covered(poly(mid)) > fraction:
            lo = mid
        else:
            hi = mid
    p_lo, p_hi = poly(lo), poly(hi)
    f_lo, f_hi = covered(p_lo), covered(p_hi)
    return (p_lo, f_lo) if abs(f_lo - fraction) <= abs(f_hi - fraction) else (p_hi, f_hi)


def arm_grey(rng: np.random.Generator) -> tuple[int, int, int]:
    """The arm's light or dark grey (BGR), at a random shading."""
    rgb = ARM_LIGHT if rng.random() < 0.5 else ARM_DARK
    k = rng.uniform(*SHADE)
    return tuple(int(round(255 * ch * k)) for ch in rgb[2::-1])  # type: ignore[return-value]


# ------------------------------------------------------------------ effects
def _bgr(rgb: tuple[float, float, float], k: float = 1.0) -> tuple[int, int, int]:
    return tuple(int(round(255 * ch * k)) for ch in rgb[::-1])  # type: ignore[return-value]


def _shadow(img: np.ndarray, centre: tuple[float, float], radius: float, rng: np.random.Generator) -> np.ndarray:
    """Half the light beyond a line crossing near the marker (the arm's shadow)."""
    th = rng.uniform(0.0, 2.0 * math.pi)
    n = np.array([math.cos(th), math.sin(th)])
    t = np.array([-n[1], n[0]])
    p0 = np.asarray(centre) + n * rng.uniform(-12.0, 12.0)
    big = 2.0 * CROP
    pts = np.array([p0 - t * big, p0 + t * big, p0 + t * big + n * big, p0 - t * big + n * big])
    return effects.shadow(img, pts, SHADOW)


def _distractors(img: np.ndarray, centre: tuple[float, float], radius: float, rng: np.random.Generator,
                 colours: tuple[tuple[float, float, float], ...] = (GRIPPER_RGB, OBJECT_RGB)) -> np.ndarray:
    """Discs of the marker's and the object's colour (or ``colours``) and a bar of the
    first, away from the marker."""
    out = img
    placed = 0
    while placed < 4:
        p = rng.uniform(12.0, CROP - 12.0, 2)
        if math.dist(p, centre) < DISTRACTOR_GAP:
            continue
        rgb = colours[placed % 2]
        out = effects.paint_disc(out, (float(p[0]), float(p[1])), radius * rng.uniform(*DISTRACTOR_RADII), _bgr(rgb, rng.uniform(0.7, 1.0)))
        placed += 1
    while True:  # a cable of the marker's colour
        a = rng.uniform(8.0, CROP - 8.0, 2)
        b = a + rng.uniform(-40.0, 40.0, 2)
        mid = (a + b) / 2
        if min(math.dist(a, centre), math.dist(b, centre), math.dist(mid, centre)) >= DISTRACTOR_GAP:
            break
    d = (b - a) / max(np.linalg.norm(b - a), 1e-9)
    nrm = np.array([-d[1], d[0]]) * 2.0
    return effects.paint_polygon(out, np.array([a - nrm, b - nrm, b + nrm, a + nrm]), _bgr(colours[0], 0.85))


def _camera(img: np.ndarray, blur: float, noise: float, quality: int, rng: np.random.Generator) -> np.ndarray:
    """A camera's effects in its order: optics, sensor, encoding."""
    return effects.jpeg(effects.sensor_noise(effects.defocus(img, blur), noise, rng), quality)


#: A valid estimate this far (px) from the truth is another blob (a look-alike taken).
WRONG_PX = 3.0
#: Effects the tracker is primed without (they appear while it tracks).
PRIMED_CLEAN = frozenset({"distractors", "look-alikes"})
Effect = Callable[[np.ndarray, tuple[float, float], float, np.random.Generator], np.ndarray]
EFFECTS: dict[str, Effect] = {
    "none": lambda img, c, r, g: img,
    "light +40%": lambda img, c, r, g: effects.exposure(img, LIGHT_UP),
    "light -40%": lambda img, c, r, g: effects.exposure(img, LIGHT_DOWN),
    "shadow": _shadow,
    "noise": lambda img, c, r, g: effects.sensor_noise(img, NOISE, g),
    "defocus": lambda img, c, r, g: effects.defocus(img, BLUR),
    "JPEG 60": lambda img, c, r, g: effects.jpeg(img, JPEG_QUALITY),
    "distractors": _distractors,
    "look-alikes": lambda img, c, r, g: _distractors(img, c, r, g, LOOKALIKE_RGB),
    "lab": lambda img, c, r, g: _camera(img, LAB_BLUR, LAB_NOISE, LAB_JPEG, g),
    "lab hard": lambda img, c, r, g: _camera(img, BLUR, NOISE, JPEG_QUALITY, g),
}


# ------------------------------------------------------------------ running
def _apply(effect: str, img: np.ndarray, view: View, seed: int, centre: tuple[float, float] | None = None,
           radius: float | None = None) -> np.ndarray:
    """``effect`` on ``img`` with a generator that depends only on the case's seed (the
    primed and the occluded frame get the same shadow and the same distractors), about
    the marker (or the given ``centre`` and ``radius``)."""
    r = radius if radius is not None else math.sqrt(float(view.outline.sum()) / math.pi)
    return EFFECTS[effect](img, centre if centre is not None else view.truth, r, np.random.default_rng(seed))


def painted(views: Iterable[View], effect_names: Iterable[str], cfg: VisionConfig, seed: int,
            fractions: Iterable[float] = FRACTIONS, kinds: Iterable[str] = KINDS) -> list[Result]:
    """Painted occlusion cases of every whole-marker view, under each effect."""
    out: list[Result] = []
    whole = [v for v in views if v.hidden == 0.0]
    rng = np.random.default_rng(seed)
    plans = []
    for vi, view in enumerate(whole):
        for f in fractions:
            for kind in kinds:
                poly, got = occluder(view.marker, f, kind, rng)
                plans.append((vi, f, kind, poly, got, arm_grey(rng), int(rng.integers(1 << 30))))
    for name in effect_names:
        for vi, f, kind, poly, got, grey, case_seed in plans:
            view = whole[vi]
            # The tracker saw the marker whole (radius and window known), under the same
            # light and camera; distractors came into view afterwards.
            base = view.image if name in PRIMED_CLEAN else _apply(name, view.image, view, case_seed)
            tracker = Tracker(cfg.gripper, cfg.tracker, sphere=cfg.sphere)
            tracker.update(base)
            img = view.image if poly is None else effects.paint_polygon(view.image, poly, grey)
            det = tracker.update(_apply(name, img, view, case_seed))
            out.append(Result(f"painted/{kind}", name, got, det, view.truth, f))
    return out


#: Behind cases: the look-alike's edge this far (px) from the marker's outline (negative:
#: it reaches behind the marker), its radius this many times the marker's.
BEHIND_GAPS = (-6.0, -3.0, 0.0, 2.0)
BEHIND_RADII = (0.8, 2.0)
#: The effects the behind cases run under (the realistic scene's camera, and harder).
BEHIND_EFFECTS = ("none", "lab", "lab hard")


def behind(views: Iterable[View], effect_names: Iterable[str], cfg: VisionConfig, seed: int) -> list[Result]:
    """A disc of the realistic scene's green look-alike colour painted behind a whole
    marker (its pixels kept), touching it or reaching behind it by BEHIND_GAPS, at a
    random side; the tracker primed on the view without it (``nominal``: the gap)."""
    out: list[Result] = []
    whole = [v for v in views if v.hidden == 0.0]
    rng = np.random.default_rng(seed + 17)
    plans = []
    for vi, view in enumerate(whole):
        r = math.sqrt(float(view.outline.sum()) / math.pi)
        for gap in BEHIND_GAPS:
            th = rng.uniform(0.0, 2.0 * math.pi)
            big = r * rng.uniform(*BEHIND_RADII)
            d = r + big + gap
            centre = (view.truth[0] + d * math.cos(th), view.truth[1] + d * math.sin(th))
            plans.append((vi, gap, centre, big, rng.uniform(0.7, 1.0), int(rng.integers(1 << 30))))
    for name in effect_names:
        for vi, gap, centre, big, k, case_seed in plans:
            view = whole[vi]
            tracker = Tracker(cfg.gripper, cfg.tracker, sphere=cfg.sphere)
            tracker.update(_apply(name, view.image, view, case_seed))
            img = effects.paint_disc(view.image, centre, big, _bgr(LOOKALIKE_RGB[1], k))
            img[view.marker] = view.image[view.marker]
            det = tracker.update(_apply(name, img, view, case_seed))
            out.append(Result("behind", name, 0.0, det, view.truth, gap))
    return out


def print_behind(results: list[Result], effect_names: Iterable[str]) -> None:
    """One line per effect and gap."""
    print(f"{'effect':17s} {'gap px':>6s} {'n':>5s} {'flag':>6s} {'wrong':>5s} {'median':>6s} {'p99':>6s} {'max':>6s} {'sigma':>6s} {'rms/ax':>6s}  refused as")
    for name in effect_names:
        for gap in BEHIND_GAPS:
            row = summarise([r for r in results if r.effect == name and r.nominal == gap])
            kinds = ", ".join(f"{k} {v}" for k, v in sorted(row.kinds.items()))
            print(f"{name:17s} {gap:6.0f} {row.n:5d} {row.flagged:6.1%} {row.wrong:5d} {_fmt(row.median)} {_fmt(row.p99)} {_fmt(row.worst)} "
                  f"{_fmt(row.sigma)} {_fmt(row.rms_axis)}  {kinds}")


def natural(views: Iterable[View], effect_names: Iterable[str], cfg: VisionConfig, seed: int) -> list[Result]:
    """The views as rendered (the arm hiding what it hides), fresh tracker each."""
    out: list[Result] = []
    for name in effect_names:
        for k, view in enumerate(views):
            tracker = Tracker(cfg.gripper, cfg.tracker, sphere=cfg.sphere)
            det = tracker.update(_apply(name, view.image, view, seed + k))
            out.append(Result("natural", name, view.hidden, det, view.truth, _bin(view.hidden)))
    return out


def objects(views: Iterable[View], effect_names: Iterable[str], cfg: VisionConfig, seed: int) -> list[Result]:
    """The object, whole (arm folded away), against its segmentation centroid (a fresh
    tracker, primed on the clean view for distractors as the marker's is)."""
    out: list[Result] = []
    for name in effect_names:
        for k, view in enumerate(views):
            if view.object_truth is None or view.object_image is None:
                continue
            tracker = Tracker(cfg.object, cfg.tracker, sphere=cfg.sphere)
            if name in PRIMED_CLEAN:
                tracker.update(view.object_image)
            # Distractors the marker's size, away from the object's centre.
            det = tracker.update(_apply(name, view.object_image, view, seed + k, view.object_truth))
            out.append(Result("object", name, 0.0, det, view.object_truth, 0.0))
    return out


def _bin(hidden: float) -> float:
    """The nearest of FRACTIONS (natural cases' bins)."""
    return min(FRACTIONS, key=lambda f: abs(f - hidden))


@dataclass
class Row:
    """Figures of one group of results."""

    n: int = 0
    flagged: float = 0.0
    median: float = math.nan
    p99: float = math.nan
    worst: float = math.nan
    sigma: float = math.nan
    rms_axis: float = math.nan
    kinds: dict[str, int] = field(default_factory=dict)
    wrong: int = 0


def summarise(results: list[Result]) -> Row:
    """Counts, flagged fraction, error figures and sigma of a list of results."""
    row = Row(n=len(results))
    if not results:
        return row
    valid = [r for r in results if r.detection.valid]
    row.flagged = 1.0 - len(valid) / len(results)
    for r in results:
        if not r.detection.valid:
            row.kinds[r.detection.kind] = row.kinds.get(r.detection.kind, 0) + 1
    row.wrong = sum(r.error > WRONG_PX for r in valid)
    valid = [r for r in valid if r.error <= WRONG_PX]
    if valid:
        e = np.array([r.error for r in valid])
        row.median, row.p99, row.worst = float(np.median(e)), float(np.percentile(e, 99)), float(e.max())
        row.sigma = float(np.mean([r.detection.sigma or math.nan for r in valid]))
        row.rms_axis = float(np.sqrt(np.mean(e**2) / 2.0))
    return row


def _fmt(x: float, w: int = 6, p: int = 3) -> str:
    return f"{x:{w}.{p}f}" if math.isfinite(x) else " " * (w - 1) + "-"


def print_table(title: str, results: list[Result], effect_names: list[str]) -> None:
    """One block per effect, one line per hidden fraction."""
    print(f"\n{title}")
    print(f"{'effect':17s} {'hidden':>6s} {'n':>5s} {'flag':>6s} {'wrong':>5s} {'median':>6s} {'p99':>6s} {'max':>6s} {'sigma':>6s} {'rms/ax':>6s}  refused as")
    for name in effect_names:
        for f in FRACTIONS:
            sel = [r for r in results if r.effect == name and r.nominal == f]
            if not sel:
                continue
            row = summarise(sel)
            kinds = ", ".join(f"{k} {v}" for k, v in sorted(row.kinds.items()))
            print(f"{name:17s} {f:6.0%} {row.n:5d} {row.flagged:6.1%} {row.wrong:5d} {_fmt(row.median)} {_fmt(row.p99)} {_fmt(row.worst)} "
                  f"{_fmt(row.sigma)} {_fmt(row.rms_axis)}  {kinds}")


def print_fit(cfg: VisionConfig, results: list[Result], effect_names: list[str]) -> None:
    """Fit the marker's uncertainty model (vision.calibrate) to the valid estimates up to
    ESTIMATED hidden and print the constants and the honesty per effect, before and after."""
    use = [r for r in results if r.detection.valid and r.error <= WRONG_PX and r.nominal <= ESTIMATED
           and r.detection.metrics.get("sphere") is not None and r.detection.metrics["sphere"].terms is not None]
    terms = [r.detection.metrics["sphere"].terms for r in use]
    errors = np.array([r.error for r in use])
    fitted = fit_sigma_model(terms, errors, cfg.sphere)
    print(f"\nuncertainty model fitted to {len(use)} valid estimates (up to {ESTIMATED:.0%} hidden): negative log-likelihood "
          f"{negative_log_likelihood(cfg.sphere, terms, errors):.1f} -> {negative_log_likelihood(fitted, terms, errors):.1f}")
    print("  " + ", ".join(f"{n} = {getattr(fitted, n):.4g} (was {getattr(cfg.sphere, n):.4g})" for n in FITTED))
    print(f"{'effect':17s} {'n':>5s} {'rms/ax':>6s} {'sigma':>6s} {'ratio':>6s} {'fitted':>6s} {'ratio':>6s}")
    for name in effect_names + ["all"]:
        sel = [i for i, r in enumerate(use) if name in ("all", r.effect)]
        if not sel:
            continue
        t, e = [terms[i] for i in sel], errors[sel]
        (s0, rms), (s1, _) = honesty(cfg.sphere, t, e), honesty(fitted, t, e)
        print(f"{name:17s} {len(sel):5d} {_fmt(rms)} {_fmt(s0)} {_fmt(rms / s0, 6, 2)} {_fmt(s1)} {_fmt(rms / s1, 6, 2)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=60, help="arm poses rendered (two cameras each)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="a small set (about a fifth)")
    ap.add_argument("--no-lab", action="store_true", help="skip the views under the realistic scene's lamp")
    ap.add_argument("--fit", action="store_true", help="fit the marker's uncertainty model to the valid estimates")
    ap.add_argument("--vision", metavar="FILE", help="detect with this vision configuration (e.g. one that rvm2 vision "
                    "learn --twin wrote) instead of the built-in colours")
    args = ap.parse_args(argv)
    poses = max(4, args.poses // 5) if args.quick else args.poses
    cfg = VisionConfig() if args.vision is None else load_config(args.vision)
    print(f"vision: {'the built-in colours' if args.vision is None else args.vision}")
    t0 = time.perf_counter()
    views = render_views(poses, args.seed)
    t_render = time.perf_counter() - t0
    names = list(EFFECTS)
    whole = [v for v in views if v.hidden == 0.0]
    hidden = [v for v in views if v.hidden >= NATURAL_MIN]
    print(f"{len(views)} views from {poses} poses rendered in {t_render:.1f} s: {len(whole)} with the marker whole, "
          f"{len(hidden)} with the arm hiding >= {NATURAL_MIN:.0%} of it")
    print("errors in px against the twin's image-of-sphere centre; 'flag': refused (invalid, with a reason); "
          "sigma: mean reported 1-sigma per coordinate; rms/ax: the real rms error per coordinate")
    t1 = time.perf_counter()
    res = painted(views, names, cfg, args.seed)
    print_table(f"painted occluders (edge, corner, bar; tracker primed on the whole view): {len(res)} cases", res, names)
    for label, sel in (("no effect", [r for r in res if r.effect == "none"]), ("all effects", res)):
        row = summarise([r for r in sel if r.nominal <= ESTIMATED])
        print(f"\n{label}, up to {ESTIMATED:.0%} hidden: {row.n} cases, flagged {row.flagged:.1%}, wrong blob {row.wrong}, "
              f"median {row.median:.3f} px, 99% {row.p99:.3f} px, max {row.worst:.3f} px")
    beh = behind(views, BEHIND_EFFECTS, cfg, args.seed)
    print(f"\nbehind: a disc of the realistic scene's green look-alike behind a whole marker, touching it (gap 0) or "
          f"reaching behind it (gap < 0), tracker primed without it: {len(beh)} cases")
    print_behind(beh, BEHIND_EFFECTS)
    nat = natural(hidden, names, cfg, args.seed)
    print_table(f"natural occlusion by the arm (fresh tracker, no radius prior): {len(nat)} cases, binned to the nearest 10 %", nat, names)
    lab_res: list[Result] = []
    if not args.no_lab:
        lab_views = render_views(poses, args.seed + 1, lab_scene())
        lab_names = [f"lamp, {n}" for n in LAB_LIT_EFFECTS]
        lab_res = [dataclasses.replace(r, effect=f"lamp, {r.effect}")
                   for r in painted(lab_views, LAB_LIT_EFFECTS, cfg, args.seed) + natural(
                       [v for v in lab_views if v.hidden >= NATURAL_MIN], LAB_LIT_EFFECTS, cfg, args.seed)]
        print_table(f"under the realistic scene's lamp ({LAB_SCENE}: light, shadows, bench; its camera effects as "
                    f"'lab'): {len(lab_views)} views, painted and natural cases", lab_res, lab_names)
    if args.fit:
        print_fit(cfg, res + nat + lab_res, names + ([f"lamp, {n}" for n in LAB_LIT_EFFECTS] if lab_res else []))
    obj = objects(views, names, cfg, args.seed)
    print("\nthe object, whole (arm folded away), against its segmentation centroid")
    print(f"{'effect':13s} {'n':>5s} {'flag':>6s} {'wrong':>5s} {'median':>6s} {'p99':>6s} {'max':>6s} {'sigma':>6s} {'rms/ax':>6s}")
    for name in names:
        row = summarise([r for r in obj if r.effect == name])
        print(f"{name:13s} {row.n:5d} {row.flagged:6.1%} {row.wrong:5d} {_fmt(row.median)} {_fmt(row.p99)} {_fmt(row.worst)} {_fmt(row.sigma)} "
              f"{_fmt(row.rms_axis)}")
    print(f"\ndetection and effects took {time.perf_counter() - t1:.1f} s; total {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
