"""What the twin's two turret cameras see: :class:`CameraRig`.

The rig keeps the cameras on the turret link (their poses follow it), computes the
geometric view of the gripper marker and the object (exact projection with distortion,
field of view, one ray test per target for occlusion, optional noise) and renders images
with the painted-table trick: the table's look (flat, textured, shadowed) is
:mod:`.tabletop`'s, each camera's exposure, defocus and JPEG its :mod:`.sensor`'s. A
:class:`~sim_twin.twin.world.World` owns one rig, built on its PyBullet client, and
serialises the calls on it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from vision.observation import TargetPoint

from .cameras import FrameDraws, Rect, TwinCamera
from .lighting import TableShadow
from .scene import CameraSpec, Scene
from .sensor import CameraSensor
from .tabletop import TableLook

#: Where the table goes while a camera renders with the painted-table trick (m).
TABLE_AWAY_M = -1000.0
#: Keys of the generators spawned from the twin's effects seed (:func:`seeded`): camera
#: i's sensor is SENSOR_KEY + i, its frame drops DROP_KEY + i.
SENSOR_KEY, DROP_KEY, DISTRACTOR_KEY = 0, 2, 4


def seeded(seed: np.random.SeedSequence, key: int) -> np.random.Generator:
    """The generator of child ``key`` of ``seed``: the same whichever are made first."""
    return np.random.default_rng(np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, key)))


class CameraRig:
    """The two cameras on the turret of one twin's arm, and what they see.

    ``client`` is the world's BulletClient; ``object_id()`` the graspable object's body
    (asked each time: a scene may swap its object); ``link_name`` maps the arm's link
    indices to names (for occlusion reasons)."""

    def __init__(self, client: Any, scene: Scene, *, arm_id: int, turret_link: int, tool_link: int,
                 object_id: Callable[[], int], table_id: int, link_name: dict[int, str], noise_rng: np.random.Generator,
                 paint_table: bool, effects_seed: np.random.SeedSequence, distractor_ids: Sequence[int] = ()) -> None:
        self.client = client
        self.render_spec = scene.render
        self.noise_rng = noise_rng
        self.arm_id, self.object_id, self.table_id = arm_id, object_id, table_id
        self.distractor_ids = frozenset(distractor_ids)
        self.turret_link = turret_link
        self.link_name = link_name
        self.paint_table = paint_table
        if scene.table.texture != "none" and not paint_table:
            raise ValueError(f"{scene.origin}: the table's texture is painted: it needs the painted table (render_table=False)")
        shadow = TableShadow(client, scene.render, arm_id=arm_id, object_id=object_id) if paint_table else None
        self.table = TableLook(scene, shadow)
        self.sensors = [CameraSensor(scene.render, seeded(effects_seed, SENSOR_KEY + i)) for i in range(len(scene.cameras))]
        self.cameras = [TwinCamera(spec, scene.render, noise_rng) for spec in scene.cameras]
        self._turret_key: tuple | None = None
        #: Images the renderer drew and their pixels (a window's pinhole region), all cameras.
        self.images_rendered = 0
        self.pixels_rendered = 0
        # Hot PyBullet calls, bound once (BulletClient builds a partial on every lookup).
        self._get_link_state = client.getLinkState
        self._get_link_states = client.getLinkStates
        self._get_base_pose = client.getBasePositionAndOrientation
        self._ray_test_batch = client.rayTestBatch
        self._camera_links = [turret_link, tool_link]
        self._get_aabb = client.getAABB
        self._arm_links = list(range(-1, client.getNumJoints(arm_id)))

    def set_scene(self, scene: Scene) -> None:
        """New lighting or image effects (a light or render event)."""
        self.render_spec = scene.render
        for cam in self.cameras:
            cam.set_render(scene.render)
        for sensor in self.sensors:
            sensor.set_render(scene.render)
        self.table.set_scene(scene)

    def replace_camera(self, index: int, spec: CameraSpec) -> None:
        """Camera ``index`` gets a new spec (a camera event); it is re-posed on next use."""
        self.cameras[index] = TwinCamera(spec, self.render_spec, self.noise_rng)
        self._turret_key = None

    def update(self, turret_state: Sequence[Any] | None = None) -> None:
        """Move the cameras with the turret (only if the turret link moved)."""
        st = turret_state if turret_state is not None else self._get_link_state(self.arm_id, self.turret_link, 0, 1)
        key = (st[4], st[5])
        if key == self._turret_key:
            return
        rot = np.array(self.client.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        pos = np.array(st[4])
        for cam in self.cameras:
            cam.set_turret_pose(pos, rot)
        self._turret_key = key

    def targets(self, *, noise_rng: np.random.Generator | None = None, margin_px: float = 0.0) -> tuple[TargetPoint, TargetPoint]:
        """Gripper marker and object centre in both cameras (geometric mode): exact
        projection (plus noise with ``noise_rng``), field-of-view and ray-test occlusion."""
        turret, tool = self._get_link_states(self.arm_id, self._camera_links, 0, 1)
        self.update(turret)
        g = tool[4]
        object_id = self.object_id()
        o = self._get_base_pose(object_id)[0]
        pts = np.array([g, o])
        c0, c1 = (tuple(cam.centre) for cam in self.cameras)
        hits = self._ray_test_batch([c0, c0, c1, c1], [g, o, g, o])
        noise = None
        if noise_rng is not None:
            noise = noise_rng.standard_normal((2, 2, 2))
        cols: list[list[tuple[tuple[float, float] | None, str]]] = [[], []]
        for ci, cam in enumerate(self.cameras):
            uv = cam.project(pts)
            why = cam.visibility(pts, uv, margin_px=margin_px)
            if noise is not None and cam.spec.noise_px > 0.0:
                uv = uv + cam.spec.noise_px * noise[ci]
            for ti in (0, 1):
                hit = hits[2 * ci + ti]
                reason = why[ti]
                if not reason and hit[0] >= 0 and not (ti == 1 and hit[0] == object_id):
                    reason = f"occluded by the {self.body_name(hit[0], hit[1])}"
                cols[ti].append((None, reason) if reason else ((float(uv[ti, 0]), float(uv[ti, 1])), ""))
        (ga, gra), (gb, grb) = cols[0]
        (oa, ora), (ob, orb) = cols[1]
        return TargetPoint((ga, gb), (gra, grb)), TargetPoint((oa, ob), (ora, orb))

    def body_name(self, body: int, link: int) -> str:
        if body == self.arm_id:
            return self.link_name.get(link, f"link {link}")
        if body == self.object_id():
            return "object"
        if body == self.table_id:
            return "table"
        if body in self.distractor_ids:
            return "distractor"
        return f"body {body}"

    def reach(self) -> tuple[float, float]:
        """The lowest and highest z (m) of the bodies the cameras render (the table,
        painted or not, aside): what a window's shadow pass must cover
        (:meth:`TwinCamera._light_box`)."""
        boxes = [self._get_aabb(self.arm_id, link) for link in self._arm_links]
        boxes += [self._get_aabb(body) for body in (self.object_id(), *self.distractor_ids)]
        return min(b[0][2] for b in boxes), max(b[1][2] for b in boxes)

    def _sensor(self, camera: int) -> CameraSensor | None:
        return self.sensors[camera] if self.sensors[camera].active else None

    def draws(self, camera: int, noise: bool) -> FrameDraws:
        """The random parts of camera ``camera``'s next frame (:meth:`TwinCamera.draws`)."""
        return self.cameras[camera].draws(self._sensor(camera), noise=noise, rng=self.noise_rng)

    def render(self, camera: int, noise: bool, segmentation: bool, *, window: Rect | None = None,
               draws: FrameDraws | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(BGR image, segmentation or None) from camera 0 or 1: the whole image, or its
        ``window`` (x, y, w, h); ``draws``: the frame's random parts (default: drawn now)."""
        self.update()
        cam = self.cameras[camera]
        sensor = self._sensor(camera)
        reach = self.reach() if (window is not None and self.render_spec.shadows) else None
        kw: dict[str, Any] = dict(noise=noise, rng=self.noise_rng, segmentation=segmentation, sensor=sensor, window=window,
                                  draws=draws, reach=reach)
        self.images_rendered += 1
        if not self.paint_table:
            out = cam.render(self.client, **kw)
            self.pixels_rendered += cam.last_render_px
            return out
        # Speed trick (measured-pitfalls.md): the table covers most pixels and the
        # renderer's cost is per pixel; take it out of view, paint it into the background
        # instead (its flat colour, or its texture and shadow). No physics step happens
        # in between.
        pos, orn = self._get_base_pose(self.table_id)
        self.client.resetBasePositionAndOrientation(self.table_id, [pos[0], pos[1], TABLE_AWAY_M], orn)
        try:
            out = cam.render(self.client, paint=self.table.paint, **kw)
            self.pixels_rendered += cam.last_render_px
            return out
        finally:
            self.client.resetBasePositionAndOrientation(self.table_id, pos, orn)
