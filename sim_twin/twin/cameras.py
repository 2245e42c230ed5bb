"""The twin's camera model: a pinhole with OpenCV lens distortion, riding on the turret.

One :class:`TwinCamera` serves both modes:

* geometric: :meth:`TwinCamera.project` maps world points to distorted image points
  with ``cv2.projectPoints`` (microseconds); :meth:`TwinCamera.visibility` says whether
  a point lies in front of the camera and inside the image;
* rendered: :meth:`TwinCamera.render` asks PyBullet's TinyRenderer for a pinhole image
  with the same intrinsics (pixel convention corrected), paints the table into the
  background, applies the lens distortion by remapping, the camera's white balance
  (``white_balance`` gains) and pixel noise (with a :class:`~.sensor.CameraSensor`,
  exposure and defocus before the noise, JPEG after). With a ``window`` it renders only
  that part of the image (an off-centre projection of the pinhole region the window
  needs), and every effect gives the window of what the whole image would have been.

Conventions (``measured-pitfalls.md``): u to the right, v down, pixel centres at integer
coordinates; OpenCV camera frame x right, y down, z along the optical axis; PyBullet view
and projection matrices are flat column-major 16-tuples, ``[R|t] = diag(1,-1,-1) @
V[:3, :]`` and ``K = [[P00*W/2, 0, (1-P02)*W/2 - 0.5], [0, P11*H/2, (1+P12)*H/2 - 0.5],
[0, 0, 1]]``. World points here are metres (PyBullet's unit).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from .bullet import pb

from vision.frame import Rect

from . import effects
from .scene import CameraSpec, RenderSpec

if TYPE_CHECKING:
    from .sensor import CameraSensor

#: The TinyRenderer draws everything shifted by (+0.5, -0.5) px against the
#: integer-centre convention (measured-pitfalls.md); renders are made with a principal
#: point moved by the opposite amount.
TINY_RENDERER_SHIFT_PX = (0.5, -0.5)
#: Boundary samples used for the image-of-sphere centroid.
SPHERE_BOUNDARY_SAMPLES = 240
#: Rows of pre-drawn pixel noise per camera (a random window of it is added per frame).
NOISE_BANK_FACTOR = 2
#: Points further off-axis than this multiple of the image corners' normalised radius
#: are outside the field of view (keeps the distortion polynomial from folding back).
FIELD_LIMIT_FACTOR = 1.2
#: Extra margin of the pinhole render around the distorted image (1 %).
RENDER_COVER_MARGIN = 1.01
_FLIP = np.diag([1.0, -1.0, -1.0])
#: JPEG's coding unit with 4:2:0 chroma (px): a window's JPEG is coded on units aligned
#: to the whole frame's grid.
JPEG_BLOCK_PX = 16
#: How far beyond a window JPEG decoding reads (px): the chroma's upsampling smooths
#: across a unit's edge, so one whole unit more all round.
JPEG_MARGIN_PX = 2
#: OpenCV's Gaussian kernel for 8-bit images reaches 3 sigma each side
#: (``getGaussianKernel``'s size ``round(6 sigma + 1) | 1``); one pixel more for rounding.
BLUR_REACH_SIGMAS = 3.0
#: Margin (px) of the shadow pass's region (its viewport rounding and the half-pixel shift).
LIGHT_MARGIN_PX = 3

Box = tuple[int, int, int, int]  # x0, y0, x1, y1 (end exclusive)
Paint = Callable[["TwinCamera", np.ndarray, np.ndarray, tuple[int, int]], None]


@dataclass(frozen=True)
class FrameDraws:
    """The random parts of one frame: the noise bank's first row (None: no pixel noise)
    and the exposure gain (None: no drift). Drawn once per frame
    (:meth:`TwinCamera.draws`), so a window of a frame and its whole image agree."""

    noise_row: int | None = None
    gain: float | None = None


@dataclass(frozen=True)
class WindowBoxes:
    """What a windowed render computes, each a box (x0, y0, x1, y1) of the full image:
    ``out`` the window returned; ``coded`` what is noised and JPEG-coded (whole units and
    the decoder's margin); ``distorted`` what is remapped and blurred (``coded`` and the
    blur's reach); ``pinhole`` the pinhole render's region that the distortion maps
    ``distorted`` from (with the bilinear taps)."""

    out: Box
    coded: Box
    distorted: Box
    pinhole: Box


def blur_margin_px(sigma_px: float) -> int:
    """Pixels a Gaussian blur of ``sigma_px`` reads beyond a region (see BLUR_REACH_SIGMAS)."""
    return int(math.ceil(BLUR_REACH_SIGMAS * sigma_px)) + 1


def _box(rect: Rect) -> Box:
    x, y, w, h = (int(v) for v in rect)
    return (x, y, x + w, y + h)


def _clip_box(box: Box, width: int, height: int) -> Box:
    x0, y0, x1, y1 = box
    return (max(x0, 0), max(y0, 0), min(x1, width), min(y1, height))


def renderer_args(r: RenderSpec) -> dict[str, Any]:
    """The lighting keyword arguments of ``getCameraImage``, all of them on every call
    (PyBullet keeps lighting arguments between calls). The light level scales the
    ambient, diffuse and specular coefficients: every lit surface dims by it."""
    level = r.light_level
    return {
        "lightDirection": list(r.light_direction),
        "lightColor": list(r.light_colour),
        "lightDistance": r.light_distance_m,
        "shadow": int(r.shadows),
        "lightAmbientCoeff": r.ambient * level,
        "lightDiffuseCoeff": r.diffuse * level,
        "lightSpecularCoeff": r.specular * level,
    }


def unit_light(r: RenderSpec) -> np.ndarray:
    """The unit vector toward the light."""
    d = np.asarray(r.light_direction, dtype=float)
    return d / np.linalg.norm(d)


def light_view_matrix(r: RenderSpec) -> list[float]:
    """The renderer's shadow view: from ``light_distance * l`` toward the origin, up +Z."""
    eye = unit_light(r) * r.light_distance_m
    return list(pb.computeViewMatrix(eye.tolist(), [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]))


def intrinsics_matrix(spec: CameraSpec) -> np.ndarray:
    """The 3x3 camera matrix K of a camera spec."""
    cx, cy = spec.principal_point
    return np.array([[spec.fx_px, 0.0, cx], [0.0, spec.fy_px, cy], [0.0, 0.0, 1.0]])


def mount_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Columns: the OpenCV camera axes (x right, y down, z optical) in the turret frame.

    Yaw is measured like the waist (0 = +Y, positive toward +X), pitch is the elevation of
    the optical axis, roll turns the image about the optical axis (0: v follows -Z).
    """
    y, p, r = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    f = np.array([math.cos(p) * math.sin(y), math.cos(p) * math.cos(y), math.sin(p)])
    right = np.cross(f, [0.0, 0.0, 1.0])
    n = np.linalg.norm(right)
    right = np.array([math.cos(y), -math.sin(y), 0.0]) if n < 1e-9 else right / n
    down = np.cross(f, right)
    cr, sr = math.cos(r), math.sin(r)
    x_axis = cr * right + sr * down
    y_axis = -sr * right + cr * down
    return np.column_stack([x_axis, y_axis, f])


def projection_matrix_from_k(k: np.ndarray, width: int, height: int, near: float, far: float) -> np.ndarray:
    """The OpenGL/PyBullet 4x4 projection matrix whose image agrees with K."""
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    return np.array(
        [
            [2.0 * fx / width, 0.0, 1.0 - 2.0 * (cx + 0.5) / width, 0.0],
            [0.0, 2.0 * fy / height, 2.0 * (cy + 0.5) / height - 1.0, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def view_matrix_from_extrinsics(r_cw: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The 4x4 PyBullet view matrix of OpenCV extrinsics (world -> camera)."""
    v = np.eye(4)
    v[:3, :3] = _FLIP @ r_cw
    v[:3, 3] = _FLIP @ t
    return v


def opencv_from_pybullet(view: Sequence[float], proj: Sequence[float], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, [R|t]) from PyBullet's flat column-major view and projection matrices."""
    v = np.asarray(view, dtype=float).reshape(4, 4).T
    p = np.asarray(proj, dtype=float).reshape(4, 4).T
    k = np.array(
        [
            [p[0, 0] * width / 2.0, 0.0, (1.0 - p[0, 2]) * width / 2.0 - 0.5],
            [0.0, p[1, 1] * height / 2.0, (1.0 + p[1, 2]) * height / 2.0 - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )
    return k, _FLIP @ v[:3, :]


def plane_homography(k: np.ndarray, rt: np.ndarray) -> np.ndarray:
    """3x3: table point (x, y, 1) in metres on z = 0 -> pixel, for intrinsics ``k`` and
    extrinsics ``rt`` (3x4, world -> camera)."""
    return k @ np.column_stack([rt[:, 0], rt[:, 1], rt[:, 3]])


def flat(m: np.ndarray) -> list[float]:
    """A 4x4 matrix as PyBullet's flat column-major list."""
    return [float(x) for x in m.flatten(order="F")]


def _max_monotonic_radius(dist: np.ndarray, limit: float = 3.0) -> float:
    """Largest normalised radius up to which the radial distortion keeps increasing."""
    k1, k2, _, _, k3 = dist
    r = np.linspace(0.0, limit, 3001)
    rd = r * (1 + k1 * r**2 + k2 * r**4 + k3 * r**6)
    bad = np.nonzero(np.diff(rd) <= 0)[0]
    return float(r[bad[0]]) if bad.size else limit


class TwinCamera:
    """One camera of the twin: spec, current pose on the turret, projection, rendering."""

    def __init__(self, spec: CameraSpec, render: RenderSpec, rng: np.random.Generator | None = None) -> None:
        self.spec = spec
        self.render_spec = render
        self.width, self.height = spec.width, spec.height
        self.k = intrinsics_matrix(spec)
        self.dist = np.array(spec.distortion, dtype=float)
        self.distorted = bool(np.any(self.dist != 0.0))
        #: Whether frames get a colour cast: with all gains 1 the step is skipped (bit-identical frames).
        self.white_balanced = any(g != 1.0 for g in spec.white_balance)
        self.near = render.near_mm * 1e-3
        self.far = render.far_mm * 1e-3
        self.set_render(render)
        self._r_tc = mount_rotation(spec.yaw_deg, spec.pitch_deg, spec.roll_deg)
        self._p_t = np.array(spec.position_mm, dtype=float) * 1e-3
        self._rng = rng if rng is not None else np.random.default_rng()
        self._setup_field_limits()
        self._render_ready = False  # remap and noise bank are built on the first render
        #: Pixels the renderer drew for the last image (its pinhole region).
        self.last_render_px = 0
        self.set_turret_pose(np.zeros(3), np.eye(3))

    def set_render(self, render: RenderSpec) -> None:
        """New lighting (a light event); clipping planes stay."""
        self.render_spec = render
        self._light = renderer_args(render)
        self._light_rt: np.ndarray | None = None  # the shadow pass's extrinsics, on first need

    # -- pose -----------------------------------------------------------------------
    def set_turret_pose(self, position_m: np.ndarray, r_wt: np.ndarray) -> None:
        """Place the camera: the turret link frame's world position and rotation."""
        r_wc = r_wt @ self._r_tc
        self.centre = np.asarray(position_m, dtype=float) + r_wt @ self._p_t
        self.r_cw = r_wc.T
        self._r_cw_t = r_wc
        self.t = -self.r_cw @ self.centre
        self.rvec = cv2.Rodrigues(self.r_cw)[0]
        self._view_flat: list[float] | None = None

    @property
    def view_matrix(self) -> list[float]:
        """PyBullet's flat view matrix of the current pose."""
        if self._view_flat is None:
            self._view_flat = flat(view_matrix_from_extrinsics(self.r_cw, self.t))
        return self._view_flat

    @property
    def render_projection(self) -> list[float]:
        """PyBullet's flat projection matrix of the pinhole render (pixel shift included)."""
        if not self._render_ready:
            self._setup_render()
        return self._render_proj

    def table_homography(self, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
        """3x3: table point (x, y, 1) in metres on z = 0 -> pixel of the pinhole render
        (before distortion), or of its region from ``origin`` (x, y)."""
        if not self._render_ready:
            self._setup_render()
        k = self.k_render
        if origin != (0, 0):
            k = k.copy()
            k[0, 2] -= origin[0]
            k[1, 2] -= origin[1]
        return plane_homography(k, np.column_stack([self.r_cw, self.t]))

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit vector of the optical axis in the world frame."""
        return self.r_cw[2].copy()

    # -- geometric mode ---------------------------------------------------------------
    def camera_coordinates(self, points_m: np.ndarray) -> np.ndarray:
        """World points (N, 3) in the camera frame."""
        return np.asarray(points_m, dtype=float) @ self._r_cw_t + self.t

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Distorted image points (N, 2) of world points (N, 3), no noise."""
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(pts, self.rvec, self.t, self.k, self.dist)
        return uv.reshape(-1, 2)

    def visibility(self, points_m: np.ndarray, uv: np.ndarray | None = None, margin_px: float = 0.0) -> list[str]:
        """Per point: "" if it lies in front and inside the image (less ``margin_px``),
        else the reason. Plain Python: it runs on two points thousands of times a second."""
        pc = self.camera_coordinates(np.asarray(points_m, dtype=float).reshape(-1, 3)).tolist()
        uvl = (self.project(points_m) if uv is None else uv).tolist()
        lo, hi_u, hi_v = -0.5 + margin_px, self.width - 0.5 - margin_px, self.height - 0.5 - margin_px
        r2 = self._r_limit * self._r_limit
        out: list[str] = []
        for (x, y, z), (u, v) in zip(pc, uvl):
            if z <= self.near:
                out.append("behind the camera")
            elif (x * x + y * y) > r2 * z * z:
                out.append("outside the field of view")
            elif not (lo <= u < hi_u and lo <= v < hi_v):
                out.append("outside the image")
            else:
                out.append("")
        return out

    def sphere_image_centroid(self, centre_m: np.ndarray, radius_m: float) -> np.ndarray:
        """Area centroid of a sphere's image (with distortion): where a blob detector's
        centroid lands, which differs from the projection of the centre (pitfalls)."""
        return polygon_centroid(self.sphere_outline(centre_m, radius_m))

    def sphere_image_area(self, centre_m: np.ndarray, radius_m: float) -> float:
        """Area (px^2) of a sphere's image; a blob much smaller is partly hidden."""
        return polygon_area(self.sphere_outline(centre_m, radius_m))

    def sphere_outline(self, centre_m: np.ndarray, radius_m: float) -> np.ndarray:
        """The sphere's silhouette in the image (N, 2): the tangent cone's rim projected."""
        c = self.camera_coordinates(np.asarray(centre_m, dtype=float).reshape(1, 3))[0]
        dist = float(np.linalg.norm(c))
        if dist <= radius_m:
            raise ValueError("the camera is inside the sphere")
        d = c / dist
        a = math.asin(radius_m / dist)
        e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        th = np.linspace(0.0, 2.0 * math.pi, SPHERE_BOUNDARY_SAMPLES, endpoint=False)
        rays = math.cos(a) * d + math.sin(a) * (np.outer(np.cos(th), e1) + np.outer(np.sin(th), e2))
        uv, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.k, self.dist)
        return uv.reshape(-1, 2)

    # -- rendered mode ----------------------------------------------------------------
    def draws(self, sensor: CameraSensor | None, *, noise: bool = True, rng: np.random.Generator | None = None) -> FrameDraws:
        """The random parts of the next frame (the exposure walk's step, the noise bank's
        row), drawn once per frame whatever part of it is rendered, so a window and the
        whole image of one frame agree and the generators advance as with full frames."""
        gain = sensor.next_gain() if (noise and sensor is not None and sensor.drift > 0.0) else None
        row = None
        if noise and self.spec.pixel_noise > 0.0:
            if not self._render_ready:
                self._setup_render()
            g = rng if rng is not None else self._rng
            row = int(g.integers(0, self._noise_up.shape[0] - self.height + 1))
        return FrameDraws(noise_row=row, gain=gain)

    def render(self, client: object, *, paint: Paint | None = None,
               noise: bool = True, rng: np.random.Generator | None = None,
               segmentation: bool = True, sensor: CameraSensor | None = None,
               window: Rect | None = None, draws: FrameDraws | None = None,
               reach: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(BGR uint8 image, segmentation or None) of the current scene from this camera.

        ``client`` is a BulletClient. ``paint(camera, bgr, seg, origin)`` may paint the
        background pixels (segmentation -1) before the distortion (``origin``: where
        ``bgr``'s first pixel sits in the pinhole image); the segmentation holds ``body +
        ((link + 1) << 24)`` per pixel. ``noise=False`` leaves out the random parts (pixel
        noise, the sensor's exposure drift); ``draws`` gives them (:meth:`draws`; default:
        drawn now).

        ``window`` (x, y, width, height, clipped to the image) renders only that part: an
        off-centre projection of the pinhole region the distortion maps it from, with the
        margins the defocus and JPEG's 16x16 coding units need, so the result equals the
        whole image's crop (tests/test_twin_windows.py) at a fraction of the cost. With
        the renderer's shadows on, ``reach`` (lowest and highest z of the bodies, m) bounds
        what the shadow pass must see (:meth:`_light_box`; None: whole images)."""
        if not self._render_ready:
            self._setup_render()
        if draws is None:
            draws = self.draws(sensor, noise=noise, rng=rng)
        boxes = self.window_boxes(window, sensor, reach)
        (px0, py0, px1, py1) = boxes.pinhole
        pw, ph = px1 - px0, py1 - py0
        proj = self._render_proj if (pw, ph) == (self.width, self.height) else self.window_projection(px0, py0, pw, ph)
        _, _, rgba, _, seg = client.getCameraImage(  # type: ignore[attr-defined]
            pw,
            ph,
            viewMatrix=self.view_matrix,
            projectionMatrix=proj,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            **self._light,
        )
        self.last_render_px = pw * ph
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(ph, pw, 4)
        seg = np.asarray(seg, dtype=np.int32).reshape(ph, pw)
        bgr = cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)  # one pass (a reversed-stride copy took 8x longer)
        if paint is not None:
            paint(self, bgr, seg, (px0, py0))
        x0, y0, x1, y1 = boxes.distorted
        if self.distorted:
            # The maps' window, moved to the pinhole region's origin (exact in float32:
            # the same sub-pixel weights as the whole image's remap).
            mx, my = self._map_x[y0:y1, x0:x1], self._map_y[y0:y1, x0:x1]
            if (px0, py0) != (0, 0):
                mx, my = mx - np.float32(px0), my - np.float32(py0)
            bgr = cv2.remap(bgr, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            if segmentation:
                seg = cv2.remap(seg.astype(np.float32), mx, my, cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_REPLICATE).astype(np.int32)
        elif (px0, py0, px1, py1) != (x0, y0, x1, y1):  # a shadow pass's extra region
            bgr = bgr[y0 - py0 : y1 - py0, x0 - px0 : x1 - px0]
            seg = seg[y0 - py0 : y1 - py0, x0 - px0 : x1 - px0]
        if self.white_balanced:
            bgr = effects.white_balance(bgr, self.spec.white_balance)
        if sensor is not None:
            bgr = sensor.before_noise(bgr, gain=draws.gain)
        jx0, jy0, jx1, jy1 = boxes.coded
        if (jx0, jy0, jx1, jy1) != (x0, y0, x1, y1):
            bgr = bgr[jy0 - y0 : jy1 - y0, jx0 - x0 : jx1 - x0]
        if draws.noise_row is not None:
            rows = slice(draws.noise_row + jy0, draws.noise_row + jy1)
            cols = slice(jx0, jx1)
            bgr = cv2.subtract(cv2.add(bgr, self._noise_up[rows, cols]), self._noise_down[rows, cols])  # saturating
        if sensor is not None:
            bgr = sensor.after_noise(bgr)
        ox0, oy0, ox1, oy1 = boxes.out
        if (ox0, oy0, ox1, oy1) != (jx0, jy0, jx1, jy1):
            bgr = bgr[oy0 - jy0 : oy1 - jy0, ox0 - jx0 : ox1 - jx0]
        if segmentation and (ox0, oy0, ox1, oy1) != (x0, y0, x1, y1):
            seg = seg[oy0 - y0 : oy1 - y0, ox0 - x0 : ox1 - x0]
        return bgr, (seg if segmentation else None)

    def window_boxes(self, window: Rect | None, sensor: CameraSensor | None = None,
                     reach: tuple[float, float] | None = None) -> WindowBoxes:
        """The regions (x0, y0, x1, y1) a render of ``window`` computes (see
        :class:`WindowBoxes`); all of them the whole image for ``window=None``. With the
        renderer's shadows on, ``reach`` (the bodies' lowest and highest z, m) extends
        the pinhole region by :meth:`_light_box`."""
        w, h = self.width, self.height
        full = (0, 0, w, h)
        if window is None:
            return WindowBoxes(full, full, full, full)
        out = _clip_box(_box(window), w, h)
        if out[2] <= out[0] or out[3] <= out[1]:
            raise ValueError(f"window {tuple(window)} lies outside the {w}x{h} image")
        coded = out
        if sensor is not None and sensor.jpeg_quality > 0:
            # JPEG codes 16x16 units on the whole frame's grid; decoding smooths the
            # chroma across one unit's edge: whole units, one more all round.
            b = JPEG_BLOCK_PX
            x0, y0, x1, y1 = (v for v in out)
            coded = _clip_box((((x0 - JPEG_MARGIN_PX) // b) * b, ((y0 - JPEG_MARGIN_PX) // b) * b,
                               -((-(x1 + JPEG_MARGIN_PX)) // b) * b, -((-(y1 + JPEG_MARGIN_PX)) // b) * b), w, h)
        dist = coded
        if sensor is not None and sensor.defocus_px > 0.0:
            m = blur_margin_px(sensor.defocus_px)
            dist = _clip_box((coded[0] - m, coded[1] - m, coded[2] + m, coded[3] + m), w, h)
        pin = dist
        if self.distorted:
            x0, y0, x1, y1 = dist
            mx, my = self._map_x[y0:y1, x0:x1], self._map_y[y0:y1, x0:x1]
            # Bilinear taps at floor(x) and floor(x) + 1, one pixel more for rounding.
            pin = _clip_box((int(math.floor(float(mx.min()))) - 1, int(math.floor(float(my.min()))) - 1,
                             int(math.floor(float(mx.max()))) + 3, int(math.floor(float(my.max()))) + 3), w, h)
        if self.render_spec.shadows:
            light = self._light_box(pin, reach)
            pin = (0, 0, w, h) if light is None else _clip_box(
                (min(pin[0], light[0]), min(pin[1], light[1]), max(pin[2], light[2]), max(pin[3], light[3])), w, h)
        return WindowBoxes(out=out, coded=coded, distorted=dist, pinhole=pin)

    def _light_box(self, pin: Box, reach: tuple[float, float] | None) -> Box | None:
        """Where the bodies seen in the pinhole region ``pin`` lie in the renderer's
        shadow pass (None: unbounded). That pass looks from the light through the
        camera's own projection at the image's size, and a pixel's shadow test reads the
        pass's buffer where its point falls; a window's pass covers only the window's
        part of the light's view, the same part in the same pixels, so the window must
        also cover where its points fall there: the light's view of the rays through its
        corners between the bodies' lowest and highest z (a convex slab, so its corners
        bound it), with a margin for the pass's rounding."""
        if reach is None:
            return None
        if not self._render_ready:
            self._setup_render()
        if self._light_rt is None:
            self._light_rt = opencv_from_pybullet(light_view_matrix(self.render_spec), self._render_proj,
                                                  self.width, self.height)[1]
        x0, y0, x1, y1 = pin
        corners = np.array([[x0 - 0.5, y0 - 0.5, 1.0], [x1 - 0.5, y0 - 0.5, 1.0], [x0 - 0.5, y1 - 0.5, 1.0], [x1 - 0.5, y1 - 0.5, 1.0]])
        dirs = (np.linalg.solve(self.k_render, corners.T).T) @ self.r_cw  # world directions, camera depth 1
        z_lo, z_hi = reach
        cz = float(self.centre[2])
        pts = []
        for d in dirs:
            dz = float(d[2])
            if dz >= -1e-9:
                return None  # a ray that does not come down to the bodies' floor
            s_near = max(self.near, (z_hi - cz) / dz)
            s_far = (z_lo - cz) / dz
            if s_far < s_near:
                continue  # this corner's ray passes no body's height range in front of the camera
            pts.extend([self.centre + s_near * d, self.centre + s_far * d])
        if not pts:
            return pin
        cam_pts = np.asarray(pts) @ self._light_rt[:, :3].T + self._light_rt[:, 3]
        if np.any(cam_pts[:, 2] <= 0.0):
            return None
        uv = cam_pts[:, :2] / cam_pts[:, 2:3] * [self.k_render[0, 0], self.k_render[1, 1]] + self.k_render[:2, 2]
        m = LIGHT_MARGIN_PX
        return (int(math.floor(uv[:, 0].min())) - m, int(math.floor(uv[:, 1].min())) - m,
                int(math.ceil(uv[:, 0].max())) + 1 + m, int(math.ceil(uv[:, 1].max())) + 1 + m)

    def window_projection(self, x0: int, y0: int, width: int, height: int) -> list[float]:
        """The render projection of the pinhole image's region from (x0, y0), ``width`` x
        ``height`` px: the same rays per pixel, the principal point moved by the offset
        (the table shadow's light view uses it too: the renderer's shadow pass looks
        through the camera's projection)."""
        shifted = self.k_render.copy()
        shifted[0, 2] -= TINY_RENDERER_SHIFT_PX[0] + x0
        shifted[1, 2] -= TINY_RENDERER_SHIFT_PX[1] + y0
        return flat(projection_matrix_from_k(shifted, width, height, self.near, self.far))

    # -- set-up ---------------------------------------------------------------------
    def _setup_field_limits(self) -> None:
        """Normalised radius beyond which points count as outside the field of view."""
        w, h = self.width, self.height
        border = np.array(
            [[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5],
             [(w - 1) / 2, -0.5], [(w - 1) / 2, h - 0.5], [-0.5, (h - 1) / 2], [w - 0.5, (h - 1) / 2]],
            dtype=np.float64,
        )
        und = cv2.undistortPoints(border.reshape(-1, 1, 2), self.k, self.dist).reshape(-1, 2)
        r_img = float(np.max(np.hypot(und[:, 0], und[:, 1])))
        r_mono = _max_monotonic_radius(self.dist) if self.distorted else math.inf
        self._r_limit = min(FIELD_LIMIT_FACTOR * r_img, r_mono)

    def _setup_render(self) -> None:
        """Projection for the TinyRenderer, the distortion remap (if any) and the noise
        bank: ~0.2 s, so built on the first render only (geometric twins never pay it)."""
        w, h = self.width, self.height
        k_render = self.k.copy()
        if self.distorted:
            # The pinhole render must cover the whole distorted image: shrink its focal
            # length if a distorted pixel maps outside the pinhole frame.
            uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            pix = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
            und = cv2.undistortPoints(pix, self.k, self.dist).reshape(-1, 2)
            cx, cy = self.k[0, 2], self.k[1, 2]
            need = max(
                float(np.max(np.abs(und[:, 0]))) * self.k[0, 0] / max(cx + 0.5, w - 0.5 - cx),
                float(np.max(np.abs(und[:, 1]))) * self.k[1, 1] / max(cy + 0.5, h - 0.5 - cy),
                1.0,
            )
            scale = 1.0 / (need * RENDER_COVER_MARGIN) if need > 1.0 else 1.0
            k_render[0, 0] *= scale
            k_render[1, 1] *= scale
            pin = und @ k_render[:2, :2].T + k_render[:2, 2]
            self._map_x = pin[:, 0].reshape(h, w).astype(np.float32)
            self._map_y = pin[:, 1].reshape(h, w).astype(np.float32)
        self.k_render = k_render
        shifted = k_render.copy()
        shifted[0, 2] -= TINY_RENDERER_SHIFT_PX[0]
        shifted[1, 2] -= TINY_RENDERER_SHIFT_PX[1]
        self._render_proj = flat(projection_matrix_from_k(shifted, w, h, self.near, self.far))
        if self.spec.pixel_noise > 0.0:
            bank = np.round(self._rng.normal(0.0, self.spec.pixel_noise, size=(NOISE_BANK_FACTOR * h, w, 3)))
            bank = np.clip(bank, -255, 255)
            self._noise_up = np.ascontiguousarray(np.maximum(bank, 0)).astype(np.uint8)
            self._noise_down = np.ascontiguousarray(np.maximum(-bank, 0)).astype(np.uint8)
        self._render_ready = True


def polygon_area(pts: np.ndarray) -> float:
    """Area of a closed polygon (N, 2)."""
    x, y = pts[:, 0], pts[:, 1]
    return float(abs((x * np.roll(y, -1) - np.roll(x, -1) * y).sum()) / 2.0)


def polygon_centroid(pts: np.ndarray) -> np.ndarray:
    """Area centroid of a closed polygon (N, 2) (shoelace formula)."""
    x, y = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    a = cross.sum() / 2.0
    if abs(a) < 1e-12:
        return pts.mean(axis=0)
    return np.array([((x + x1) * cross).sum() / (6.0 * a), ((y + y1) * cross).sum() / (6.0 * a)])


def blob_centroid(mask: np.ndarray) -> tuple[float, float] | None:
    """Centroid (u, v) of a binary mask's pixels in the integer-centre convention."""
    m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    if m["m00"] <= 0:
        return None
    return m["m10"] / m["m00"], m["m01"] / m["m00"]
