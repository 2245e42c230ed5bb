"""The painted table: its lit colour, an optional procedural texture, and its shadow.

With ``[render] paint_table`` the cameras render without the table and the background
pixels (segmentation -1) are painted (``measured-pitfalls.md``: ~3x faster). The plain
table is one flat colour (``cv2.copyTo`` of a cached plane through the background mask:
0.1 ms, where assigning through a boolean index took 5 ms). A textured table is a seeded pattern of
brightness factors (``[table] texture``) stored as an image in table coordinates; a
camera's view of the table plane is a homography, so ``cv2.warpPerspective`` paints it
into the background (~1 ms per 512x512 image). With shadows on, the background pixels
that :class:`~.lighting.TableShadow` marks get the renderer's shadowed shading.

The pattern only changes brightness (the same factor on every channel), so the table
stays as unsaturated as its colour; its rms variation is ``texture_contrast``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from .lighting import TableShadow, lit_table_bgr

if TYPE_CHECKING:
    from .cameras import TwinCamera
    from .scene import Scene, TableSpec

#: Texel size of the stored pattern (mm): finer than the ~1 mm/px the cameras see near
#: the object would buy nothing but memory, the pattern's features are >= 5 mm.
TEXEL_MM = 2.0
#: Largest stored pattern side (texels); a bigger table gets coarser texels.
MAX_TEXELS = 2048
#: A brightness factor f is stored as round(f * FACTOR_ONE) in uint8 (f in 0..~2).
FACTOR_ONE = 128
#: Wood: ring spacing varies by this fraction along the board, and the rings wander
#: across it by this many ring spacings (the figure of a flat-sawn board).
WOOD_RING_JITTER = 0.35
WOOD_WANDER = 1.5
#: Concrete: the coarse blotches, then octaves at half the size, each this much weaker.
CONCRETE_OCTAVES = 4
CONCRETE_PERSISTENCE = 0.55
#: Concrete pores: this fraction of texels, darker by this many rms units.
PORE_FRACTION = 0.004
PORE_DEPTH = 4.0


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell_texels: float) -> np.ndarray:
    """Value noise: random values on a grid of ``cell_texels`` spacing, cubic-interpolated."""
    gh, gw = (max(2, int(np.ceil(n / cell_texels)) + 2) for n in shape)
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    big = cv2.resize(grid, (int((gw - 1) * cell_texels), int((gh - 1) * cell_texels)), interpolation=cv2.INTER_CUBIC)
    return big[: shape[0], : shape[1]]


def texture_pattern(table: TableSpec, shape: tuple[int, int], texel_mm: float) -> np.ndarray:
    """A zero-mean, unit-rms pattern (float32, rows along the table's y) of the table's kind."""
    rng = np.random.default_rng(table.texture_seed)
    scale = table.texture_scale_mm / texel_mm  # texels per feature
    if table.texture == "wood":
        # Rings across the board (along y), their phase wandering with smooth noise;
        # a fine grain along the board on top.
        wander = _smooth_noise(rng, shape, 8.0 * scale) * WOOD_WANDER
        jitter = _smooth_noise(rng, shape, 3.0 * scale) * WOOD_RING_JITTER
        rows = np.arange(shape[0], dtype=np.float32)[:, None] / np.float32(scale)
        rings = np.sin(np.float32(2.0 * np.pi) * (rows + wander + jitter))
        rings *= rings * rings  # sharper late-wood lines
        grain = cv2.resize(rng.standard_normal((shape[0], max(2, shape[1] // 16))).astype(np.float32),
                           (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
        pattern = rings + np.float32(0.3) * grain
    elif table.texture == "concrete":
        pattern = np.zeros(shape, np.float32)
        amp, cell = 1.0, scale
        for _ in range(CONCRETE_OCTAVES):
            pattern += amp * _smooth_noise(rng, shape, max(cell, 1.0))
            amp *= CONCRETE_PERSISTENCE
            cell /= 2.0
        pattern /= pattern.std() + 1e-9
        pores = rng.random(shape) < PORE_FRACTION
        pattern[pores] -= PORE_DEPTH
    else:
        raise ValueError(f"no texture {table.texture!r}")
    pattern -= pattern.mean()
    return pattern / (pattern.std() + 1e-9)


class TableLook:
    """How the painted table looks in each camera: flat, textured, shadowed."""

    def __init__(self, scene: Scene, shadow: TableShadow | None) -> None:
        """``shadow`` paints the table's shadow while the scene's shadows are on."""
        self._shadow = shadow
        self.shadow: TableShadow | None = None
        t = scene.table
        self._texture = t.texture != "none"
        if self._texture:
            self.texel_m = max(TEXEL_MM, max(t.size_mm) / MAX_TEXELS) * 1e-3
            shape = tuple(int(np.ceil(s * 1e-3 / self.texel_m)) for s in (t.size_mm[1], t.size_mm[0]))
            factor = 1.0 + t.texture_contrast * texture_pattern(t, shape, self.texel_m * 1e3)  # type: ignore[arg-type]
            self._factor = np.clip(np.rint(factor * FACTOR_ONE), 0, 255).astype(np.uint8)
            x0, y0 = (c * 1e-3 - s * 1e-3 / 2.0 for c, s in zip(t.centre_mm, t.size_mm))
            # Texel (column j, row i) -> table point (x, y, 1) in metres, at texel centres.
            self._texel_to_table = np.array([[self.texel_m, 0.0, x0 + self.texel_m / 2],
                                             [0.0, self.texel_m, y0 + self.texel_m / 2], [0.0, 0.0, 1.0]])
        self.set_scene(scene)

    def set_scene(self, scene: Scene) -> None:
        """New lighting: recompute the lit colours (and the lit texture)."""
        self.lit_bgr = lit_table_bgr(scene)
        self.shadow_bgr = lit_table_bgr(scene, shadowed=True)
        self.shadow = self._shadow if scene.render.shadows else None
        if self.shadow is not None:
            self.shadow.set_render(scene.render)
        if self._texture:
            self._lit = cv2.merge([cv2.convertScaleAbs(self._factor, alpha=c / FACTOR_ONE) for c in self.lit_bgr])
            self._shadow_ratio = tuple(s / max(l, 1) for s, l in zip(self.shadow_bgr, self.lit_bgr))
        self._planes: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def _flat_images(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        planes = self._planes.get((h, w))
        if planes is None:
            planes = (np.full((h, w, 3), self.lit_bgr, np.uint8), np.full((h, w, 3), self.shadow_bgr, np.uint8))
            self._planes[(h, w)] = planes
        return planes

    def paint(self, cam: TwinCamera, bgr: np.ndarray, seg: np.ndarray, origin: tuple[int, int] = (0, 0)) -> None:
        """Paint the table into ``bgr``'s background pixels (``seg == -1``), in place;
        ``bgr`` is the region of the camera's pinhole render from ``origin`` (x, y)."""
        h, w = seg.shape
        background = (seg == -1).view(np.uint8)
        if self._texture:
            table_to_pixel = cam.table_homography(origin) @ self._texel_to_table
            lit = cv2.warpPerspective(self._lit, np.linalg.inv(table_to_pixel), (w, h),
                                      flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        else:
            lit, dark = self._flat_images(h, w)
        cv2.copyTo(lit, background, bgr)
        if self.shadow is None:
            return
        shaded = cv2.bitwise_and(background, self.shadow.mask(cam, origin, (w, h)))
        if self._texture:
            dark = cv2.multiply(lit, self._shadow_ratio + (0.0,), dtype=cv2.CV_8U)
        cv2.copyTo(dark, shaded, bgr)
