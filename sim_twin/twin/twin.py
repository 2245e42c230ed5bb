"""The PyBullet twin: the physics world of :mod:`.world` that also executes motions and
scene events.

A :class:`Twin` is a :class:`~.world.World` (one PyBullet client with the arm, its
gripper, the table, the object and two turret cameras, and its small public API: pose,
read, render, step) whose joint moves are executed physically: position control on
trapezoidal set-points (:mod:`.paths`; PyBullet ignores URDF velocity limits), so a move
takes its ``RobotModel.move_duration`` in simulated physics time. The gripper closes on
the object through contact and friction; a lifted object comes up with the gripper. A
new twin places its object where the scene says, or at random (:mod:`.placement`).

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
``[physics] fast_path``, or ``Twin(fast_path=False)``, steps every motion.

Scene events (:mod:`.events`, applied to the scene by :mod:`.changes`) change cameras,
lamp, image effects and timing, add joint offsets or place the object anew.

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

import logging
import math
from collections.abc import Callable, Sequence

import numpy as np

from movemaster.model import JOINT_NAMES

from .changes import apply_camera_event, apply_scene_event
from .events import SCENE_TARGETS, Event, events_due
from .paths import FingerPath, JointPath, steps_for
from .placement import place_object_random
from .world import OBJECT_SETTLE_STEPS, World, locked

log = logging.getLogger(__name__)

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


class Twin(World):
    """A simulated Movemaster in PyBullet with its scene: ``Twin(model, scene, *, clock,
    seed, render_table, fast_path, free_margin_mm)`` as :class:`~.world.World`. Use as a
    context manager."""

    def _after_build(self) -> None:
        """The object where the scene puts it, else at a random placement."""
        if self.scene.object.position_mm is not None:
            self.place_object(*self.scene.object.position_mm)
        else:
            place_object_random(self)
        log.debug("twin of the %s ready (scene %s)", self.model.name, self.scene.origin)

    # -- motions ----------------------------------------------------------------------------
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

    @locked
    def settle(self, seconds: float | None = None) -> None:
        """Let the physics run with the current set-points (not counted on the clock)."""
        self.step(self._settle_steps(seconds))

    # -- gripper ---------------------------------------------------------------------------
    @locked
    def set_grip_force(self, start: int, retained: int, start_time: int) -> None:
        """GP levels: start force while closing (for ``start_time`` units), then retained."""
        self._grip_levels = (int(start), int(retained), int(start_time))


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

    # -- scene events ---------------------------------------------------------------------------------
    @locked
    def apply_event(self, event: Event | str) -> None:
        """Apply a scene change now (an :class:`~.events.Event`: camera, joint, object, lab)."""
        ev = Event.parse(event) if isinstance(event, str) else event
        ev.validate()
        if ev.target == "object":
            place_object_random(self)
        elif ev.target == "joint":
            self.set_joint_offset(ev.field, ev.apply_to(self.joint_offsets[JOINT_NAMES.index(ev.field)]))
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
