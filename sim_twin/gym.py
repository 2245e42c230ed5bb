"""A Gymnasium environment of the twin's grasp (``pip install -e '.[gym]'``), so that
learned policies can be compared with the memories on the same placements (docs/gym.md).

:class:`TwinGraspEnv` runs the PyBullet twin in-process (:class:`~sim_twin.twin.TwinArm`
on a simulated clock, the geometric cameras by default, the rendered ones on request):

* **observation**: the two image points, ``(gu1, gv1, gu2, gv2, ou1, ov1, ou2, ov2)``
  pixels -- the gripper's marker, then the object, in camera 1 and camera 2, what the
  memories see -- with ``-1, -1`` where a camera does not see the target
  (``observation="points"``); or both rendered frames, ``(2, H, W, 3)`` RGB
  (``observation="frames"``, which needs ``cameras="rendered"``);
* **action**: four numbers in [-1, 1]: waist, shoulder and elbow steps in units of
  ``max_step_deg`` (the wrist pitch keeps the gripper vertical, the paper's J3 rule, as
  the memories' joint steps do), and a trigger: above 0 the arm grasps where it is
  (straight down to the scene's grasp height, close, lift) and the episode ends;
* **reward**: 1 for a grasp that lifts the object, else 0; with ``shaping`` > 0 also
  ``shaping`` times the decrease of the gripper-object image distance (both cameras,
  pixels / image diagonal) at each step, a documented option, off by default;
* **making it**: ``TwinGraspEnv(...)``, or ``gymnasium.make("rvm2/TwinGrasp-v0", ...)``
  once this module is imported (:data:`ENV_ID`);
* **episodes**: start at the grasp controller's ready pose with the object placed as
  ``rvm2 campaign --seed S`` places it in trial *i*: ``reset(seed=S)`` starts that
  sequence at trial 1 and each later ``reset()`` takes the next trial; they are cut
  (truncated) after ``max_steps`` steps. A step the arm refuses (a joint limit, the
  workspace) leaves the arm where it was and says so in ``info["refused"]``.

Nothing in ``kb`` imports this module; it imports ``gymnasium``, an optional extra.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # the optional extra
    raise ImportError("sim_twin.gym needs Gymnasium: pip install -e '.[gym]'") from exc

from movemaster.clock import SimulatedClock
from movemaster.errors import LimitError, MovemasterError
from vision.observation import Observation, Observer

from .twin import GeometricObserver, Twin, TwinArm
from .twin.placement import grasp_height_mm, random_object_position

#: Where an episode starts: the grasp controller's ready pose (tool point, arm frame, mm;
#: ``kb.controller.READY_XYZ_MM``, held equal by tests/test_gym.py: sim_twin may not import kb).
READY_XYZ_MM = (0.0, 400.0, 150.0)
#: Tool-point lift after closing, mm (``kb.grasp_types.GraspConfig.lift_mm``).
LIFT_MM = 50.0
#: Default joint step per unit of action, degrees: a small fraction of the arm's reach.
MAX_STEP_DEG = 10.0
#: Default steps before an episode is cut.
MAX_STEPS = 50
#: Where the observation has no point: the target is not seen in that camera.
UNSEEN = -1.0
#: The id ``gymnasium.make`` knows the environment by (keyword arguments as the class's).
ENV_ID = "rvm2/TwinGrasp-v0"


class TwinGraspEnv(gym.Env):
    """The twin's grasp as a Gymnasium environment (module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, *, scene: str | None = None, model: str | None = None, seed: int = 1,
                 cameras: str = "geometric", observation: str = "points", max_steps: int = MAX_STEPS,
                 max_step_deg: float = MAX_STEP_DEG, shaping: float = 0.0, render_mode: str | None = None) -> None:
        if cameras not in ("geometric", "rendered"):
            raise ValueError(f"cameras {cameras!r} is not 'geometric' or 'rendered'")
        if observation not in ("points", "frames"):
            raise ValueError(f"observation {observation!r} is not 'points' or 'frames'")
        if observation == "frames" and cameras != "rendered":
            raise ValueError("observation='frames' needs cameras='rendered' (the geometric cameras draw no image)")
        if max_steps < 1 or not (math.isfinite(max_step_deg) and max_step_deg > 0) or not (math.isfinite(shaping) and shaping >= 0):
            raise ValueError("max_steps >= 1, max_step_deg > 0 and shaping >= 0, all finite")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.cameras, self.observation_kind = cameras, observation
        self.max_steps, self.max_step_deg, self.shaping = int(max_steps), float(max_step_deg), float(shaping)
        self.placement_seed = int(seed)
        self.clock = SimulatedClock()
        self.twin = Twin(model, scene, clock=self.clock, seed=self.placement_seed)
        self.arm = TwinArm(self.twin)
        self.observer = self._make_observer()
        self.arm.connect()
        self.arm.home()
        self.ready_joints = tuple(round(x, 1) for x in self.arm.model.inverse_vertical(*READY_XYZ_MM))
        w, h = self.observer.image_size
        self.image_size = (int(w), int(h))
        if observation == "points":
            self.observation_space = spaces.Box(low=UNSEEN, high=float(max(w, h)), shape=(8,), dtype=np.float32)
        else:
            self.observation_space = spaces.Box(low=0, high=255, shape=(2, h, w, 3), dtype=np.uint8)
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(4,), dtype=np.float32)
        self.trial = 0
        self.steps = 0
        self._t0 = self.clock.now()
        self._last_points: np.ndarray | None = None

    def _noise_seed(self) -> int:
        return self.placement_seed * 1000 + 7  # the campaign's rule for its observer's seed

    def _seed_noise(self) -> None:
        """The geometric cameras' noise from the start of the seed's sequence, so that a
        reset with a seed repeats itself (the rendered cameras' pixel noise is not re-seeded)."""
        if isinstance(self.observer, GeometricObserver):
            self.observer.rng = np.random.default_rng(self._noise_seed())

    def _make_observer(self) -> Observer:
        if self.cameras == "geometric":
            return GeometricObserver(self.twin, seed=self._noise_seed())
        from vision.pipeline import VisionObserver

        from .twin.observer import TwinCameraSource

        return VisionObserver.from_sources(TwinCameraSource(self.twin, 0), TwinCameraSource(self.twin, 1)).start()

    # -- Gymnasium's API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """The next trial's placement (``seed``: campaign seed S, from its trial 1), the arm
        at the ready pose with the gripper open. ``options={"placement": (x_mm, y_mm)}``
        puts the object there instead."""
        super().reset(seed=seed)
        if seed is not None:  # the campaign's sequence from its trial 1, the cameras' noise with it
            self.placement_seed, self.trial = int(seed), 0
            self._seed_noise()
        self.trial += 1
        self.steps = 0
        self.arm.open_gripper()
        self.arm.move_to_joints(self.ready_joints)
        if options and "placement" in options:
            x, y = (float(v) for v in options["placement"])
        else:
            x, y = random_object_position(self.twin, np.random.default_rng([self.placement_seed, self.trial]))
        self.twin.place_object(x, y)
        self._t0 = self.clock.now()
        obs, seen = self._observe()
        return obs, {"trial": self.trial, "placement_mm": (x, y), "seen": seen, "sim_seconds": self._elapsed()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        self.steps += 1
        info: dict[str, Any] = {"refused": None, "grasped": None}
        if a[3] > 0.0:
            success, why = self._grasp()
            obs, seen = self._observe()
            info.update(grasped=success, reason=why, seen=seen, sim_seconds=self._elapsed())
            return obs, float(success), True, False, info
        before = self._last_points
        try:
            self.arm.move_vertical(*(float(v) * self.max_step_deg for v in a[:3]))
        except LimitError as exc:
            info["refused"] = str(exc)
        obs, seen = self._observe()
        reward = self._shaped(before, self._last_points) if self.shaping > 0.0 else 0.0
        info.update(seen=seen, sim_seconds=self._elapsed())
        return obs, reward, False, self.steps >= self.max_steps, info

    def render(self) -> np.ndarray | None:
        """Camera 1's rendered image (RGB), with ``render_mode="rgb_array"``."""
        if self.render_mode != "rgb_array":
            return None
        return np.ascontiguousarray(self.twin.render(0)[..., ::-1])

    def close(self) -> None:
        for part in (self.observer, self.arm, self.twin):
            part.close()

    # -- the parts ---------------------------------------------------------------------------------
    def _elapsed(self) -> float:
        """Simulated seconds since the episode's object was placed (motions and looks), to the
        microsecond (a difference of two clock readings carries their rounding otherwise)."""
        return round(self.clock.now() - self._t0, 6)

    def _observe(self) -> tuple[np.ndarray, bool]:
        """The observation, and whether both targets are seen in both cameras."""
        o: Observation = self.observer.observe()
        points = np.full(8, UNSEEN, dtype=np.float32)
        for k, target in enumerate((o.gripper, o.object)):
            for cam in range(2):
                uv = target.uv[cam]
                if uv is not None:
                    points[4 * k + 2 * cam: 4 * k + 2 * cam + 2] = uv
        high = self.observation_space.high.max() if self.observation_kind == "points" else max(self.image_size)
        points = np.clip(points, UNSEEN, high)
        self._last_points = points
        seen = bool((points >= 0).all())
        if self.observation_kind == "points":
            return points, seen
        frames = np.stack([self.twin.render(cam)[..., ::-1] for cam in range(2)])
        return np.ascontiguousarray(frames, dtype=np.uint8), seen

    def _shaped(self, before: np.ndarray | None, after: np.ndarray | None) -> float:
        """``shaping`` x the decrease of the gripper-object image distance (per image diagonal)."""
        d0, d1 = self._image_distance(before), self._image_distance(after)
        return 0.0 if d0 is None or d1 is None else self.shaping * (d0 - d1)

    def _image_distance(self, points: np.ndarray | None) -> float | None:
        if points is None or (points < 0).any():
            return None
        g, o = points[:4].reshape(2, 2), points[4:].reshape(2, 2)
        return float(np.linalg.norm(g - o, axis=1).sum() / math.hypot(*self.image_size))

    def _grasp(self) -> tuple[bool, str]:
        """Straight down to the scene's grasp height, close, lift; whether the object came up."""
        z = self.arm.model.forward(self.arm.joints)[2]
        try:
            self.arm.move_straight(0.0, 0.0, grasp_height_mm(self.twin.scene) - z)
            self.arm.close_gripper()
            self.arm.move_straight(0.0, 0.0, LIFT_MM)
        except MovemasterError as exc:  # a refused descent is a failed grasp, not a crash
            return False, f"the arm refused the grasp: {exc}"
        if self.twin.object_held() and self.twin.object_lifted():
            return True, ""
        return False, "the object did not come up with the gripper"


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="sim_twin.gym:TwinGraspEnv")


__all__ = ["ENV_ID", "LIFT_MM", "MAX_STEPS", "MAX_STEP_DEG", "READY_XYZ_MM", "TwinGraspEnv", "UNSEEN"]
