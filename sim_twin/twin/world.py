"""The twin's physics world: one PyBullet client with the arm, its gripper, the table, the
object, the distractors and the two turret cameras, behind a small public API.

A :class:`World` owns its client (DIRECT mode, no global state: many worlds live side by
side) and serialises every use of it with :attr:`World.lock`. What lies outside the world
goes through this API:

* pose: :meth:`~World.set_joints` (the arm at commanded joints, at once),
  :meth:`~World.set_joint_offset`, :meth:`~World.place_object`,
  :meth:`~World.swap_object`; for a look that leaves no trace, :meth:`~World.object_at`
  and :meth:`~World.arm_at` put things back as they were;
* read: :attr:`~World.commanded_joints`, :meth:`~World.physical_joints`,
  :attr:`~World.joint_offsets`, :meth:`~World.link_pose`,
  :meth:`~World.gripper_position_mm`, :meth:`~World.object_position_mm`,
  :meth:`~World.finger_positions_mm`, :meth:`~World.object_held`,
  :meth:`~World.object_lifted`, and :meth:`~World.targets`: what the geometric cameras
  see of the marker and the object;
* render: :attr:`~World.cameras`, :meth:`~World.render`,
  :meth:`~World.render_with_segmentation`;
* step: :meth:`~World.step` advances the physics (pacing against :attr:`~World.clock`
  is the motions' business);

besides the world's settings and generators (``model``, ``scene``, ``clock``, ``rng``
for placements, ``noise_rng``, ``effects_seed``, ``fast_path``).

Object placement (:mod:`.placement`), ground truth (:mod:`.truth`) and the observers
(:mod:`.observer`) take a world and use only this API. :class:`~.twin.Twin` is the world
that also executes motions and scene events: a subclass, because a motion changes the
world's own state (set-points, commanded joints, stepping) and a new twin places its
object through :mod:`.placement`, which knows only the world. The cameras' poses, views
and images are the :class:`~.views.CameraRig`'s, and where a motion needs physics the
:class:`~.freespace.FreeSpace`'s: parts this world builds on its client, which ask it
for the object's body each time (a scene may swap its object).

The world distinguishes the *commanded* joints (what the controller counts and WH
reports) from the *physical* ones: a mechanical offset (:meth:`~World.set_joint_offset`,
the scene event ``joint.<name>+d``) is seen by the cameras and not by WH.

Ground truth (3-D positions, exact image projections, whether the object is held) is
for evaluation code only; the controller sees only :class:`~vision.observation.Observation`
objects.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import math
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

import numpy as np

from movemaster.arm import JointVector
from movemaster.clock import Clock, SimulatedClock
from movemaster.model import JOINT_NAMES, RobotModel, get_model
from vision.observation import TargetPoint

from . import distractors, urdf
from .bullet import bullet_client, muted, pb
from .cameras import FrameDraws, Rect, TwinCamera
from .freespace import MARGIN_MM, FreeSpace
from .scene import ObjectSpec, Scene, get_scene
from .views import DISTRACTOR_KEY, CameraRig, seeded

log = logging.getLogger(__name__)

#: Bodies whose centre lies this far above its resting height count as lifted (mm).
LIFTED_MM = 3.0
#: Torsional friction of finger pads and object [guess]: small, keeps a held cylinder
#: from spinning freely about the contact normal.
SPINNING_FRICTION = 0.002


_F = TypeVar("_F", bound=Callable[..., Any])


def _connect_direct() -> bullet_client.BulletClient:
    """A DIRECT-mode client. PyBullet's C code prints ``argv[0]=`` to standard output on
    connecting; that would break tools whose first output line matters (``rvm2
    virtual-port`` prints the device path), so the C-level stdout is muted meanwhile."""
    with muted(1):
        return bullet_client.BulletClient(connection_mode=pb.DIRECT)


def locked(fn: _F) -> _F:
    """Serialise calls on the world's PyBullet client (a real-clock emulator thread may
    move the arm while the main thread renders)."""

    @functools.wraps(fn)
    def wrapper(self: World, *args: Any, **kwargs: Any) -> Any:
        with self.lock:
            return fn(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


#: A newly placed object settles onto the table (its contact lifts it by the collision
#: margins) in this many physics steps (:meth:`World.place_object` steps them); no
#: motion skips the physics before.
OBJECT_SETTLE_STEPS = 64


class World:
    """The PyBullet world of one twin: its bodies, cameras and state. Use as a context
    manager (or :meth:`close` it).

    ``model``: a :class:`~movemaster.model.RobotModel`, a name or a TOML file (default the
    RV-M2); ``scene``: a :class:`~.scene.Scene` or a scene file (default the default
    scene); ``clock``: default a new simulated one; ``seed`` seeds placements, noise and
    image effects; ``render_table`` renders the table instead of painting it (default:
    the scene's ``paint_table``); ``fast_path`` and ``free_margin_mm``: where motions may
    skip the physics (:mod:`.freespace`)."""

    def __init__(
        self,
        model: RobotModel | str | Path | None = None,
        scene: Scene | str | Path | None = None,
        *,
        clock: Clock | None = None,
        seed: int | None = None,
        render_table: bool | None = None,
        fast_path: bool | None = None,
        free_margin_mm: float = MARGIN_MM,
    ) -> None:
        self.model = model if isinstance(model, RobotModel) else get_model(model)
        self.free_margin_mm = float(free_margin_mm)
        #: Physics steps stepped, and motion steps carried out kinematically instead.
        self.steps_stepped = 0
        self.steps_skipped = 0
        self._object_steps = 0  # physics steps since the object was placed
        self.scene = get_scene(scene)
        #: Whether motions (a :class:`~.twin.Twin`'s) move kinematically where nothing can
        #: touch (default: the scene's ``[physics] fast_path``).
        self.fast_path = self.scene.physics.fast_path if fast_path is None else bool(fast_path)
        #: The clock the world's motions are paced against and its views are timed by
        #: (shared with the arm and the observer).
        self.clock: Clock = clock if clock is not None else SimulatedClock()
        #: ``effects_seed`` seeds the image effects, frame drops and distractors (:func:`.views.seeded`).
        placement_seq, noise_seq, self.effects_seed = np.random.SeedSequence(seed).spawn(3)
        #: Object placements (seeded: the same seed gives the same placements).
        self.rng = np.random.default_rng(placement_seq)
        #: Image noise (pixel noise, geometric-mode noise without an observer's own rng),
        #: kept apart so that rendering does not change later placements.
        self.noise_rng = np.random.default_rng(noise_seq)
        #: Held while the PyBullet client is in use.
        self.lock = threading.RLock()
        ph = self.scene.physics
        self.dt = 1.0 / ph.rate_hz
        self.sim_time = 0.0

        self.client = _connect_direct()
        try:
            self._build(self.scene.render.paint_table if render_table is None else not render_table)
            self._after_build()
        except BaseException:
            self.close()
            raise

    def _build(self, paint_table: bool) -> None:
        c = self.client
        ph = self.scene.physics
        c.setGravity(0.0, 0.0, -ph.gravity_m_s2)
        c.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSolverIterations=ph.solver_iterations)
        self._load_bodies()
        self.distractors, self.distractor_ids = distractors.add(c, self.scene, seeded(self.effects_seed, DISTRACTOR_KEY))
        #: Where the arm may move without physics (closest-point queries; :mod:`.freespace`).
        self.free_space = FreeSpace(c, self.arm_id, self.arm_joints, self.finger_joints, lambda: self.object_id,
                                    lambda: (self.table_id, self.object_id, *self.distractor_ids),
                                    margin_mm=self.free_margin_mm)

        self._offsets = np.zeros(5)
        self._commanded: JointVector = tuple(float(v) for v in self.model.nest_joints_deg)  # type: ignore[assignment]
        self._finger_target = self.geometry.open_half_gap_mm * 1e-3
        self._finger_force = self._force_n(self.scene.gripper.default_force[1])
        self._grip_levels = tuple(self.scene.gripper.default_force)
        #: The two turret cameras and what they see.
        self.rig = CameraRig(self.client, self.scene, arm_id=self.arm_id, turret_link=self.turret_link,
                             tool_link=self.tool_link, object_id=lambda: self.object_id, table_id=self.table_id,
                             link_name=self.link_name, noise_rng=self.noise_rng, paint_table=paint_table,
                             effects_seed=self.effects_seed, distractor_ids=self.distractor_ids)
        self.set_joints(self._commanded)
        self._set_fingers(self._finger_target, reset=True)

    def _after_build(self) -> None:
        """Called once the bodies and cameras are built, the arm at nest with the fingers
        open; a subclass finishes its set-up here (a :class:`~.twin.Twin` places its
        object). The object stands where its body was loaded until placed."""

    def _load_bodies(self) -> None:
        c = self.client
        self.geometry = urdf.gripper_geometry(self.model, self.scene)
        self.arm_id, self.table_id, self.object_id = urdf.load_bodies(c, self.model, self.scene)
        self.joint_index: dict[str, int] = {}
        self.link_name: dict[int, str] = {-1: "base"}
        for j in range(c.getNumJoints(self.arm_id)):
            info = c.getJointInfo(self.arm_id, j)
            self.joint_index[info[1].decode()] = j
            self.link_name[j] = info[12].decode()
        self.arm_joints = [self.joint_index[n] for n in urdf.ARM_JOINTS]
        self.finger_joints = [self.joint_index[n] for n in urdf.FINGER_JOINTS]
        self.tool_link = self.joint_index["tool"]
        self.turret_link = self.joint_index["waist"]
        g = self.scene.gripper
        for j in self.finger_joints:
            c.changeDynamics(self.arm_id, j, lateralFriction=g.friction, spinningFriction=SPINNING_FRICTION)
        for j in self.arm_joints:
            c.changeDynamics(self.arm_id, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)
        self._object_dynamics(self.scene.object)
        c.changeDynamics(self.table_id, -1, lateralFriction=self.scene.table.friction)

    def _object_dynamics(self, spec: ObjectSpec) -> None:
        self.client.changeDynamics(self.object_id, -1, lateralFriction=spec.friction, spinningFriction=SPINNING_FRICTION,
                                   rollingFriction=0.0)

    # -- life cycle -------------------------------------------------------------------
    @locked
    def close(self) -> None:
        """Disconnect the physics client. Idempotent."""
        if getattr(self, "client", None) is not None:
            try:
                self.client.disconnect()
            except pb.error:  # already gone
                pass
            self.client = None  # type: ignore[assignment]

    def __enter__(self) -> World:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # -- joints: pose and read ----------------------------------------------------------
    @property
    def commanded_joints(self) -> JointVector:
        """The joints the controller believes in (degrees)."""
        return self._commanded

    @property
    def joint_offsets(self) -> tuple[float, ...]:
        """Mechanical offsets (physical minus commanded), degrees."""
        return tuple(float(v) for v in self._offsets)

    @locked
    def physical_joints(self) -> tuple[float, float, float, float, float]:
        """The simulated joint angles (degrees), as the physics engine has them."""
        states = self.client.getJointStates(self.arm_id, self.arm_joints)
        return tuple(math.degrees(s[0]) for s in states)  # type: ignore[return-value]

    def physical_radians(self, commanded: Sequence[float]) -> np.ndarray:
        """The physical joint angles (radians) of ``commanded`` degrees: plus the offsets."""
        return np.radians(np.asarray(commanded[:5], dtype=float) + self._offsets)

    @locked
    def set_joints(self, joints: Sequence[float]) -> None:
        """Put the arm at commanded ``joints`` instantly (NT's end state, test set-ups)."""
        q = self.physical_radians(joints)
        for j, v in zip(self.arm_joints, q):
            self.client.resetJointState(self.arm_id, j, float(v), 0.0)
        self._drive(q, np.zeros(5))
        self._commanded = tuple(float(v) for v in joints[:5])  # type: ignore[assignment]

    @locked
    def set_joint_offset(self, joint: str, degrees: float) -> None:
        """A mechanical offset of ``joint`` (a :data:`~movemaster.model.JOINT_NAMES` name):
        the physical arm jumps to the commanded joints plus the offsets, still."""
        self._offsets[JOINT_NAMES.index(joint)] = degrees
        self.set_joints(self._commanded)

    def _drive(self, q: np.ndarray, qd: np.ndarray) -> None:
        """The arm's motors toward set-point (q, qd), physical radians (lock held)."""
        ph = self.scene.physics
        self.client.setJointMotorControlArray(
            self.arm_id,
            self.arm_joints,
            pb.POSITION_CONTROL,
            targetPositions=np.asarray(q, dtype=float).tolist(),
            targetVelocities=np.asarray(qd, dtype=float).tolist(),
            forces=[ph.max_joint_torque_nm] * 5,
            positionGains=[ph.position_gain] * 5,
            velocityGains=[ph.velocity_gain] * 5,
        )

    # -- fingers ------------------------------------------------------------------------------
    def _force_n(self, level: int) -> float:
        """The fingers' force (N) at GP ``level``."""
        return max(level, 0) * self.scene.gripper.newton_per_level

    def _set_fingers(self, target_m: float, *, force: float | None = None, velocity: float | None = None,
                     reset: bool = False) -> None:
        """The finger motors toward ``target_m`` (lock held); ``reset``: the fingers there now."""
        self._finger_target = target_m
        if force is not None:
            self._finger_force = force
        for j in self.finger_joints:
            if reset:
                self.client.resetJointState(self.arm_id, j, target_m, 0.0)
            kwargs = {"maxVelocity": velocity} if velocity else {}
            self.client.setJointMotorControl2(self.arm_id, j, pb.POSITION_CONTROL, targetPosition=target_m,
                                              force=self._finger_force, **kwargs)

    @locked
    def finger_positions_mm(self) -> tuple[float, float]:
        """Distance of each finger's inner face from the gripper axis (mm)."""
        states = self.client.getJointStates(self.arm_id, self.finger_joints)
        return tuple(s[0] * 1e3 for s in states)  # type: ignore[return-value]

    # -- physics ------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` fixed steps (lock held; does not touch the clock)."""
        for _ in range(n):
            self.client.stepSimulation()
        self.sim_time += n * self.dt
        self.steps_stepped += n
        self._object_steps += n

    def _skip(self, n: int) -> None:
        """``n`` steps of a motion carried out kinematically: physics time passes unstepped."""
        self.sim_time += n * self.dt
        self.steps_skipped += n

    # -- the object ---------------------------------------------------------------------------
    @locked
    def place_object(self, x_mm: float, y_mm: float, yaw_deg: float = 0.0) -> None:
        """Stand the object upright at (x, y) on the table, at rest.

        PyBullet's contact then lifts it by the collision margins (~1 mm over the next
        ~60 steps): until it has had :data:`OBJECT_SETTLE_STEPS` of physics, every motion
        steps the physics, as it would without the fast path; :meth:`settle_object`
        settles it at once."""
        h = self.scene.object.height_mm
        q = self.client.getQuaternionFromEuler([0.0, 0.0, math.radians(yaw_deg)])
        self.client.resetBasePositionAndOrientation(self.object_id, [x_mm * 1e-3, y_mm * 1e-3, h / 2.0 * 1e-3], q)
        self.client.resetBaseVelocity(self.object_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        self._object_steps = 0

    @locked
    def settle_object(self) -> None:
        """Step the physics (off the clock, the arm holding still) until the placed object
        has settled onto the table (:data:`OBJECT_SETTLE_STEPS` since its placement), so
        that a look before any motion sees it where it will stay. A grasp campaign calls
        it before each grasp: once no grasp began with a gripper action (whose physics
        had settled it), the oracle's first look saw the object 1 mm off and its grasp
        point error went from 0.4 to 1.0 mm median."""
        if self._object_steps < OBJECT_SETTLE_STEPS:
            self.step(OBJECT_SETTLE_STEPS - self._object_steps)

    @locked
    def swap_object(self, spec: ObjectSpec) -> None:
        """Make ``spec`` the graspable object: PyBullet cannot reshape a body, so the
        present one is removed and ``spec``'s loaded (not placed: :meth:`place_object` it).
        The cameras, shadows and free-space checks ask for the object each time."""
        self.client.removeBody(self.object_id)
        self.object_id = urdf.load_object(self.client, spec)
        self._object_dynamics(spec)
        self.scene = dataclasses.replace(self.scene, object=spec)

    @contextlib.contextmanager
    def object_at(self, x_mm: float, y_mm: float) -> Iterator[None]:
        """Inside the block the object stands at (x, y) (:meth:`place_object`); after it,
        back where it stood, at rest and counted as newly placed."""
        with self.lock:
            saved = self.client.getBasePositionAndOrientation(self.object_id)
            self.place_object(x_mm, y_mm)
            try:
                yield
            finally:
                self.client.resetBasePositionAndOrientation(self.object_id, saved[0], saved[1])

    @contextlib.contextmanager
    def arm_at(self, commanded: Sequence[float]) -> Iterator[None]:
        """Inside the block the arm stands at ``commanded`` joints with the fingers open,
        joint states only (the motors keep their set-points); after it, arm and fingers
        are back as they were, velocities included."""
        with self.lock:
            joints = self.arm_joints + self.finger_joints
            saved = self.client.getJointStates(self.arm_id, joints)
            open_m = self.geometry.open_half_gap_mm * 1e-3
            for j, v in zip(joints, [*self.physical_radians(commanded), *[open_m] * len(self.finger_joints)]):
                self.client.resetJointState(self.arm_id, j, float(v), 0.0)
            try:
                yield
            finally:
                for j, st in zip(joints, saved):
                    self.client.resetJointState(self.arm_id, j, st[0], st[1])

    # -- read -------------------------------------------------------------------------------
    @locked
    def link_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position (mm) and 3x3 rotation of a link frame (joint name = child link)."""
        idx = -1 if name == "base" else self.joint_index[name]
        if idx == -1:
            pos, orn = self.client.getBasePositionAndOrientation(self.arm_id)
        else:
            st = self.client.getLinkState(self.arm_id, idx, computeForwardKinematics=True)
            pos, orn = st[4], st[5]
        rot = np.array(self.client.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.array(pos) * 1e3, rot

    @locked
    def gripper_position_mm(self) -> np.ndarray:
        """The marker centre (the physical tool point), mm."""
        return np.array(self.client.getLinkState(self.arm_id, self.tool_link, computeForwardKinematics=True)[4]) * 1e3

    @locked
    def object_position_mm(self) -> np.ndarray:
        """The object's centre, mm."""
        return np.array(self.client.getBasePositionAndOrientation(self.object_id)[0]) * 1e3

    @locked
    def object_held(self) -> bool:
        """True if both fingers touch the object and it is off the table."""
        c = self.client
        touching = all(c.getContactPoints(self.arm_id, self.object_id, j, -1) for j in self.finger_joints)
        off_table = not c.getContactPoints(self.object_id, self.table_id)
        return bool(touching and off_table)

    @locked
    def object_lifted(self) -> bool:
        """True if the object's centre is above its resting height by more than LIFTED_MM."""
        return bool(self.object_position_mm()[2] > self.scene.object.height_mm / 2.0 + LIFTED_MM)

    @locked
    def targets(self, *, noise_rng: np.random.Generator | None = None, margin_px: float = 0.0) -> tuple[TargetPoint, TargetPoint]:
        """What the geometric cameras see now of the gripper marker and the object centre:
        exact projections (plus noise drawn from ``noise_rng``), each valid if in front,
        inside the image by ``margin_px`` and not occluded."""
        return self.rig.targets(noise_rng=noise_rng, margin_px=margin_px)

    # -- render -------------------------------------------------------------------------------
    @property
    def cameras(self) -> list[TwinCamera]:
        """The two cameras at their present poses (after any view or render)."""
        return self.rig.cameras

    @locked
    def render(self, camera: int, *, noise: bool = True, window: Rect | None = None,
               draws: FrameDraws | None = None) -> np.ndarray:
        """A BGR uint8 image from camera 0 or 1: the whole image, or only its ``window``
        (x, y, w, h; see :meth:`TwinCamera.render`). ``draws``: the frame's random parts
        (:meth:`frame_draws`; default: drawn now)."""
        return self.rig.render(camera, noise, False, window=window, draws=draws)[0]

    @locked
    def frame_draws(self, camera: int, *, noise: bool = True) -> FrameDraws:
        """The random parts of camera ``camera``'s next frame, drawn now: a window and
        the whole image rendered with them are one frame."""
        return self.rig.draws(camera, noise)

    @locked
    def pose_key(self) -> tuple[float, ...]:
        """The arm's joint positions and the object's pose: while it is unchanged, a
        render shows the same scene."""
        joints = tuple(s[0] for s in self.client.getJointStates(self.arm_id, range(self.client.getNumJoints(self.arm_id))))
        pos, orn = self.client.getBasePositionAndOrientation(self.object_id)
        return joints + tuple(pos) + tuple(orn)

    @locked
    def render_with_segmentation(self, camera: int, *, noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(BGR image, segmentation mask: body + ((link + 1) << 24), -1 background)."""
        return self.rig.render(camera, noise, True)  # type: ignore[return-value]
