"""The twin's lamp: the lit table colour in light and in shadow, and the table's shadow
when the table is painted instead of rendered.

The TinyRenderer (``examples/TinyRenderer/TinyRenderer.cpp`` in bullet3) shades a pixel
of albedo ``c`` as ``c * (ambient + s * (diffuse * max(0, n.l) + specular * ...) * light)``
with ``s = 1`` in light and ``s = SHADOW_DIRECT_FACTOR`` in shadow; ``shadow=1`` adds a
shadow pass that looks from the point ``light_distance * l`` at the origin (up = +Z) with
the camera's own projection and resolution. The light level (``[render] light_level``)
scales the three coefficients (:func:`~.cameras.renderer_args`), so a level of 0.6 dims
every lit surface by that factor.

With the painted-table speed trick the table is out of the scene while the cameras
render (``measured-pitfalls.md``), so the renderer cannot shadow it. :class:`TableShadow`
paints that shadow instead: it renders the same light view once per scene state (table
away, both cameras share it), and a pixel of the painted table is in shadow if the
table point it sees falls on a body in that view. The light view and a camera view are
both homographies of the table plane, so one ``cv2.warpPerspective`` carries the light
view's body mask into the camera image. Measured against ray tests from table points to
the light (8 views, 5,000 points each): 99.3-99.6 % agree, the rest on the shadow's
jagged edge (the light view's pixel is ~5 mm on the table); the renderer's own shadow on
a rendered table agrees 98.8-99.4 % (tests/test_twin_lab.py checks > 98.5 %).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from .bullet import pb

from .cameras import light_view_matrix, opencv_from_pybullet, plane_homography, renderer_args, unit_light

if TYPE_CHECKING:
    from .cameras import TwinCamera
    from .scene import RenderSpec, Scene

#: The TinyRenderer keeps this fraction of the direct (diffuse + specular) light in shadow.
SHADOW_DIRECT_FACTOR = 0.8
#: Margin (px) of the part of the light's view a window's table shadow is read from
#: (nearest-pixel rounding of the warp).
LIGHT_REGION_MARGIN_PX = 2


def table_gain(r: RenderSpec, *, shadowed: bool = False) -> np.ndarray:
    """Per channel (R, G, B): what the renderer multiplies the table's albedo by (its top
    faces up; no specular part is painted)."""
    lambert = max(0.0, float(unit_light(r)[2]))
    direct = r.diffuse * lambert * (SHADOW_DIRECT_FACTOR if shadowed else 1.0)
    return np.array([r.light_level * (r.ambient + direct * lc) for lc in r.light_colour])


def lit_table_bgr(scene: Scene, *, shadowed: bool = False) -> tuple[int, int, int]:
    """The colour the TinyRenderer gives the table top (BGR), in light or in shadow, so
    painted and rendered tables agree."""
    gain = table_gain(scene.render, shadowed=shadowed)
    tc = scene.table.colour
    return tuple(int(min(255.0, 255 * tc[i] * gain[i])) for i in (2, 1, 0))  # type: ignore[return-value]


class TableShadow:
    """The painted table's shadow: which pixels of a camera's pinhole render see a table
    point that a body hides from the light. Call :meth:`mask` while the table is away."""

    def __init__(self, client: Any, render: RenderSpec, *, arm_id: int, object_id: Callable[[], int]) -> None:
        self.client = client
        self.arm_id, self.object_id = arm_id, object_id
        self._joints = list(range(client.getNumJoints(arm_id)))
        self.set_render(render)

    def set_render(self, render: RenderSpec) -> None:
        """New lighting: a new light view."""
        self._light = renderer_args(render)
        self._light["shadow"] = 0
        self._view = light_view_matrix(render)
        self._state: tuple | None = None  # the scene state (and camera size, projection) of _masks
        self._masks: dict[tuple[int, int, int, int], np.ndarray] = {}

    def _state_key(self) -> tuple:
        joints = tuple(s[0] for s in self.client.getJointStates(self.arm_id, self._joints))
        pos, orn = self.client.getBasePositionAndOrientation(self.object_id())
        return joints + tuple(pos) + tuple(orn)

    def light_view_mask(self, cam: TwinCamera, region: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """uint8 (H, W), or of ``region`` (x0, y0, x1, y1) only: 1 where the light's view
        (through the camera's render projection, as the renderer's shadow pass) sees a
        body; cached per scene state (both cameras of a pair share the whole view)."""
        w, h = cam.width, cam.height
        box = region if region is not None else (0, 0, w, h)
        state = self._state_key() + (w, h) + tuple(cam.render_projection)
        if state != self._state:
            self._state, self._masks = state, {}
        got = self._masks.get(box)
        if got is None:
            x0, y0, x1, y1 = box
            bw, bh = x1 - x0, y1 - y0
            proj = cam.render_projection if (bw, bh) == (w, h) else cam.window_projection(x0, y0, bw, bh)
            _, _, _, _, seg = self.client.getCameraImage(bw, bh, viewMatrix=self._view, projectionMatrix=proj,
                                                         renderer=pb.ER_TINY_RENDERER, **self._light)
            got = self._masks[box] = (np.asarray(seg, dtype=np.int32).reshape(bh, bw) >= 0).view(np.uint8)
        return got

    def mask(self, cam: TwinCamera, origin: tuple[int, int] = (0, 0), size: tuple[int, int] | None = None) -> np.ndarray:
        """uint8 (H, W) over the camera's pinhole render (or its region of ``size`` (w, h)
        from ``origin`` (x, y)): 1 where the table point seen lies in a body's shadow
        (meaningful on background pixels only). A region needs only the part of the
        light's view its table points fall in, and renders only that."""
        rt_light = opencv_from_pybullet(self._view, cam.render_projection, cam.width, cam.height)[1]
        # The render projection carries the TinyRenderer's pixel shift: its images follow k_render.
        h_light = plane_homography(cam.k_render, rt_light)
        camera_to_light = h_light @ np.linalg.inv(cam.table_homography(origin))
        whole = size is None or (origin == (0, 0) and tuple(size) == (cam.width, cam.height))
        # A whole image reads the whole light view, as it always did (a part of it, rendered
        # alone, may differ from the whole view's crop on a pixel of the shadow's edge).
        box = None if whole else self._light_region(camera_to_light, size, cam.width, cam.height)
        light = self.light_view_mask(cam, box)
        if box is not None:
            camera_to_light = np.array([[1.0, 0.0, -box[0]], [0.0, 1.0, -box[1]], [0.0, 0.0, 1.0]]) @ camera_to_light
        return cv2.warpPerspective(light, camera_to_light, size or (cam.width, cam.height),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)

    @staticmethod
    def _light_region(camera_to_light: np.ndarray, size: tuple[int, int], width: int, height: int
                      ) -> tuple[int, int, int, int] | None:
        """The part (x0, y0, x1, y1) of the light's view a region of ``size`` px maps into
        (its corners through the table-plane homography: the image of a rectangle of the
        plane is a convex quadrilateral), with LIGHT_REGION_MARGIN_PX; None (the whole
        view) if a corner's table point lies behind the light or nothing is left."""
        w, h = size
        corners = np.array([[-0.5, -0.5, 1.0], [w - 0.5, -0.5, 1.0], [-0.5, h - 0.5, 1.0], [w - 0.5, h - 0.5, 1.0]])
        p = corners @ camera_to_light.T
        if np.any(p[:, 2] <= 0.0):
            return None
        uv = p[:, :2] / p[:, 2:3]
        m = LIGHT_REGION_MARGIN_PX
        x0, y0 = max(int(np.floor(uv[:, 0].min())) - m, 0), max(int(np.floor(uv[:, 1].min())) - m, 0)
        x1, y1 = min(int(np.ceil(uv[:, 0].max())) + 1 + m, width), min(int(np.ceil(uv[:, 1].max())) + 1 + m, height)
        return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None
