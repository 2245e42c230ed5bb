"""The PyBullet twin: the arm, its gripper, the table, the object and two turret cameras.

One :class:`Twin` owns one PyBullet client in DIRECT mode (no global state, many twins
can live side by side). Joint moves are executed physically: position control on
trapezoidal set-points generated here (PyBullet ignores URDF velocity limits), so a move
takes its ``RobotModel.move_duration`` in simulated physics time. The gripper closes on
the object through contact and friction; a lifted object comes up with the gripper.

Physics only where it matters: where a motion (or a gripper action) keeps the arm, its
gripper and fingers at least a margin away from every other body and the world is at
rest (:mod:`.freespace`, closest-point queries along the path), the arm follows its
set-points kinematically (joint states set, no dynamics stepped: at the pacing rate
when somebody paces the motion against a clock, else once at its end); the physics
steps only where contact can happen (the descent onto the object, closing, lifting,
putting down, any path that comes near a body), and under constant set-points (fingers
closed on the object, a motion's settle) only until everything is at rest, after which
stepping on would change nothing. A motion's duration, end pose and
:attr:`Twin.sim_time` are the same either way. The fast path is a setting: the scene's
``[physics] fast_path = false``, or ``Twin(fast_path=False)``, steps every motion.

The twin distinguishes the *commanded* joints (what the controller counts and WH reports)
from the *physical* ones: a scene event ``joint.<name>+d`` adds a mechanical offset, which
the cameras see and WH does not.

Ground truth (3-D positions, exact image projections, whether the object is held) is
available only here, through :meth:`Twin.ground_truth` and friends, for evaluation code;
the controller sees only :class:`~vision.observation.Observation` objects.

Parts live in their own modules: the cameras' view and rendering in :mod:`.views`,
ground truth in :mod:`.truth`, object placement in :mod:`.placement`, the scene file in
:mod:`.scene`, its events in :mod:`.events` and what they change in :mod:`.changes`,
the motions' set-points in :mod:`.paths` and where they need physics in
:mod:`.freespace`; :class:`Twin` delegates to them.
What stays here (about 700 lines, over the project's 500) is the one PyBullet client's
state and what must change it together: building the bodies, executing a motion (set-
points, stepping or kinematic following, the gripper's contact), the joint offsets and
the events that touch several parts at once; split further, each part would reach into
the others' client state.

Fidelity gaps (what a real RV-M2 with two cameras does and the twin does not):

* Kinematics are the model's exactly: no link-length errors, backlash, joint compliance
  or payload sag unless a ``joint.*`` offset event adds one. Link shapes, masses and
  inertias are rough stand-ins; the motors track set-points to ~0.001 deg.
* Motion profiles are the emulator's synchronised trapezoids (a quarter of the time in
  each ramp), not the drive unit's own; DW is joint-interpolated, DS and MS follow the
  drive unit's waypoints 5 mm apart on the line, blended into one motion.
* Self-collision is off; collisions with the table and object are physical, but a crash
  raises no error mode I. Physics runs only during motions and gripper actions (the
  world is frozen between them), and with the fast path only where contact can happen:
  an object still rocking or rolling with nothing near it is frozen meanwhile.
* The gripper is two parallel prismatic fingers with friction; GP levels map to newtons
  by a guessed factor; the real hand's linkage and compliance are not modelled.
* Cameras are pinholes with OpenCV distortion and noise; lab effects (soft shadows,
  exposure drift, defocus, JPEG, texture, distractors, dropped frames) are scene options;
  no motion blur, rolling shutter or white-balance drift; the camera bodies are invisible.
* Geometric mode judges occlusion with one ray to each target's centre: a partly hidden
  marker (a finger across it) stays valid there; the rendered images show it.
* TL changes only the controller's kinematics, not the hand. NT on ``TwinArm`` is a
  joint move to the nest at the current speed (the real search for the origin switches
  takes its own time); ``TwinBackend`` places the arm at the nest instantly.
* The default scene is designed for the RV-M2: with an RV-M1 the upper arm enters the
  camera views at some grasp poses.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

import numpy as np
import pybullet as pb
from pybullet_utils import bullet_client

from movemaster.arm import JointVector
from movemaster.clock import Clock, SimulatedClock
from movemaster.model import JOINT_NAMES, RobotModel, get_model
from vision.observation import Observation

from . import distractors, placement, truth, urdf
from .cameras import TwinCamera
from .changes import apply_camera_event, apply_scene_event
from .events import SCENE_TARGETS, Event, events_due
from .freespace import MARGIN_MM, FreeSpace
from .paths import FingerPath, JointPath, steps_for
from .scene import Scene, get_scene
from .truth import GroundTruth
from .views import DISTRACTOR_KEY, CameraRig, seeded

log = logging.getLogger(__name__)

#: Bodies whose centre lies this far above its resting height count as lifted (mm).
LIFTED_MM = 3.0
#: Torsional friction of finger pads and object [guess]: small, keeps a held cylinder
#: from spinning freely about the contact normal.
SPINNING_FRICTION = 0.002
#: The fingers cover their travel in this fraction of the gripper time [guess].
FINGER_TRAVEL_FRACTION = 0.8
#: GP level 0 still moves the fingers: the least force used (level).
MIN_GRIP_LEVEL = 1
#: How often (simulated Hz) a move or gripper action calls its pacing callback.
PACE_HZ = 60.0
#: While the physics steps, every this many steps the twin asks whether the rest of
#: the motion is free (a released object at rest, the fingers clear of it).
FREE_CHECK_STEPS = 12
#: Under constant set-points (a gripper holding its target, a motion's settle) the twin
#: asks this often whether everything has come to rest: then the rest passes unstepped.
STEADY_CHECK_STEPS = 6
#: A newly placed object settles onto the table (its contact lifts it by the collision
#: margins) in this many physics steps; no motion skips the physics before.
OBJECT_SETTLE_STEPS = 64


_F = TypeVar("_F", bound=Callable[..., Any])


def _connect_direct() -> bullet_client.BulletClient:
    """A DIRECT-mode client. PyBullet's C code prints ``argv[0]=`` to standard output on
    connecting; that would break tools whose first output line matters (``rvm2
    virtual-port`` prints the device path), so the C-level stdout is muted meanwhile."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable stdout: nothing to protect
        return bullet_client.BulletClient(connection_mode=pb.DIRECT)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            try:
                return bullet_client.BulletClient(connection_mode=pb.DIRECT)
            finally:
                os.dup2(saved, 1)
    finally:
        os.close(saved)


def _locked(fn: _F) -> _F:
    """Serialise calls on the twin's PyBullet client (a real-clock emulator thread may
    move the arm while the main thread renders)."""

    @functools.wraps(fn)
    def wrapper(self: Twin, *args: Any, **kwargs: Any) -> Any:
        with self.lock:
            return fn(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


class Twin:
    """A simulated Movemaster in PyBullet with its scene. Use as a context manager."""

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
        #: Move kinematically where nothing can touch (default: the scene's ``[physics] fast_path``).
        self.fast_path = self.scene.physics.fast_path if fast_path is None else bool(fast_path)
        #: The clock the twin's motions are paced against (shared with the arm/observer).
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
        except BaseException:
            self.close()
            raise
        log.debug("twin of the %s ready (scene %s)", self.model.name, self.scene.origin)

    def _build(self, paint_table: bool) -> None:
        c = self.client
        ph = self.scene.physics
        c.setGravity(0.0, 0.0, -ph.gravity_m_s2)
        c.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSolverIterations=ph.solver_iterations)
        self._load_bodies()
        self.distractors, self.distractor_ids = distractors.add(c, self.scene, seeded(self.effects_seed, DISTRACTOR_KEY))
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
        if self.scene.object.position_mm is not None:
            self.place_object(*self.scene.object.position_mm)
        else:
            self.place_object_random()

    # -- set-up -----------------------------------------------------------------------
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
        o = self.scene.object
        c.changeDynamics(self.object_id, -1, lateralFriction=o.friction, spinningFriction=SPINNING_FRICTION, rollingFriction=0.0)
        c.changeDynamics(self.table_id, -1, lateralFriction=self.scene.table.friction)

    # -- life cycle -------------------------------------------------------------------
    @_locked
    def close(self) -> None:
        """Disconnect the physics client. Idempotent."""
        if getattr(self, "client", None) is not None:
            try:
                self.client.disconnect()
            except pb.error:  # already gone
                pass
            self.client = None  # type: ignore[assignment]

    def __enter__(self) -> Twin:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # -- joints -------------------------------------------------------------------------
    @property
    def commanded_joints(self) -> JointVector:
        """The joints the controller believes in (degrees)."""
        return self._commanded

    @property
    def joint_offsets(self) -> tuple[float, ...]:
        """Mechanical offsets (physical minus commanded), degrees."""
        return tuple(float(v) for v in self._offsets)

    @_locked
    def physical_joints(self) -> tuple[float, float, float, float, float]:
        """The simulated joint angles (degrees), as the physics engine has them."""
        states = self.client.getJointStates(self.arm_id, self.arm_joints)
        return tuple(math.degrees(s[0]) for s in states)  # type: ignore[return-value]

    def physical_radians(self, commanded: Sequence[float]) -> np.ndarray:
        """The physical joint angles (radians) of ``commanded`` degrees: plus the offsets."""
        return np.radians(np.asarray(commanded[:5], dtype=float) + self._offsets)

    @_locked
    def set_joints(self, joints: Sequence[float]) -> None:
        """Put the arm at commanded ``joints`` instantly (NT's end state, test set-ups)."""
        q = self.physical_radians(joints)
        for j, v in zip(self.arm_joints, q):
            self.client.resetJointState(self.arm_id, j, float(v), 0.0)
        self._drive(q, np.zeros(5))
        self._commanded = tuple(float(v) for v in joints[:5])  # type: ignore[assignment]

    def _drive(self, q: np.ndarray, qd: np.ndarray) -> None:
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

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` fixed steps (does not touch the clock)."""
        for _ in range(n):
            self.client.stepSimulation()
        self.sim_time += n * self.dt
        self.steps_stepped += n
        self._object_steps += n

    def _skip(self, n: int) -> None:
        """``n`` steps of a motion carried out kinematically: physics time passes unstepped."""
        self.sim_time += n * self.dt
        self.steps_skipped += n

    def _pace_every(self) -> int:
        return max(1, int(round(self.scene.physics.rate_hz / PACE_HZ)))

    def _set_arm_state(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        vel = [[0.0]] * 5 if qd is None else [[float(v)] for v in qd]
        self.client.resetJointStatesMultiDof(self.arm_id, self.arm_joints, [[float(v)] for v in q], targetVelocities=vel)

    def _set_finger_state(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        vel = [[0.0]] * len(q) if qd is None else [[float(v)] for v in qd]
        self.client.resetJointStatesMultiDof(self.arm_id, self.finger_joints, [[float(v)] for v in q], targetVelocities=vel)

    def move(
        self,
        start: Sequence[float],
        target: Sequence[float],
        duration: float,
        *,
        pace: Callable[[float], None] | None = None,
    ) -> None:
        """Execute a synchronised trapezoidal joint move (commanded degrees).

        ``pace(t)`` is called every few steps with the move's elapsed simulated time
        (clock pacing is the caller's business); the move ends with a short settle."""
        self.move_path([start, target], duration, pace=pace)

    def move_path(
        self,
        waypoints: Sequence[Sequence[float]],
        duration: float,
        *,
        weights: Sequence[float] | None = None,
        pace: Callable[[float], None] | None = None,
    ) -> None:
        """One motion through joint ``waypoints`` (commanded degrees; the first is the
        start) in ``duration`` seconds: set-points along the polyline in joint space with
        one trapezoidal profile over it, segment i taking ``weights[i]`` of the path
        (default: equal shares), no stop at the waypoints. Where the path is free
        (module docstring) the arm follows the set-points kinematically, elsewhere
        physically; ``pace(t)`` as for :meth:`move`."""
        start, target = waypoints[0], waypoints[-1]
        if np.any(np.abs(np.radians(np.asarray(start[:5], float)) - np.radians(np.asarray(self._commanded, float))) > 1e-6):
            log.debug("move starts at %s, the twin was commanded %s", tuple(start), self._commanded)
        path = JointPath(np.array([self.physical_radians(w) for w in waypoints]), duration, weights, self.free_space.lever)
        n = steps_for(duration, self.dt)
        every = self._pace_every()
        k = 0
        if self.fast_path:
            with self.lock:
                k = self._free_steps(path, n)
        if k > 0:
            self._follow(path, 0, k, n, every, pace)
        if k == n:
            self._end_kinematic(path.points[-1], target)
            return
        with self.lock:
            if k > 0:  # physics from here on: the arm moving on its set-point
                self._set_arm_state(*path.setpoint(k * self.dt))
        first = k + 1
        times = np.minimum(np.arange(first, n + 1) * self.dt, duration)
        qs, qds = path.setpoints(times)
        for k in range(first, n + 1):
            t = float(times[k - first])
            q, qd = qs[k - first], qds[k - first]
            with self.lock:
                self._drive(q, qd)
                self.step()
            if pace is not None and (k % every == 0 or k == n):
                pace(t)
            if self.fast_path and k % FREE_CHECK_STEPS == 0 and k < n:
                with self.lock:
                    free = self._at_rest(q, qd) and self.free_space.free_until(path, path.fraction(t)) >= path.end
                if free:
                    self._follow(path, k, n, n, every, pace)
                    self._end_kinematic(path.points[-1], target)
                    return
        with self.lock:
            self._drive(path.points[-1], np.zeros(5))
            self._commanded = tuple(float(v) for v in target[:5])  # type: ignore[assignment]
            self._settle_until_still(self._settle_steps())

    def _settle_until_still(self, steps: int) -> None:
        """``steps`` physics steps under constant set-points (lock held), fewer with the
        fast path: once nothing moves (:meth:`_at_rest`) stepping on would change nothing,
        and the rest of them pass unstepped."""
        done = 0
        while done < steps:
            chunk = min(STEADY_CHECK_STEPS, steps - done)
            self.step(chunk)
            done += chunk
            if self.fast_path and done < steps and self._at_rest(self.physical_radians(self._commanded)):
                self._skip(steps - done)
                return

    def _at_rest(self, q: np.ndarray, qd: np.ndarray | None = None, *, fingers: bool = True) -> bool:
        """The world at rest for a kinematic motion from arm state (q, qd) (lock held):
        the object settled since its placement and still, the fingers still (unless a
        gripper action moves them), the arm on its set-point."""
        return self._object_steps >= OBJECT_SETTLE_STEPS and self.free_space.at_rest(q, qd, fingers=fingers)

    def _free_steps(self, path: JointPath, n: int) -> int:
        """How many of the ``n`` steps from the start may run kinematically (lock held)."""
        if not self._at_rest(path.points[0]):
            return 0
        f = self.free_space.free_until(path)
        return n if f >= path.end else path.last_step_before(f, self.dt, n)

    def _follow(self, path: JointPath, k0: int, k1: int, n: int, every: int, pace: Callable[[float], None] | None) -> None:
        """Steps k0+1 .. k1 of a motion kinematically: the arm set to its set-points at
        each pacing tick (nothing in between when nobody paces)."""
        if pace is not None:
            for k in range(k0 + 1, k1 + 1):
                if k % every == 0 or k == n:
                    t = min(k * self.dt, path.duration)
                    with self.lock:
                        self._set_arm_state(*path.setpoint(t))
                    pace(t)
        with self.lock:
            self._skip(k1 - k0)

    def _end_kinematic(self, q_end: np.ndarray, target: Sequence[float]) -> None:
        """A motion that ended kinematically: at its target, still, its settle not stepped."""
        with self.lock:
            self._set_arm_state(q_end)
            self._drive(q_end, np.zeros(5))
            self._commanded = tuple(float(v) for v in target[:5])  # type: ignore[assignment]
            self._skip(self._settle_steps())

    def _settle_steps(self, seconds: float | None = None) -> int:
        s = self.scene.physics.settle_s if seconds is None else seconds
        return max(0, int(round(s / self.dt)))

    @_locked
    def settle(self, seconds: float | None = None) -> None:
        """Let the physics run with the current set-points (not counted on the clock)."""
        self.step(self._settle_steps(seconds))

    # -- gripper ---------------------------------------------------------------------------
    def _force_n(self, level: int) -> float:
        return max(level, 0) * self.scene.gripper.newton_per_level

    @_locked
    def set_grip_force(self, start: int, retained: int, start_time: int) -> None:
        """GP levels: start force while closing (for ``start_time`` units), then retained."""
        self._grip_levels = (int(start), int(retained), int(start_time))

    def _set_fingers(self, target_m: float, *, force: float | None = None, velocity: float | None = None,
                     reset: bool = False) -> None:
        self._finger_target = target_m
        if force is not None:
            self._finger_force = force
        for j in self.finger_joints:
            if reset:
                self.client.resetJointState(self.arm_id, j, target_m, 0.0)
            kwargs = {"maxVelocity": velocity} if velocity else {}
            self.client.setJointMotorControl2(self.arm_id, j, pb.POSITION_CONTROL, targetPosition=target_m,
                                              force=self._finger_force, **kwargs)

    def gripper(self, open_: bool, duration: float | None = None, *, pace: Callable[[float], None] | None = None) -> None:
        """Open or close the fingers over ``duration`` s (default: the model's gripper time).

        Where the fingers' travel is free (nothing within the margin, the world at rest)
        they follow it kinematically; from where they could touch something, physically."""
        d = self.model.gripper_seconds if duration is None else duration
        gg = self.geometry
        travel = (gg.open_half_gap_mm - gg.closed_half_gap_mm) * 1e-3
        target = (gg.open_half_gap_mm if open_ else gg.closed_half_gap_mm) * 1e-3
        start_level, retained_level, start_units = self._grip_levels
        force = self._force_n(retained_level if open_ else start_level)
        velocity = travel / max(FINGER_TRAVEL_FRACTION * d, self.dt)  # the fingers really move
        retained = max(self._force_n(retained_level), self._force_n(MIN_GRIP_LEVEL))
        hold_after = 0 if open_ else start_units * self.scene.gripper.start_time_unit_s
        hold = int(round((hold_after - d) / self.dt)) if hold_after > d else 0
        n = max(1, int(round(d / self.dt)))
        every = self._pace_every()
        with self.lock:
            self._set_fingers(target, force=max(force, self._force_n(MIN_GRIP_LEVEL)), velocity=velocity)
            fingers = FingerPath(self._finger_joint_positions(), target, velocity, self.finger_joints)
            k = self._free_finger_steps(fingers, n) if self.fast_path else 0
        if k > 0:
            self._follow_fingers(fingers, 0, 0, k, n, every, pace)
        if k == n:
            self._end_fingers_kinematic(target, open_, retained, velocity, hold)
            return
        with self.lock:
            if k > 0:  # physics from here on: the fingers moving at their speed
                self._set_finger_state(fingers.at(k * self.dt), fingers.velocity(k * self.dt))
        for k in range(k + 1, n + 1):  # noqa: B020 - the physics goes on from the kinematic part's end
            with self.lock:
                self.step()
            if pace is not None and (k % every == 0 or k == n):
                pace(k * self.dt)
            if self.fast_path and k % FREE_CHECK_STEPS == 0 and k < n:
                with self.lock:
                    rest = FingerPath(self._finger_joint_positions(), target, velocity, self.finger_joints)
                    free = (self._at_rest(self.physical_radians(self._commanded), fingers=False)
                            and self.free_space.free_until(rest) >= rest.end)
                if free:
                    self._follow_fingers(rest, k, k, n, n, every, pace)
                    self._end_fingers_kinematic(target, open_, retained, velocity, hold)
                    return
            if self.fast_path and k % STEADY_CHECK_STEPS == 0 and k < n:
                with self.lock:
                    still = self._at_rest(self.physical_radians(self._commanded))
                if still:  # closed on the object and at rest: the rest of the action changes nothing
                    self._pass_still(k, n, every, pace)
                    break
        with self.lock:
            if not open_:
                self._settle_until_still(hold)
                self._set_fingers(target, force=retained, velocity=velocity)
            self._settle_until_still(self._settle_steps())

    def _finger_joint_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self.client.getJointStates(self.arm_id, self.finger_joints)])

    def _free_finger_steps(self, fingers: FingerPath, n: int) -> int:
        """How many of the gripper action's ``n`` steps may run kinematically (lock held)."""
        if not self._at_rest(self.physical_radians(self._commanded)):
            return 0
        t = self.free_space.free_until(fingers)
        return n if t >= fingers.end else min(n, int(math.floor(t / self.dt + 1e-9)))

    def _follow_fingers(self, fingers: FingerPath, t0_step: int, k0: int, k1: int, n: int, every: int,
                        pace: Callable[[float], None] | None) -> None:
        """Steps k0+1 .. k1 of a gripper action kinematically, along ``fingers`` (which
        starts at step ``t0_step``)."""
        if pace is not None:
            for k in range(k0 + 1, k1 + 1):
                if k % every == 0 or k == n:
                    t = (k - t0_step) * self.dt
                    with self.lock:
                        self._set_finger_state(fingers.at(t), fingers.velocity(t))
                    pace(k * self.dt)
        with self.lock:
            self._skip(k1 - k0)

    def _pass_still(self, k0: int, n: int, every: int, pace: Callable[[float], None] | None) -> None:
        """Steps k0+1 .. n of a gripper action with everything at rest: nothing to set,
        the pacing ticks still come."""
        if pace is not None:
            for k in range(k0 + 1, n + 1):
                if k % every == 0 or k == n:
                    pace(k * self.dt)
        with self.lock:
            self._skip(n - k0)

    def _end_fingers_kinematic(self, target: float, open_: bool, retained: float, velocity: float, hold: int) -> None:
        with self.lock:
            self._set_finger_state(np.full(len(self.finger_joints), target))
            if not open_:
                self._set_fingers(target, force=retained, velocity=velocity)
            self._skip(hold + self._settle_steps())

    @_locked
    def finger_positions_mm(self) -> tuple[float, float]:
        """Distance of each finger's inner face from the gripper axis (mm)."""
        states = self.client.getJointStates(self.arm_id, self.finger_joints)
        return tuple(s[0] * 1e3 for s in states)  # type: ignore[return-value]

    # -- object -------------------------------------------------------------------------------
    @_locked
    def place_object(self, x_mm: float, y_mm: float, yaw_deg: float = 0.0) -> None:
        """Stand the object upright at (x, y) on the table, at rest.

        PyBullet's contact then lifts it by the collision margins (~1 mm over the next
        ~60 steps): until it has had :data:`OBJECT_SETTLE_STEPS` of physics, every
        motion steps the physics, as it would without the fast path."""
        h = self.scene.object.height_mm
        q = self.client.getQuaternionFromEuler([0.0, 0.0, math.radians(yaw_deg)])
        self.client.resetBasePositionAndOrientation(self.object_id, [x_mm * 1e-3, y_mm * 1e-3, h / 2.0 * 1e-3], q)
        self.client.resetBaseVelocity(self.object_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        self._object_steps = 0

    def grasp_height_mm(self) -> float:
        """Tool-point height of a grasp: the object's top plus the clearance."""
        return placement.grasp_height_mm(self.scene)

    def hover_height_mm(self) -> float:
        """Tool-point height of the hover pose above the object."""
        return placement.hover_height_mm(self.scene)

    def vertical_ik(self, x_mm: float, y_mm: float, z_mm: float, margin_deg: float | None = None) -> tuple[float, ...] | None:
        """Commanded joints of a vertical gripper at (x, y, z), None if out of reach or
        closer than ``margin_deg`` (default: the model's margin) to a joint limit."""
        return placement.vertical_ik(self.model, x_mm, y_mm, z_mm, margin_deg)

    @_locked
    def placement_problem(self, x_mm: float, y_mm: float) -> str:
        """Why the object may not go to (x, y): "" if it is reachable at grasp and hover
        height and seen by both cameras now and with the gripper hovering above it."""
        return placement.placement_problem(self, x_mm, y_mm)

    @_locked
    def random_object_position(self, rng: np.random.Generator | None = None) -> tuple[float, float]:
        """A random (x, y) in the scene's placement region around the turret's present
        direction that passes :meth:`placement_problem`; seeded by the twin's rng."""
        return placement.random_object_position(self, rng)

    @_locked
    def place_object_random(self, rng: np.random.Generator | None = None) -> tuple[float, float]:
        """Place the object at :meth:`random_object_position`; returns (x, y) in mm."""
        return placement.place_object_random(self, rng)

    # -- state and ground truth ------------------------------------------------------------------------------
    @_locked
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

    @_locked
    def gripper_position_mm(self) -> np.ndarray:
        """The marker centre (the physical tool point), mm."""
        return np.array(self.client.getLinkState(self.arm_id, self.tool_link, computeForwardKinematics=True)[4]) * 1e3

    @_locked
    def object_position_mm(self) -> np.ndarray:
        """The object's centre, mm."""
        return np.array(self.client.getBasePositionAndOrientation(self.object_id)[0]) * 1e3

    @_locked
    def object_held(self) -> bool:
        """True if both fingers touch the object and it is off the table."""
        c = self.client
        touching = all(c.getContactPoints(self.arm_id, self.object_id, j, -1) for j in self.finger_joints)
        off_table = not c.getContactPoints(self.object_id, self.table_id)
        return bool(touching and off_table)

    @_locked
    def object_lifted(self) -> bool:
        """True if the object's centre is above its resting height by more than LIFTED_MM."""
        return bool(self.object_position_mm()[2] > self.scene.object.height_mm / 2.0 + LIFTED_MM)

    @_locked
    def ground_truth(self) -> GroundTruth:
        """Exact positions and projections now (for evaluation only; :mod:`.truth`)."""
        return truth.ground_truth(self)

    # -- cameras ------------------------------------------------------------------------------------
    @property
    def cameras(self) -> list[TwinCamera]:
        """The two cameras at their present poses (after any view or render)."""
        return self.rig.cameras

    @_locked
    def observe_geometric(self, rng: np.random.Generator | None = None, *, timestamp: float | None = None) -> Observation:
        """An :class:`Observation` from the geometric cameras with their noise (no clock
        change; :class:`~sim_twin.twin.observer.GeometricObserver` adds frame time)."""
        grip, obj = self.rig.targets(noise_rng=rng if rng is not None else self.noise_rng)
        t = self.clock.now() if timestamp is None else timestamp
        cam = self.cameras[0]
        return Observation(grip, obj, (t, t), (cam.width, cam.height), {"source": "twin-geometric"})

    @_locked
    def render(self, camera: int, *, noise: bool = True) -> np.ndarray:
        """A BGR uint8 image from camera 0 or 1."""
        return self.rig.render(camera, noise, False)[0]

    @_locked
    def render_with_segmentation(self, camera: int, *, noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(BGR image, segmentation mask: body + ((link + 1) << 24), -1 background)."""
        return self.rig.render(camera, noise, True)  # type: ignore[return-value]

    # -- scene events ---------------------------------------------------------------------------------
    @_locked
    def apply_event(self, event: Event | str) -> None:
        """Apply a scene change now (an :class:`~.events.Event`: camera, joint, object, lab)."""
        ev = Event.parse(event) if isinstance(event, str) else event
        ev.validate()
        if ev.target == "object":
            self.place_object_random()
        elif ev.target == "joint":
            i = JOINT_NAMES.index(ev.field)
            self._offsets[i] = ev.apply_to(float(self._offsets[i]))
            q = self.physical_radians(self._commanded)
            for j, v in zip(self.arm_joints, q):
                self.client.resetJointState(self.arm_id, j, float(v), 0.0)
            self._drive(q, np.zeros(5))
        elif ev.target in SCENE_TARGETS:
            self.scene = apply_scene_event(self.scene, ev)
            self.rig.set_scene(self.scene)
        else:
            idx = self.scene.camera_index(ev.target)
            spec = apply_camera_event(self.scene.cameras[idx], ev)
            self.scene = self.scene.with_camera(idx, spec)
            self.rig.replace_camera(idx, spec)
        log.info("scene event %s applied", ev)

    def apply_events_for_trial(self, trial: int, events: Sequence[Event] | None = None) -> list[Event]:
        """Apply the events scheduled for ``trial`` (the scene file's, or ``events``)."""
        due = events_due(self.scene.events if events is None else events, trial)
        for ev in due:
            self.apply_event(ev)
        return due
