"""The connected components of a target's colour mask as candidates: what each one
measures (area, shape, interior colour, edge width) and whether it could be the target
(:func:`judge`); a non-sphere's edge width (:func:`measure_edge_width`) and sub-pixel
centroid (:func:`chroma_centroid`).

Split from :mod:`vision.detect`, which decides between the candidates. Imports
``config`` and ``lookalike`` of this package.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .config import ChromaRange, TargetConfig
from .lookalike import TargetPrior, blob_chroma

Rect = tuple[int, int, int, int]  # x, y, width, height

#: A blob's edge slope is this percentile of the colour signal's gradient around its
#: outline: the edges against the background (the steepest), not those into a neighbour.
EDGE_QUANTILE = 75.0
_KERNEL3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class Candidate:
    """One connected component of the target's colour, with its shape measures."""

    area: int
    centroid: tuple[float, float]
    bbox: Rect
    aspect: float = 1.0
    extent: float = 1.0
    solidity: float = 1.0
    #: Retired measure (area / minimum enclosing circle); 1.0.
    fill: float = 1.0
    #: Long and short side of the minimum-area rectangle (px, pixel extents).
    length: float = 0.0
    width: float = 0.0
    #: (kind, text) for each problem found; empty means it fits.
    problems: tuple[tuple[str, str], ...] = ()
    rejected: bool = False
    #: Mean chromaticity (r, g) of the interior (:func:`vision.lookalike.blob_chroma`);
    #: None if not measured (rejected, or too few interior pixels).
    chroma: tuple[float, float] | None = None
    #: Component label in the searched region (internal).
    label: int = field(default=0, compare=False, repr=False)
    #: How the candidate came about, when not as one component of the mask.
    note: str = field(default="", compare=False)

    @property
    def fits(self) -> bool:
        return not self.problems and not self.rejected

    @property
    def per_length(self) -> float:
        """``area / length**2`` (0 when not measured): does not change with depth."""
        return self.area / self.length**2 if self.length > 0 else 0.0

    @property
    def per_width(self) -> float:
        """``area / width**2`` (0 when not measured)."""
        return self.area / self.width**2 if self.width > 0 else 0.0


def coloured(c: Candidate, t: TargetConfig, prior: TargetPrior | None) -> Candidate:
    """``c``, rejected if its interior's chromaticity is not the target's."""
    why = prior.colour_problem(c.chroma, t.name, prior.tracked_here(c)) if prior is not None and not c.rejected else ""
    return dataclasses.replace(c, problems=(("colour", why),), rejected=True) if why else c


def judge(
    labels: np.ndarray,
    stats: np.ndarray,
    cents: np.ndarray,
    i: int,
    origin: tuple[int, int],
    t: TargetConfig,
    expected: float | None,
    expected_shape: tuple[float, float] | None,
    image_size: tuple[int, int],
    window: Rect | None,
    bgr: np.ndarray,
) -> Candidate:
    """Measure and classify component ``i`` (coordinates of ``labels`` are local) of the
    image ``bgr``."""
    x, y, w, h, area = (int(v) for v in stats[i])
    cu, cv_ = float(cents[i][0]) + origin[0], float(cents[i][1]) + origin[1]
    gx, gy = x + origin[0], y + origin[1]
    bbox = (gx, gy, w, h)
    name = t.name
    # A blob cut by the search window's edge is the target leaving the window, however
    # little of it is inside: report the cut (the tracker searches the full frame), not a
    # misfit or a size.
    W, H = image_size
    if window is not None:
        wx, wy, ww, wh = window
        if (gx <= wx and wx > 0) or (gy <= wy and wy > 0) or (gx + w >= wx + ww and wx + ww < W) or (gy + h >= wy + wh and wy + wh < H):
            return Candidate(area, (cu, cv_), bbox, problems=(("window", f"at the edge of the search window {window}"),), label=i)
    if area < t.min_area:
        return Candidate(area, (cu, cv_), bbox, label=i, problems=(("size", f"area {area} px below the minimum {t.min_area} px"),), rejected=True)
    if area > t.max_area:
        return Candidate(area, (cu, cv_), bbox, label=i, problems=(("size", f"area {area} px above the maximum {t.max_area} px"),), rejected=True)

    comp = (labels[y : y + h, x : x + w] == i).astype(np.uint8)
    chroma = blob_chroma(bgr, comp, (gx, gy), t.colour_min_px)
    # A blob cut by the image border has an unreliable shape: report the cut, not a misfit.
    mgn = t.border_margin
    if gx < mgn or gy < mgn or gx + w > W - mgn or gy + h > H - mgn:
        return Candidate(area, (cu, cv_), bbox, problems=(("border", f"touching the image border at ({cu:.1f}, {cv_:.1f}): may be cut off"),), label=i,
                         chroma=chroma)
    problems: list[tuple[str, str]] = []

    m = cv2.moments(comp, binaryImage=True)
    mu20, mu02, mu11 = m["mu20"] / area, m["mu02"] / area, m["mu11"] / area
    common = math.sqrt(max(((mu20 - mu02) / 2.0) ** 2 + mu11**2, 0.0))
    l1, l2 = (mu20 + mu02) / 2.0 + common, (mu20 + mu02) / 2.0 - common
    # A single pixel has variance 1/12 in each direction: add it so tiny blobs stay sane.
    aspect = math.sqrt((l1 + 1 / 12) / (l2 + 1 / 12))
    extent = area / float(w * h)
    if aspect > t.max_aspect:
        return Candidate(area, (cu, cv_), bbox, aspect, extent, label=i, problems=(("shape", f"too elongated for the {name} (aspect {aspect:.2f} > {t.max_aspect})"),), rejected=True,
                         chroma=chroma)
    if extent < t.min_extent:
        return Candidate(area, (cu, cv_), bbox, aspect, extent, label=i, problems=(("shape", f"too sparse for the {name} (extent {extent:.2f} < {t.min_extent})"),), rejected=True,
                         chroma=chroma)

    contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    contour = max(contours, key=len)
    # Contour points are pixel centres: a blob's pixels reach half a pixel further out.
    (_, _), (rw, rh), _ = cv2.minAreaRect(contour)
    length, width = max(rw, rh) + 1.0, min(rw, rh) + 1.0
    if t.shape == "sphere":  # measured from its outline (vision.sphere), not judged here
        return Candidate(area, (cu, cv_), bbox, aspect, extent, 1.0, 1.0, length, width, (), label=i, chroma=chroma)
    hull = cv2.convexHull(contour)
    hull_img = np.zeros_like(comp)
    cv2.fillConvexPoly(hull_img, hull, 1)
    solidity = area / max(int(cv2.countNonZero(hull_img)), 1)
    fill = 1.0
    if solidity < t.min_solidity:
        problems.append(("occluded", f"partially occluded: a bite out of the outline (solidity {solidity:.2f} < {t.min_solidity})"))
    if expected_shape is not None:
        predicted = max(expected_shape[0] * length**2, expected_shape[1] * width**2)
        if area < t.shape_fraction * predicted:
            problems.append(("occluded-shape", f"partially occluded: area {area} px < {t.shape_fraction:g} x {predicted:.0f} px "
                                               f"expected for its size ({length:.0f} x {width:.0f} px)"))
    if expected is not None and expected > 0:
        if area < t.occlusion_fraction * expected:
            problems.append(("occluded-area", f"partially occluded: area {area} px < {t.occlusion_fraction:g} x expected {expected:.0f} px"))
        elif area > t.oversize_factor * expected:
            problems.append(("size-area", f"area {area} px > {t.oversize_factor:g} x expected {expected:.0f} px: not the {name} alone"))
    return Candidate(area, (cu, cv_), bbox, aspect, extent, solidity, fill, length, width, tuple(problems), label=i, chroma=chroma)


def measure_edge_width(bgr: np.ndarray, labels: np.ndarray, best: Candidate, origin: tuple[int, int], colour: ChromaRange) -> float:
    """The mean 25-75 % width (px) of a blob's edges in the colour signal: half the
    interior's mean level over the steepest gradients at the outline (their upper quartile, a
    ramp's slope where the edge is against the background). ~0.8 px on sharp renders;
    defocus and compression widen it, and with it how far shading and the background can
    move the mask's outline (so its centroid)."""
    gx, gy, w, h = best.bbox
    H, W = bgr.shape[:2]
    x0, y0, x1, y1 = max(gx - 2, 0), max(gy - 2, 0), min(gx + w + 2, W), min(gy + h + 2, H)
    sig = colour.signal(bgr[y0:y1, x0:x1])
    lab = np.zeros(sig.shape, np.uint8)
    lx0, ly0 = x0 - origin[0], y0 - origin[1]
    sx0, sy0 = max(lx0, 0), max(ly0, 0)
    sx1, sy1 = min(lx0 + lab.shape[1], labels.shape[1]), min(ly0 + lab.shape[0], labels.shape[0])
    lab[sy0 - ly0 : sy1 - ly0, sx0 - lx0 : sx1 - lx0] = labels[sy0:sy1, sx0:sx1] == best.label
    inner = cv2.erode(lab, _KERNEL3)
    ring = (cv2.dilate(lab, _KERNEL3) > 0) & (inner == 0)
    if not inner.any() or not ring.any():
        return math.nan
    level = float(cv2.mean(sig, inner)[0])
    grad = cv2.magnitude(cv2.Sobel(sig, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(sig, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
    g = grad[ring]
    k = min(int(EDGE_QUANTILE / 100.0 * g.size), g.size - 1)
    slope = float(np.partition(g, k)[k])
    return 0.5 * level / slope if slope > 0 and level > 0 else math.nan


def chroma_centroid(
    bgr: np.ndarray,
    labels: np.ndarray,
    best: Candidate,
    origin: tuple[int, int],
) -> tuple[float, float]:
    """Centroid weighted by chroma (max - min of B, G, R) over the blob grown by one pixel.

    Chroma is linear in the mixing ratio of an anti-aliased edge pixel against a grey
    background, so the weighted centroid recovers sub-pixel edges that a binary mask
    quantises. The background ring (near-zero chroma) barely contributes.
    """
    gx, gy, w, h = best.bbox
    H, W = bgr.shape[:2]
    x0, y0, x1, y1 = max(gx - 1, 0), max(gy - 1, 0), min(gx + w + 1, W), min(gy + h + 1, H)
    patch = bgr[y0:y1, x0:x1]
    chroma = (patch.max(axis=2).astype(np.float32) - patch.min(axis=2).astype(np.float32))
    # Membership: the component itself, grown by one pixel to catch the faint edge.
    i = best.label
    lx0, ly0 = x0 - origin[0], y0 - origin[1]
    lab = np.zeros((y1 - y0, x1 - x0), np.uint8)
    sx0, sy0 = max(lx0, 0), max(ly0, 0)
    sx1, sy1 = min(lx0 + lab.shape[1], labels.shape[1]), min(ly0 + lab.shape[0], labels.shape[0])
    lab[sy0 - ly0 : sy1 - ly0, sx0 - lx0 : sx1 - lx0] = labels[sy0:sy1, sx0:sx1] == i
    lab = cv2.dilate(lab, np.ones((3, 3), np.uint8))
    weights = chroma * lab
    m = cv2.moments(weights)
    if m["m00"] <= 0:
        return best.centroid
    return (m["m10"] / m["m00"] + x0, m["m01"] / m["m00"] + y0)
