"""The twin's cameras behind the vision interfaces, on a :class:`~.world.World`'s public
API (its clock, :meth:`~.world.World.targets` and :meth:`~.world.World.render`).

* :func:`geometric_observation`: an :class:`~vision.observation.Observation` of what
  the geometric cameras see now, with their noise (no clock change).
* :class:`GeometricObserver` is an :class:`~vision.observation.Observer`: each
  :meth:`~GeometricObserver.observe` projects the marker and the object straight to
  image points (distortion, noise, occlusion by ray tests) and lets the camera frame time
  (and an optional image-processing time) pass on the shared clock. It tracks nothing
  and owns no camera, so ``reset()`` and ``close()`` are the interface's no-ops (the
  twin belongs to whoever built it).
* :class:`TwinCameraSource` is a :class:`~vision.frame.FrameSource` of one rendered
  camera, so the vision pipeline consumes twin frames exactly like real camera frames.
  Frames come on the clock's frame ticks (one every ``frame_time_s``, both cameras
  exposing together); each read renders a fresh image. With ``[timing]
  drop_probability`` a source skips a tick now and then (a dropped frame: the grabber
  pairs the next), drawn from a generator seeded by the twin's seed; with
  ``camera2_delay_s`` camera 2's ticks come that much later, and either camera may hand
  on a frame that much older than now (the other camera's frame of the same tick was
  still in its buffer).
  It honours :meth:`~vision.frame.FrameSource.request_window`: with a window asked for,
  each read renders only that region (:meth:`~.cameras.TwinCamera.render`) and returns a
  windowed frame that :meth:`~vision.frame.Frame.complete` renders whole with the same
  random parts (noise, exposure step). A completion after the scene moved (camera 2's
  delayed tick stepped the physics, a real-clock twin's arm moved on) shows the scene
  as it is then, and is counted (``inexact_completions``).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from vision.errors import CameraTimeout
from vision.frame import Frame, FrameSource, Rect
from vision.observation import Observation, Observer

from .views import DROP_KEY, seeded
from .world import World

log = logging.getLogger(__name__)

#: A window covering at least this fraction of the image is rendered whole. A render
#: costs about its pixels plus ~0.3 ms a call (default scene, 512x512 in 8-13 ms, a
#: 200x200 window in 2.4 ms, measured on the shared machine), and the effects' margins
#: grow a window: past this much of the image little is left to save (chosen, not tuned).
WHOLE_FRACTION = 0.6


def geometric_observation(world: World, rng: np.random.Generator | None = None, *,
                          timestamp: float | None = None) -> Observation:
    """What the geometric cameras see now, with their noise drawn from ``rng`` (default:
    the world's noise generator), stamped ``timestamp`` (default: now); no clock change
    (:class:`GeometricObserver` adds the frame time)."""
    with world.lock:
        grip, obj = world.targets(noise_rng=rng if rng is not None else world.noise_rng)
        t = world.clock.now() if timestamp is None else timestamp
        cam = world.cameras[0]
        return Observation(grip, obj, (t, t), (cam.width, cam.height), {"source": "twin-geometric"})


class GeometricObserver(Observer):
    """Observations from the twin's geometric cameras; seeded noise."""

    def __init__(self, twin: World, *, seed: int | None = None, processing_time_s: float | None = None,
                 frame_time_s: float | None = None) -> None:
        self.twin = twin
        self.rng = np.random.default_rng(seed)
        timing = twin.scene.timing
        self.frame_time_s = timing.frame_time_s if frame_time_s is None else float(frame_time_s)
        self.processing_time_s = timing.processing_time_s if processing_time_s is None else float(processing_time_s)
        self.count = 0

    @property
    def image_size(self) -> tuple[int, int]:
        cam = self.twin.cameras[0]
        return (cam.width, cam.height)

    def observe(self) -> Observation:
        """Both cameras now; the clock advances by the frame time and processing time."""
        clock = self.twin.clock
        clock.sleep(self.frame_time_s)
        t = clock.now()
        obs = geometric_observation(self.twin, self.rng, timestamp=t)
        if self.processing_time_s > 0.0:
            clock.sleep(self.processing_time_s)
        self.count += 1
        return obs


class TwinCameraSource(FrameSource):
    """One rendered twin camera (0 or 1) as a frame source."""

    def __init__(self, twin: World, camera: int, *, noise: bool = True, frame_time_s: float | None = None) -> None:
        if camera not in (0, 1):
            raise ValueError(f"the twin has cameras 0 and 1, not {camera!r}")
        self.twin = twin
        self.camera = camera
        self.noise = noise
        self.name = f"twin:{twin.scene.cameras[camera].name}"
        self.frame_time_s = twin.scene.timing.frame_time_s if frame_time_s is None else float(frame_time_s)
        self._drops = seeded(twin.effects_seed, DROP_KEY + camera)
        #: Frame ticks skipped (dropped frames) so far.
        self.dropped = 0
        self._index = 0
        self._last_t = -math.inf
        self._open = False
        self._window: Rect | None = None
        #: Frames read, completions of windowed frames, and completions after the
        #: scene had moved (the renderer's own counts are the world's rig's).
        self.frames = 0
        self.completions = 0
        self.inexact_completions = 0

    def request_window(self, window: Rect | None) -> None:
        """Render only ``window`` (x, y, w, h of the full image) from the next read on
        (None: whole images)."""
        if window is not None:
            x, y, w, h = (int(v) for v in window)
            if w <= 0 or h <= 0:
                raise ValueError(f"{self.name}: an empty window {tuple(window)}")
            window = (x, y, w, h)
        self._window = window

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def _next_tick(self) -> float:
        """The first frame tick after the last frame returned and not before now (less
        camera 2's delay), then on past the ticks that are dropped."""
        timing = self.twin.scene.timing
        now = self.twin.clock.now()
        p = self.frame_time_s
        delay = timing.camera2_delay_s
        if delay > 0.0:
            offset = delay if self.camera == 1 else 0.0
            tick = math.ceil((now - delay - offset) / p - 1e-9) * p + offset
        else:
            tick = math.ceil(now / p - 1e-9) * p
        if tick <= self._last_t + 1e-9:
            tick = self._last_t + p
        while timing.drop_probability > 0.0 and self._drops.random() < timing.drop_probability:
            tick += p
            self.dropped += 1
        return tick

    def read(self, timeout: float = 1.0) -> Frame:
        """The next frame: waits (or advances the simulated clock) to the next tick."""
        tick = self._next_tick()
        clock = self.twin.clock
        advance_to = getattr(clock, "advance_to", None)
        if clock.simulated and advance_to is not None:
            advance_to(tick)
        else:
            wait = (tick - clock.now()) / float(getattr(clock, "scale", 1.0))
            if wait > timeout:
                raise CameraTimeout(f"{self.name}: no frame within {timeout:g} s (next in {wait:.3f} s)", source=self.name)
            clock.sleep(max(0.0, tick - clock.now()))
        self._last_t = tick
        self._index += 1
        self.frames += 1
        window = self._clipped_window()
        if window is None:
            image = self.twin.render(self.camera, noise=self.noise)
            return Frame(image=image, timestamp=tick, index=self._index, source=self.name)
        draws = self.twin.frame_draws(self.camera, noise=self.noise)
        image = self.twin.render(self.camera, noise=self.noise, window=window, draws=draws)
        key = self.twin.pose_key()
        index = self._index

        def complete() -> np.ndarray:
            self.completions += 1
            if self.twin.pose_key() != key:
                self.inexact_completions += 1
                log.debug("%s: frame #%d completed after the scene moved", self.name, index)
            return self.twin.render(self.camera, noise=self.noise, draws=draws)

        cam = self.twin.cameras[self.camera]
        return Frame(image=image, timestamp=tick, index=index, source=self.name, origin=(window[0], window[1]),
                     full_size=(cam.width, cam.height), complete=complete)

    def _clipped_window(self) -> Rect | None:
        """The window asked for, clipped to the image; None for whole images (none asked,
        nothing left after clipping, or most of the image)."""
        if self._window is None:
            return None
        cam = self.twin.cameras[self.camera]
        x, y, w, h = self._window
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, cam.width), min(y + h, cam.height)
        if x1 <= x0 or y1 <= y0 or (x1 - x0) * (y1 - y0) >= WHOLE_FRACTION * cam.width * cam.height:
            return None
        return (x0, y0, x1 - x0, y1 - y0)
