"""A sphere target (the gripper's marker) measured from the visible part of its outline.

Why about 580 lines in one file: one estimator in three stages that hand each other
their private state (the outline's pixels, the rays, the fit's covariance); in modules
of their own its helpers would become public names used by nothing else.

A sphere images as a near-circle, and an occluder (a finger, the arm) only ever takes
pixels away from it: the part of the blob's outline that is the sphere's silhouette
still lies on the circle, the part that is the occluder's edge lies inside it. So:

1. **Pixel level.** A circle through the blob's outline pixels, robust to the
   occluder's edge: if the algebraic (Kasa) fit through all of them leaves none off by
   more than a pixel the marker is whole; otherwise circles through seeded triples of
   outline pixels are scored by the pixels they pass through, minus a penalty for
   pixels outside them (there are none outside the true circle), and the best one is
   refined on its inliers, with the tracker's radius as a prior when it has one.
2. **Sub-pixel.** From that centre, ``rays`` rays sample the target's colour signal
   (:meth:`~vision.config.ChromaRange.signal`, linear in an edge pixel's coverage) and
   find where it falls to half its value just inside: the silhouette, to a tenth of a
   pixel. A circle fit to those distances (linear least squares in the centre's offset
   and the radius, the radius prior as one more equation) keeps the rays within
   ``inlier_tolerance`` of the circle and drops the others, those that ended early at an
   occluder's edge; unless the marker is whole, once more from the refined centre.
3. **Uncertainty.** ``sigma`` (px, 1 sigma per image coordinate) is
   ``sqrt(floor^2 + (gain * fit)^2 + (slope * hidden)^2 + blur^2)``: ``fit`` is
   the centre's standard error from the fit's covariance (its residuals and the arc's
   geometry: a shorter arc pins the centre less), ``floor`` the error of whole markers
   that the fit cannot see (rasterisation), ``slope * hidden`` the bias of fitting a
   circle to part of a slightly elliptic, shaded outline, and ``blur`` grows with the
   edges' width beyond a sharp edge's times the outline's residual (JPEG's halved,
   blocky colour resolution, defocus: the colours of neighbours then shift the
   outline, more so on a short arc). The constants are in
   :class:`~vision.config.SphereFitConfig`, calibrated on the twin's renders
   (``tools/bench_occlusion``: the mean sigma against the real error).
4. **Refusal.** An estimate is refused, with a reason, when too little arc is left
   (``min_arc``), the outline is not round (``max_rms``), blob pixels lie outside the
   circle (``max_outside``: not the marker alone), the radius disagrees with the
   tracker's (``radius_tolerance``; for a partly hidden marker the tighter
   ``partial_radius_tolerance``: an arc fitted with the wrong radius has its centre
   off too; it is refitted with the tracker's radius held first, and only if that
   fits the rays far worse is the arc's own circle taken, the disagreement in its
   sigma), more than ``max_hidden`` is hidden, or sigma
   exceeds ``max_sigma``.

Imports ``config`` of this package only.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from .config import ChromaRange, SphereFitConfig

log = logging.getLogger(__name__)

#: Seeded triples (as fractions of the outline's length) for the robust pixel-level fit:
#: deterministic, so the same image always gives the same estimate.
RANSAC_TRIPLES = np.sort(np.random.default_rng(20240611).random((96, 3)), axis=1)
#: Pixel level: an outline pixel within this distance (px) of a circle passes through it.
#: Outline pixels are pixel centres: up to ~0.7 px off the true circle.
PIXEL_TOLERANCE = 0.8
#: Pixel level: a candidate circle loses this many inliers per outline pixel outside it.
OUTSIDE_PENALTY = 3.0
#: Pixel level: the Kasa fit through all outline pixels is taken as it is (a whole
#: marker) if none is further than this (px) from it: the staircase of a rasterised
#: circle's outline pixels strays up to ~1.1 px.
WHOLE_TOLERANCE = 1.25
#: The pixel-centre outline lies about half a pixel inside the half-coverage silhouette.
PIXEL_TO_EDGE = 0.5
#: Rays' interior reference: the colour signal's maximum between these distances (px)
#: inside the expected silhouette; the silhouette is where the signal falls to half it.
INNER_FROM, INNER_TO = 2.5, 1.5
#: A ray whose interior signal is below this multiple of the brightness floor saw no
#: marker inside (occluded there).
INNER_MIN_FLOORS = 2.0
#: A whole marker: at least this fraction of the rays from its centroid end on one
#: circle, whose centre is within WHOLE_SHIFT (px) of the centroid.
WHOLE_ARC = 0.97
WHOLE_SHIFT = 0.35
#: The hidden fraction is at least the fraction of rays off the outline less this:
#: whole markers lose ~2 % of their rays to noise, and a straight occluder hides a
#: slightly smaller fraction of the area than of the outline.
ARC_SLACK = 0.05
#: A circle whose radius is further than this (relative) from the prior is not tried.
PRIOR_SEARCH = 0.3
#: The first selection of rays allows this much more (px) than ``inlier_tolerance``: the
#: rays' origin is only the pixel-level centre.
RAY_START_SLACK = 0.5
#: Inlier re-selection rounds of the sub-pixel fit.
INLIER_ROUNDS = 5
#: Residuals smaller than this (px) say nothing about the fit's noise (quantisation of
#: the crossing interpolation): the covariance uses at least this residual scale.
MIN_RESIDUAL = 0.1
#: A normal distribution's sigma per median absolute deviation.
MAD_TO_SIGMA = 1.4826
#: Fewest rays (and pixel-level points) a circle is fitted to.
MIN_POINTS = 6
#: A held-radius refit that keeps less than this fraction of the free fit's arc, or
#: leaves its rays more than HELD_RMS times the free fit's residual, says the tracker's
#: radius is out of date (the marker changed depth), not the arc's circle wrong: on the
#: twin's lab renders the right radius leaves the residual at a median 1.0x the free
#: fit's (1.5x in 9 of 10 cases, its arc at 0.8x or more), one 8 % off 1.5x, 15 % off 3x.
HELD_ARC = 0.7
HELD_RMS = 1.5
#: The held radius's relative sigma in a fixed-radius refit: the prior outweighs the rays.
FIXED_RADIUS_SIGMA = 1e-3
#: An outline pixel whose centre lies this far (px) outside the fitted silhouette counts
#: as outside it (a pixel centre a whole pixel beyond the half-coverage edge cannot be
#: the marker's), plus the edges' width beyond a sharp edge's (blur spreads the mask).
OUTSIDE_MARGIN = 1.0


@dataclass(frozen=True)
class SphereEstimate:
    """A sphere's image from its visible outline; ``problem`` set when refused."""

    centre: tuple[float, float]
    radius: float
    #: 1-sigma uncertainty of the centre, px per image coordinate.
    sigma: float
    #: Estimated hidden fraction (0 = whole): of the sphere's image area against the
    #: fitted circle, or of its outline (rays off it), whichever is larger.
    hidden: float
    #: Fraction of the rays that ended on the fitted outline.
    arc: float
    #: rms distance (px) of those rays' silhouette points from the circle.
    rms: float
    #: Fraction of the blob's outline pixels outside the circle.
    outside: float
    #: (kind, reason) when the estimate cannot be trusted; None when it can.
    problem: tuple[str, str] | None = None
    #: Mean width (px) of the silhouette's 25-75 % rise: ~0.8 px for sharp renders.
    edge_width: float | None = None
    #: The centre's standard error from the fit alone (px per coordinate).
    fit_sigma: float = math.nan
    #: True when the radius was held at the tracker's (the arc's own circle disagreed).
    held_radius: bool = False
    #: What ``sigma`` is made of (None for a refused estimate without a fit).
    terms: SigmaTerms | None = None
    #: The shading's first harmonic (toward the lit side; :func:`_ray_fit`).
    shading: tuple[float, float] = (0.0, 0.0)

    @property
    def ok(self) -> bool:
        return self.problem is None


def estimate_sphere(
    bgr: np.ndarray,
    mask: np.ndarray,
    origin: tuple[int, int],
    colour: ChromaRange,
    cfg: SphereFitConfig,
    *,
    centroid: tuple[float, float] | None = None,
    prior_radius: float | None = None,
    fill: float = 1.0,
) -> SphereEstimate | None:
    """The sphere whose visible pixels are ``mask`` (uint8, nonzero inside; its pixel
    (0, 0) is image pixel ``origin``) in the BGR image ``bgr``. ``centroid``: the blob's
    centroid (image coordinates), if known: a whole marker is then measured by one pass
    of rays from it. ``prior_radius``: the silhouette radius (px) the tracker learned
    from whole views; ``fill``: their pixel count / (pi radius^2) (the hidden fraction
    is relative to it). None when the blob has too few outline pixels for a circle."""
    area = int(cv2.countNonZero(mask))
    if area < MIN_POINTS:
        return None
    prior = (prior_radius, cfg.radius_prior * prior_radius) if prior_radius is not None else None
    cos, sin = _directions(cfg.rays)
    rays = _Rays(bgr, colour, cfg, cos, sin, prior)
    if centroid is not None:
        # A whole marker: every ray from its centroid ends on one circle.
        fit = rays.fit(centroid, math.sqrt(area / math.pi))
        if fit is not None and fit[3] >= WHOLE_ARC * cfg.rays and math.hypot(fit[0], fit[1]) <= WHOLE_SHIFT:
            return _estimate(cfg, fit, centroid, area * fill_scale(fill), 0.0, prior_radius, rays)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64) + origin
    if len(pts) < MIN_POINTS:
        return None
    first = _pixel_circle(pts, prior_radius - PIXEL_TO_EDGE if prior_radius is not None else None)
    if first is None:
        return None
    (cx, cy), r, whole = first
    r += PIXEL_TO_EDGE
    fit = None
    # Rays from the pixel-level centre, then (unless the marker is whole, where that
    # centre is already within a few tenths of a pixel) once more from the refined one.
    for _ in range(1 if whole else 2):
        got = rays.fit((cx, cy), r)
        if got is None:
            break
        fit = got
        cx, cy, r = cx + got[0], cy + got[1], got[2]
    if fit is None:
        return SphereEstimate((cx, cy), r, math.inf, 1.0, 0.0, math.inf, 0.0,
                              ("occluded", "partly hidden: too little of the outline left to measure"))
    d = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy)
    # Blurred or compressed edges spread the colour mask beyond the silhouette by about
    # their extra width: the margin grows with it.
    blur = max(rays.width - cfg.sharp_edge, 0.0) if math.isfinite(rays.width) else 0.0
    outside = float(np.count_nonzero(d > r + OUTSIDE_MARGIN + blur)) / len(pts)
    origin = (cx - fit[0], cy - fit[1])
    est = _estimate(cfg, fit, origin, area * fill_scale(fill), outside, prior_radius, rays)
    if prior_radius is not None and est.arc < WHOLE_ARC and cfg.partial_radius_tolerance < abs(r / prior_radius - 1.0) <= cfg.radius_tolerance:
        held = _fixed_radius(cfg, rays, est, prior_radius, area * fill_scale(fill), outside)
        if held is not None and held.arc >= HELD_ARC * est.arc and held.rms <= HELD_RMS * max(est.rms, MIN_RESIDUAL):
            return held
        # The tracker's radius fits the rays far worse than their own circle: the marker
        # changed depth since its last whole view (a test motion toward a camera). Its own
        # circle, with the disagreement as the shift term of sigma.
        return _estimate(cfg, fit, origin, area * fill_scale(fill), outside, None, rays, shift=abs(r - prior_radius))
    return est


def _fixed_radius(cfg: SphereFitConfig, rays: _Rays, free: SphereEstimate, radius: float, area: float, outside: float
                  ) -> SphereEstimate | None:
    """A partly hidden marker whose visible arc's own circle disagrees with the tracker's
    radius: the arc's circle is poorly pinned (a short or blurred arc trades radius for
    centre), so the centre is fitted again with the radius held at the tracker's, and
    the shift between the two centres enters the uncertainty (``sigma_radius``). None
    if the held-radius fit finds too few rays."""
    c = free.centre
    fit = None
    for _ in range(2):
        got = rays.fit(c, radius, (radius, FIXED_RADIUS_SIGMA * radius))
        if got is None:
            break
        fit = got
        c = (c[0] + got[0], c[1] + got[1])
    if fit is None:
        return None
    shift = math.dist(c, free.centre)
    est = _estimate(cfg, fit, (c[0] - fit[0], c[1] - fit[1]), area, outside, radius, rays, shift=shift)
    return dataclasses.replace(est, held_radius=True)


class _Rays:
    """Ray casting and fitting around one blob of one image (the colour signal of the
    region the rays reach is computed once per region)."""

    def __init__(self, bgr: np.ndarray, colour: ChromaRange, cfg: SphereFitConfig, cos: np.ndarray, sin: np.ndarray,
                 prior: tuple[float, float] | None) -> None:
        self.bgr, self.colour, self.cfg, self.cos, self.sin, self.prior = bgr, colour, cfg, cos, sin, prior
        self.inner_min = INNER_MIN_FLOORS * colour.brightness_floor
        self._region: tuple[int, int, int, int] | None = None
        self._signal: np.ndarray | None = None
        #: The last pass's mean edge width (px) and shading (:func:`_ray_fit`).
        self.width = math.nan
        self.shading = (0.0, 0.0)

    def _signal_around(self, c: tuple[float, float], r: float) -> tuple[np.ndarray, int, int] | None:
        H, W = self.bgr.shape[:2]
        reach = r + self.cfg.ray_span + 2.0
        want = (max(int(math.floor(c[0] - reach)), 0), max(int(math.floor(c[1] - reach)), 0),
                min(int(math.ceil(c[0] + reach)) + 1, W), min(int(math.ceil(c[1] + reach)) + 1, H))
        have = self._region
        if have is None or not (have[0] <= want[0] and have[1] <= want[1] and have[2] >= want[2] and have[3] >= want[3]):
            if want[2] - want[0] < 3 or want[3] - want[1] < 3:
                return None
            self._region = want
            self._signal = self.colour.signal(self.bgr[want[1]:want[3], want[0]:want[2]])
        assert self._region is not None and self._signal is not None
        return self._signal, self._region[0], self._region[1]

    def fit(self, c: tuple[float, float], r: float, prior: tuple[float, float] | None = None
            ) -> tuple[float, float, float, int, float, float] | None:
        """Rays from ``c`` around radius ``r``, and the circle fitted to their ends
        (``prior``: the radius prior (value, sigma) instead of the tracker's)."""
        got = self._signal_around(c, r)
        if got is None:
            return None
        signal, x0, y0 = got
        rho, self.width, inner = _ray_edges(signal, (c[0] - x0, c[1] - y0), r, self.cos, self.sin, self.cfg, self.inner_min)
        got = _ray_fit(rho, self.cos, self.sin, r, prior or self.prior, self.cfg.inlier_tolerance, self.cfg.inlier_noise,
                       self.cfg.inlier_cap, inner)
        if got is None:
            return None
        self.shading = got[6]
        return got[:6]


def fill_scale(fill: float) -> float:
    """The factor turning a blob's pixel count into the area a whole marker's would have
    at the fitted radius (1 / the fill learned from whole views; 1 without one)."""
    return 1.0 / fill if fill > 0 else 1.0


def _estimate(cfg: SphereFitConfig, fit: tuple[float, float, float, int, float, float], origin: tuple[float, float],
              area: float, outside: float, prior_radius: float | None, rays: _Rays, *, shift: float = 0.0) -> SphereEstimate:
    """The estimate from a ray fit made from ``origin``, judged; ``shift``: how far a
    held-radius refit moved the centre (px)."""
    dx, dy, r, n_in, rms, fit_sigma = fit
    cx, cy = origin[0] + dx, origin[1] + dy
    if math.isfinite(rays.width):
        # A blurred outline of an unevenly lit marker reads shifted toward the light.
        k = cfg.shade_correction * max(rays.width - cfg.sharp_edge, 0.0)
        cx, cy = cx - k * rays.shading[0], cy - k * rays.shading[1]
    arc = n_in / cfg.rays
    # Hidden: by area against the fitted circle, or by the rays that missed the outline,
    # whichever says more (compression can fill a blob's area out; it cannot add arc).
    hidden = float(min(max(1.0 - area / (math.pi * r * r), 1.0 - arc - ARC_SLACK, 0.0), 1.0))
    width = rays.width if math.isfinite(rays.width) else cfg.sharp_edge
    terms = SigmaTerms(float(fit_sigma), hidden, float(rms), float(width), math.hypot(*rays.shading), float(shift))
    sigma = float(model_sigma(cfg, terms))
    problem = _judge(cfg, arc, rms, outside, r, prior_radius, hidden, sigma)
    return SphereEstimate((float(cx), float(cy)), float(r), float(sigma), hidden, float(arc), float(rms), outside, problem,
                          width, float(fit_sigma), terms=terms, shading=rays.shading)


@dataclass(frozen=True)
class SigmaTerms:
    """What a sphere estimate's uncertainty is made of (see :func:`model_sigma`)."""

    #: The centre's standard error from the ray fit alone (px per coordinate).
    fit: float
    #: The estimated hidden fraction.
    hidden: float
    #: The outline residual (px rms).
    rms: float
    #: The edges' mean 25-75 % width (px).
    width: float
    #: How unevenly the marker is lit (the magnitude of :func:`_ray_fit`'s shading).
    shading: float
    #: How far a held-radius refit moved the centre (px; 0 if none).
    shift: float


def model_sigma(cfg: SphereFitConfig, t: SigmaTerms) -> float | np.ndarray:
    """The 1-sigma uncertainty (px per coordinate) of an estimate with terms ``t``:
    sqrt(floor^2 + (gain fit)^2 + (slope hidden)^2 + (blur rms max(width - sharp, 0)
    (1 + blur_hidden hidden))^2 + (shade shading width)^2 + (radius shift)^2). The
    constants are :class:`~vision.config.SphereFitConfig`'s, fitted by maximum likelihood
    on the twin's renders (``python -m tools.bench_occlusion --fit``)."""
    arrays = isinstance(t.width, np.ndarray)  # vision.calibrate passes arrays; math is faster on floats
    blur = np.maximum(t.width - cfg.sharp_edge, 0.0) if arrays else max(t.width - cfg.sharp_edge, 0.0)
    var = (cfg.sigma_floor**2 + (cfg.sigma_gain * t.fit) ** 2 + (cfg.sigma_hidden * t.hidden) ** 2
           + (cfg.sigma_blur * t.rms * blur * (1.0 + cfg.blur_hidden * t.hidden)) ** 2
           + (cfg.sigma_shade * t.shading * t.width) ** 2 + (cfg.sigma_radius * t.shift) ** 2)
    return np.sqrt(var) if arrays else math.sqrt(var)


@functools.lru_cache(maxsize=8)
def _directions(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (cos, sin) of ``n`` rays evenly around the circle."""
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    return np.cos(a), np.sin(a)


@functools.lru_cache(maxsize=8)
def _direction_terms(n: int) -> np.ndarray:
    """Per ray, the products of its direction that the circle fit's normal equations
    sum: cos^2, cos sin, cos, sin^2, sin, 1 (6, n)."""
    c, s = _directions(n)
    return np.stack([c * c, c * s, c, s * s, s, np.ones_like(c)])


def _judge(cfg: SphereFitConfig, arc: float, rms: float, outside: float, r: float, prior_radius: float | None,
           hidden: float, sigma: float) -> tuple[str, str] | None:
    """The first reason not to trust an estimate, or None."""
    if arc < cfg.min_arc:
        return ("occluded", f"partly hidden: only {arc:.0%} of the outline visible (< {cfg.min_arc:.0%})")
    if rms > cfg.max_rms:
        return ("shape", f"not round: outline residual {rms:.2f} px rms > {cfg.max_rms:g} px")
    if outside > cfg.max_outside:
        return ("shape", f"not the marker alone: {outside:.0%} of the blob lies outside its circle")
    if prior_radius is not None and abs(r / prior_radius - 1.0) > cfg.radius_tolerance:
        return ("size-radius", f"radius {r:.1f} px, expected {prior_radius:.1f} px (+-{cfg.radius_tolerance:.0%})")
    if prior_radius is not None and arc < WHOLE_ARC and abs(r / prior_radius - 1.0) > cfg.partial_radius_tolerance:
        return ("occluded", f"partly hidden: the visible arc's circle (radius {r:.1f} px) disagrees with the marker's "
                            f"{prior_radius:.1f} px by more than {cfg.partial_radius_tolerance:.0%}: too little outline to trust")
    if hidden > cfg.max_hidden:
        return ("occluded", f"partly hidden: ~{hidden:.0%} of the marker hidden (> {cfg.max_hidden:.0%})")
    if sigma > cfg.max_sigma:
        return ("occluded", f"partly hidden: estimate too uncertain (sigma {sigma:.2f} px > {cfg.max_sigma:g} px)")
    return None


def _pixel_circle(pts: np.ndarray, prior: float | None) -> tuple[tuple[float, float], float, bool] | None:
    """A circle through the outline pixels that are the silhouette (pixel level), and
    whether they all are (a whole marker)."""
    kasa = _kasa(pts)
    if kasa is not None:
        (cx, cy), r = kasa
        d = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r
        if float(np.abs(d).max()) <= WHOLE_TOLERANCE and (prior is None or abs(r / prior - 1.0) <= PRIOR_SEARCH):
            return (cx, cy), r, True
    best = _ransac(pts, prior)
    if best is None:
        return (kasa[0], kasa[1], False) if kasa is not None else None
    (cx, cy), r = best
    sel = None
    for _ in range(3):
        d = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r
        new = np.abs(d) <= PIXEL_TOLERANCE
        if sel is not None and np.array_equal(new, sel):
            break
        sel = new
        if int(sel.sum()) < MIN_POINTS:
            break
        got = _kasa(pts[sel])
        if got is None:
            break
        (cx, cy), r = got
    return (cx, cy), r, False


def _kasa(pts: np.ndarray) -> tuple[tuple[float, float], float] | None:
    """Algebraic least-squares circle through ``pts`` (N, 2) (centred for conditioning)."""
    mx, my = float(pts[:, 0].mean()), float(pts[:, 1].mean())
    u, v = pts[:, 0] - mx, pts[:, 1] - my
    z = u * u + v * v
    a = np.array([[u @ u, u @ v, u.sum()], [u @ v, v @ v, v.sum()], [u.sum(), v.sum(), float(len(u))]])
    sol = _solve3(a, np.array([u @ z, v @ z, z.sum()]))
    if sol is None:
        return None
    cx, cy = sol[0] / 2.0, sol[1] / 2.0
    r2 = sol[2] + cx * cx + cy * cy
    if not (r2 > 0 and math.isfinite(r2)):
        return None
    return (cx + mx, cy + my), math.sqrt(r2)


def _solve3(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float] | None:
    """The solution of a symmetric 3x3 system by Cramer's rule (no LAPACK call: ~20x
    cheaper for one tiny system); None if singular."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a.tolist()
    b0, b1, b2 = b.tolist()
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not abs(det) > 1e-12 * max(abs(a00 * a11 * a22), 1e-300):
        return None
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return ((c00 * b0 + c01 * b1 + c02 * b2) / det, (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det)


def _inverse_diagonal3(a: np.ndarray) -> tuple[float, float]:
    """The first two diagonal elements of the inverse of a symmetric 3x3 matrix."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a.tolist()
    c00 = a11 * a22 - a12 * a12
    c11 = a00 * a22 - a02 * a02
    det = a00 * c00 + a01 * (a02 * a12 - a01 * a22) + a02 * (a01 * a12 - a02 * a11)
    return (c00 / det, c11 / det) if det > 0 else (math.inf, math.inf)


def _ransac(pts: np.ndarray, prior: float | None) -> tuple[tuple[float, float], float] | None:
    """The circle through three outline pixels that most others agree with and none lie
    outside of (seeded triples: deterministic)."""
    n = len(pts)
    idx = np.minimum((RANSAC_TRIPLES * n).astype(np.intp), n - 1)
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    ax, ay, bx, by, qx, qy = a[:, 0], a[:, 1], b[:, 0], b[:, 1], c[:, 0], c[:, 1]
    d = 2.0 * (ax * (by - qy) + bx * (qy - ay) + qx * (ay - by))
    good = np.abs(d) > 1e-6
    d = np.where(good, d, 1.0)
    sa, sb, sc = ax * ax + ay * ay, bx * bx + by * by, qx * qx + qy * qy
    cx = (sa * (by - qy) + sb * (qy - ay) + sc * (ay - by)) / d
    cy = (sa * (qx - bx) + sb * (ax - qx) + sc * (bx - ax)) / d
    r = np.hypot(ax - cx, ay - cy)
    dist = np.hypot(pts[None, :, 0] - cx[:, None], pts[None, :, 1] - cy[:, None]) - r[:, None]
    score = (np.abs(dist) <= PIXEL_TOLERANCE).sum(axis=1) - OUTSIDE_PENALTY * (dist > PIXEL_TOLERANCE).sum(axis=1)
    if prior is not None:
        good &= np.abs(r / prior - 1.0) <= PRIOR_SEARCH
    if not good.any():
        return None
    score = np.where(good, score, -np.inf)
    k = int(np.argmax(score))
    return (float(cx[k]), float(cy[k])), float(r[k])


@functools.lru_cache(maxsize=8)
def _ray_grid(n: int, span: float, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, slice, slice]:
    """For ``n`` rays sampled from -span to +span around a radius: the offsets along the
    rays (steps), their x and y components (n, samples), the interior and the exterior
    samples."""
    steps = np.arange(-span, span + 1e-9, step)
    cos, sin = _directions(n)
    inner = np.nonzero((steps >= -INNER_FROM - 1e-9) & (steps <= -INNER_TO + 1e-9))[0]
    outer = np.nonzero((steps >= INNER_TO - 1e-9) & (steps <= INNER_FROM + 1e-9))[0]
    return steps, (cos[:, None] * steps[None, :]).astype(np.float32), (sin[:, None] * steps[None, :]).astype(np.float32), \
        slice(int(inner[0]), int(inner[-1]) + 1), slice(int(outer[0]), int(outer[-1]) + 1)


def _ray_edges(signal: np.ndarray, centre: tuple[float, float], r: float, cos: np.ndarray, sin: np.ndarray,
               cfg: SphereFitConfig, inner_min: float) -> tuple[np.ndarray, float]:
    """Per ray, the distance (px) from ``centre`` (local coordinates) at which the colour
    signal crosses the midpoint between its level just inside the expected radius ``r``
    and just outside it (outside: grey gives 0; a neighbour of the opposite colour, such
    as the object behind the marker, gives less, and the midpoint follows it); NaN where
    the ray finds none (occluded inside, or no crossing within the search span). Also
    the width (px) of the edges' 25-75 % rise: wider for a blurred or compressed
    image, whose edges the colour of neighbours shifts more (the mean over the rays, from
    the slope at each crossing)."""
    steps, dx, dy, inner_sel, outer_sel = _ray_grid(cfg.rays, cfg.ray_span, cfg.ray_step)
    xs = dx + (centre[0] + cos * r).astype(np.float32)[:, None]
    ys = dy + (centre[1] + sin * r).astype(np.float32)[:, None]
    prof = cv2.remap(signal, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    inner = prof[:, inner_sel].max(axis=1)
    outer = np.minimum(prof[:, outer_sel].min(axis=1), 0.0)
    half = 0.5 * (inner + outer)
    above = prof >= half[:, None]
    falls = above[:, :-1] > above[:, 1:]  # inside, then outside
    last = falls.shape[1] - 1 - np.argmax(falls[:, ::-1], axis=1)  # the outermost fall
    rows = np.arange(len(prof))
    p0, p1 = prof[rows, last], prof[rows, last + 1]
    drop = np.maximum(p0 - p1, 1e-6)
    out = r + steps[last] + np.minimum((p0 - half) / drop, 1.0) * cfg.ray_step
    good = falls[rows, last] & (inner - outer >= inner_min)
    out[~good] = np.nan
    # The 25-75 % rise of a ramp with the slope found at the crossing.
    width = float(np.mean(((inner - outer) / drop)[good])) * 0.5 * cfg.ray_step if good.any() else math.nan
    return out, width, inner


def _ray_fit(rho: np.ndarray, cos: np.ndarray, sin: np.ndarray, r: float, prior: tuple[float, float] | None, tol: float,
             noise: float, cap: float, inner: np.ndarray
             ) -> tuple[float, float, float, int, float, float, tuple[float, float]] | None:
    """Circle fit to the rays' silhouette distances ``rho`` (NaN: none) from the rays'
    common origin: ``rho_k = r + dx cos_k + dy sin_k`` to first order in the centre's
    offset (dx, dy), a linear least-squares problem (the second-order term, offset^2 /
    2r, is below 0.02 px for the pixel-level centre's error). Rays further than ``tol``
    (or ``noise`` times the robust scale of the residuals within ``tol``, if more, up
    to ``cap``) from the circle are
    dropped (inside: an occluder's edge) and the circle refitted
    until the selection holds. The radius prior (value, sigma) is one more equation,
    weighted against the residual scale MIN_RESIDUAL. Returns (dx, dy, r, inliers,
    rms, the centre's standard error per coordinate, the shading): the shading is how
    unevenly the marker is lit, and toward where, the first harmonic (b, c) of the inlier
    rays' interior levels ``inner`` relative to their mean a (a least-squares fit of
    a + b cos + c sin: a partial arc counts, an occluder's edge does not; at most 1 long)."""
    ok = np.isfinite(rho)
    if int(ok.sum()) < MIN_POINTS:
        return None
    c, s_, b = cos[ok], sin[ok], rho[ok]
    # Per ray: the products that the normal equations sum.
    terms = np.concatenate([_direction_terms(len(cos))[:, ok], np.stack([c * b, s_ * b, b])])
    w_prior = (MIN_RESIDUAL / prior[1]) ** 2 if prior is not None else 0.0
    sel = np.abs(b - r) <= tol + RAY_START_SLACK
    sol = (0.0, 0.0, r)
    ntn = np.eye(3)
    wide = None  # the tolerance widened by the outline's noise, set after the first solve
    for _ in range(INLIER_ROUNDS):
        n = int(sel.sum())
        if n < MIN_POINTS:
            return None
        cc, cs, c1, ss, s1, one, cb, sb, b1 = (terms @ sel).tolist()
        ntn = np.array([[cc, cs, c1], [cs, ss, s1], [c1, s1, one + w_prior]])
        got = _solve3(ntn, np.array([cb, sb, b1 + (w_prior * prior[0] if prior is not None else 0.0)]))
        if got is None:
            return None
        sol = got
        res_all = np.abs(b - (sol[0] * c + sol[1] * s_ + sol[2]))
        if wide is None:
            # The outline's own noise (a robust scale of the residuals within ``tol``)
            # widens the tolerance: blurred, compressed edges scatter further than sharp ones.
            core = res_all[sel & (res_all <= tol)]
            scale = MAD_TO_SIGMA * float(np.partition(core, core.size // 2)[core.size // 2]) if core.size else 0.0
            wide = min(max(tol, noise * scale), cap)
        new = res_all <= wide
        if np.array_equal(new, sel):
            break
        sel = new
    res = (b - (sol[0] * c + sol[1] * s_ + sol[2]))[sel]
    if len(res) < MIN_POINTS:
        return None
    rms = float(np.sqrt(np.mean(res * res)))
    vx, vy = _inverse_diagonal3(ntn)
    fit_sigma = max(rms, MIN_RESIDUAL) * math.sqrt(max((vx + vy) / 2.0, 0.0))
    v = np.where(sel, inner[ok], 0.0)
    light = _solve3(np.array([[one, c1, s1], [c1, cc, cs], [s1, cs, ss]]), np.array([v.sum(), c @ v, s_ @ v]))
    shading = (0.0, 0.0)
    if light is not None and light[0] > 0:
        k = min(1.0, light[0] / max(math.hypot(light[1], light[2]), 1e-12))  # at most 1 long
        shading = (k * light[1] / light[0], k * light[2] / light[0])
    return sol[0], sol[1], sol[2], len(res), rms, fit_sigma, shading
