"""What real cameras do to an image, as pure functions on BGR uint8 images.

Each function takes an image (H, W, 3) uint8 in BGR order and returns a new one of the
same shape and type; none changes its input, none needs PyBullet, and the random one
takes its generator, so a seeded run is repeatable. They are meant to be applied to the
twin's rendered frames (by tests, benchmarks, and the renderer itself), in the order a
camera applies them: light (:func:`white_balance`, :func:`exposure`, :func:`shadow`), optics (:func:`defocus`),
sensor (:func:`sensor_noise`), encoding (:func:`jpeg`). :func:`paint_polygon` and
:func:`paint_disc` add things to the scene (occluders, distractors).

* :func:`exposure` -- a brighter or darker light (or exposure time): every channel
  scaled by ``gain``, clipped at 255 as a sensor saturates.
* :func:`white_balance` -- a camera's colour cast: the red, green and blue channels
  scaled by their own gains (a per-channel exposure), clipped at 255 likewise.
* :func:`shadow` -- a shadow over a region: the pixels inside a polygon darkened by a
  factor (same chromaticity, less light), with a soft edge.
* :func:`sensor_noise` -- Gaussian read noise, independent per pixel and channel.
* :func:`defocus` -- a Gaussian blur of ``sigma_px`` (mild defocus: 1-1.5 px).
* :func:`jpeg` -- encode and decode as JPEG at ``quality`` (OpenCV's default 4:2:0
  chroma subsampling: colour edges smear over two pixels).
* :func:`paint_polygon`, :func:`paint_disc` -- a flat-coloured polygon or disc drawn over
  the image without anti-aliasing (as the twin's TinyRenderer draws).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

#: JPEG quality is 0..100 (OpenCV's IMWRITE_JPEG_QUALITY).
JPEG_QUALITY_RANGE = (0, 100)
#: Sub-pixel bits for polygon and disc vertices (cv2's ``shift``): 1/16 px.
DRAW_SHIFT = 4


def _check(img: np.ndarray) -> None:
    if not (isinstance(img, np.ndarray) and img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8):
        raise ValueError(f"expected a BGR uint8 image (H, W, 3), got {getattr(img, 'dtype', type(img))} {getattr(img, 'shape', '')}")


def exposure(img: np.ndarray, gain: float) -> np.ndarray:
    """Every channel times ``gain`` (>= 0; 1.4 = light +40 %, 0.6 = -40 %), rounded and
    clipped to 0..255."""
    _check(img)
    if not gain >= 0:
        raise ValueError(f"gain must be >= 0, got {gain!r}")
    return cv2.convertScaleAbs(img, alpha=float(gain))


def white_balance(img: np.ndarray, gains_rgb: Sequence[float]) -> np.ndarray:
    """The channels times their gains (``gains_rgb`` = (red, green, blue), each >= 0;
    the image is BGR, so the red gain scales its last channel), rounded and clipped to
    0..255."""
    _check(img)
    gains = [float(g) for g in gains_rgb]
    if len(gains) != 3 or not all(g >= 0 for g in gains):
        raise ValueError(f"gains_rgb must be three gains >= 0 (red, green, blue), got {gains_rgb!r}")
    r, g, b = gains
    # cv2.transform rounds and saturates to uint8 like convertScaleAbs in exposure().
    return cv2.transform(img, np.diag([b, g, r]).astype(np.float64))


def shadow(img: np.ndarray, pts: Sequence[Sequence[float]] | np.ndarray, factor: float, soft_px: float = 2.0) -> np.ndarray:
    """The pixels inside the polygon ``pts`` (N, 2; u, v in pixels) multiplied by
    ``factor`` (0..1: 0.5 halves the light), the edge blended over ``soft_px`` (a
    Gaussian of that sigma; 0 for a hard edge)."""
    _check(img)
    if not 0.0 <= factor <= 1.0:
        raise ValueError(f"factor must lie in 0..1, got {factor!r}")
    weight = np.zeros(img.shape[:2], np.float32)
    cv2.fillPoly(weight, [_fixed(pts)], 1.0, cv2.LINE_8, DRAW_SHIFT)
    if soft_px > 0:
        weight = cv2.GaussianBlur(weight, (0, 0), float(soft_px))
    gain = 1.0 - (1.0 - float(factor)) * weight
    out = img.astype(np.float32) * gain[..., None]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def sensor_noise(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise of ``sigma`` grey levels (0..255 scale) added to every pixel and
    channel, drawn from ``rng``; rounded and clipped."""
    _check(img)
    if not sigma >= 0:
        raise ValueError(f"sigma must be >= 0, got {sigma!r}")
    if sigma == 0:
        return img.copy()
    noisy = img.astype(np.float32) + rng.normal(0.0, float(sigma), img.shape).astype(np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def defocus(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """A Gaussian blur of ``sigma_px`` pixels (0: a copy). Symmetric: it moves no centroid."""
    _check(img)
    if not sigma_px >= 0:
        raise ValueError(f"sigma_px must be >= 0, got {sigma_px!r}")
    if sigma_px == 0:
        return img.copy()
    return cv2.GaussianBlur(img, (0, 0), float(sigma_px))


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """The image after JPEG encoding at ``quality`` (0..100) and decoding, with
    OpenCV's default 4:2:0 chroma subsampling."""
    _check(img)
    lo, hi = JPEG_QUALITY_RANGE
    if not lo <= int(quality) <= hi:
        raise ValueError(f"quality must lie in {lo}..{hi}, got {quality!r}")
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("OpenCV could not encode the image as JPEG")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def paint_polygon(img: np.ndarray, pts: Sequence[Sequence[float]] | np.ndarray, bgr: tuple[int, int, int]) -> np.ndarray:
    """A copy of ``img`` with the polygon ``pts`` (N, 2; u, v in pixels, sub-pixel
    vertices) filled flat in colour ``bgr``, no anti-aliasing."""
    _check(img)
    out = img.copy()
    cv2.fillPoly(out, [_fixed(pts)], tuple(int(c) for c in bgr), cv2.LINE_8, DRAW_SHIFT)
    return out


def paint_disc(img: np.ndarray, centre: tuple[float, float], radius: float, bgr: tuple[int, int, int]) -> np.ndarray:
    """A copy of ``img`` with a flat disc (u, v, radius in pixels) in colour ``bgr``."""
    _check(img)
    out = img.copy()
    scale = 1 << DRAW_SHIFT
    c = (int(round(centre[0] * scale)), int(round(centre[1] * scale)))
    cv2.circle(out, c, int(round(radius * scale)), tuple(int(v) for v in bgr), -1, cv2.LINE_8, DRAW_SHIFT)
    return out


def _fixed(pts: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    """Polygon vertices as cv2's fixed-point int32 (N, 1, 2)."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if len(p) < 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"a polygon needs at least 3 finite vertices, got {p.tolist()}")
    return np.round(p * (1 << DRAW_SHIFT)).astype(np.int32).reshape(-1, 1, 2)
