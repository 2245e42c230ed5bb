"""The vision pipeline: two frame streams in, :class:`~vision.observation.Observation` out.

:class:`VisionObserver` is an :class:`~vision.observation.Observer`, the interface the
controller uses (the twin's geometric cameras are another). Each observation
takes a fresh stereo pair from a :class:`~vision.stereo.StereoGrabber`, runs a
:class:`~vision.track.Tracker` for the gripper and one for the object in each image,
and reports per camera either a sub-pixel position with its 1-sigma uncertainty or the
reason there is none::

    from vision import VisionObserver, VideoFileSource
    with VisionObserver.from_sources(VideoFileSource("left.avi"), VideoFileSource("right.avi")) as obs:
        o = obs.observe()
        if o.gripper.valid:
            u1, v1, u2, v2 = o.gripper.point("gripper")

Before each observation it tells each camera's source which region its trackers will
search (:meth:`~vision.frame.FrameSource.request_window`: the union of the gripper's and
the object's windows and :data:`WINDOW_MARGIN_PX`; the whole image while either has no
window: the first look, a lost target). A source may send just that region; the
detectors then see it in full-image coordinates (:class:`~vision.view.WindowedView`),
and a search beyond it completes the frame, so the observation is the one full frames
give.

Imports ``appearance_model``, ``config``, ``detect``, ``following``, ``frame``, ``lookalike``,
``observation``, ``stereo``, ``track`` and ``view``:
the top of the package's import arrows, with ``record`` and ``opening``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Mapping, Sequence
from types import TracebackType

import numpy as np

from .config import VisionConfig
from .detect import Detection, ImageView
from .draw import draw_detections
from .appearance_model import TargetModel
from .following import AppearanceFollower
from .frame import Frame, FrameSource
from .lookalike import ReadyView
from .observation import N_CAMERAS, TARGETS, Observation, Observer, TargetPoint
from .stereo import StereoGrabber, StereoPair
from .track import Tracker
from .view import Rect, clip_rect, frame_view

log = logging.getLogger(__name__)

#: Pixels beyond the trackers' windows the region asked for adds. The windows already
#: hold their blobs with the tracker's margin (24 px), wider than what a window search
#: reads past a blob (a sphere's outline rays: radius + ray_span + 2 px from its centre;
#: edge widths and chroma centroids: 1-2 px); over 167 windowed observations of 8
#: rendered grasps the detections agreed with whole frames' to 0.01 px at margins 0, 4
#: and 8 (the rest: the renderer's +-1 grey level on a shaded edge now and then). 4 px
#: for rounding.
WINDOW_MARGIN_PX = 4


class VisionObserver(Observer):
    """Gripper and object positions in both cameras from a stereo grabber."""

    def __init__(self, grabber: StereoGrabber | tuple[FrameSource, FrameSource], config: VisionConfig | None = None, *,
                 timeout: float | None = None, fresh: bool = True, windows: bool = True) -> None:
        """``grabber``: a :class:`StereoGrabber` or two sources (a grabber is built for
        them, threaded only for live cameras). ``fresh``: each observation uses only
        frames that reached the grabber after ``observe()`` was called (threaded mode),
        so no frame taken during the previous arm motion is used. ``windows``: ask the
        sources for the trackers' windows only (False: always the whole image)."""
        self.config = config or VisionConfig()
        if not isinstance(grabber, StereoGrabber):
            first, second = grabber
            grabber = StereoGrabber(first, second, config=self.config.stereo)
        self.grabber = grabber
        self.timeout = self.config.stereo.timeout if timeout is None else timeout
        self.fresh = fresh
        self.windows = windows
        self.trackers: tuple[dict[str, Tracker], ...] = self._trackers()
        self._size = tuple(self.config.image_size)
        self.last_pair: StereoPair | None = None
        #: The images the last observation was detected in, full size (a windowed
        #: frame's window in place, the rest black unless a search completed it).
        self.last_images: tuple[np.ndarray, ...] = ()
        self.last: Observation | None = None
        #: Follows a learned appearance through changes of the light (None: fixed colours).
        self.follower: AppearanceFollower | None = None

    @classmethod
    def from_sources(cls, first: FrameSource, second: FrameSource, config: VisionConfig | None = None, *,
                     threaded: bool | None = None, **kw) -> VisionObserver:
        """An observer over two sources with a grabber configured from ``config``."""
        cfg = config or VisionConfig()
        return cls(StereoGrabber(first, second, config=cfg.stereo, threaded=threaded), cfg, **kw)

    def _trackers(self) -> tuple[dict[str, Tracker], ...]:
        return tuple({name: Tracker(getattr(self.config, name), self.config.tracker, name=f"{name}@{cam}", sphere=self.config.sphere)
                      for name in TARGETS}
                     for cam in self.grabber.names)

    def use_config(self, config: VisionConfig, ready: ReadyView | None = None,
                   models: Mapping[str, TargetModel] | None = None, base: VisionConfig | None = None) -> None:
        """Detect with ``config`` from the next observation on (an appearance learned with
        these cameras after the observer was built); the trackers start afresh, from
        ``ready`` if given (what the learner saw at the ready pose: the marker's place and
        the fixed look-alikes, as if a grasp had started there). ``models``: the learned
        models ``config``'s targets were made from over ``base``'s; given, the appearance
        follows the light (:mod:`vision.following`). The grabber keeps its settings:
        ``config.stereo`` must be the observer's."""
        if config.stereo != self.config.stereo:
            raise ValueError("a new vision configuration may not change the stereo grabber's settings")
        self.config = config
        self.trackers = self._trackers()
        self.follower = None
        if models:
            ref = base or config
            self.follower = AppearanceFollower(models, {name: getattr(ref, name) for name in models})
        if ready is not None:
            for cam, trackers in enumerate(self.trackers):
                for name, tracker in trackers.items():
                    tracker.appearance.seed(ready.homes.get(name, (None, None))[cam], ready.statics.get(name, ((), ()))[cam])

    def look(self) -> tuple[np.ndarray, np.ndarray]:
        """Both images of a fresh stereo pair, not detected (for learning what the targets
        look like: :mod:`vision.appearance`)."""
        self._request_windows(None)
        since = time.monotonic() if (self.fresh and self.grabber.threaded) else None
        pair = self.grabber.grab(self.timeout, since=since)
        return pair.frames[0].image, pair.frames[1].image

    # --------------------------------------------------------------- the Observer interface
    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height): from the last frames, else the configured nominal size."""
        return self._size  # type: ignore[return-value]

    def observe(self) -> Observation:
        """A fresh stereo pair turned into an observation (waits up to ``timeout``)."""
        self._request_windows(self.regions() if self.windows else None)
        since = time.monotonic() if (self.fresh and self.grabber.threaded) else None
        pair = self.grabber.grab(self.timeout, since=since)
        return self.observe_pair(pair)

    # --------------------------------------------------------------- the work
    def regions(self) -> tuple[Rect | None, ...]:
        """Per camera, the region its trackers will search next (their windows' bounding
        box and :data:`WINDOW_MARGIN_PX`), or None when one of them searches the whole
        image."""
        w, h = self.image_size
        out: list[Rect | None] = []
        for trackers in self.trackers:
            rects = [tr.window((w, h)) for tr in trackers.values()]
            if any(r is None for r in rects):
                out.append(None)
                continue
            m = WINDOW_MARGIN_PX
            x0 = min(r[0] for r in rects) - m  # type: ignore[index]
            y0 = min(r[1] for r in rects) - m  # type: ignore[index]
            x1 = max(r[0] + r[2] for r in rects) + m  # type: ignore[index]
            y1 = max(r[1] + r[3] for r in rects) + m  # type: ignore[index]
            out.append(clip_rect((x0, y0, x1 - x0, y1 - y0), w, h))
        return tuple(out)

    def _request_windows(self, regions: Sequence[Rect | None] | None) -> None:
        for cam, source in enumerate(self.grabber.sources):
            source.request_window(regions[cam] if regions is not None else None)

    def observe_pair(self, pair: StereoPair | tuple[Frame, Frame]) -> Observation:
        """The observation of one given pair of frames (updates the trackers)."""
        if not isinstance(pair, StereoPair):
            pair = StereoPair(tuple(pair))  # type: ignore[arg-type]
        self.last_pair = pair
        per_cam: list[dict[str, Detection]] = []
        views: list[ImageView] = []
        for cam, frame in enumerate(pair.frames):
            view = frame_view(frame)
            views.append(view)
            per_cam.append({name: self.trackers[cam][name].update(view) for name in TARGETS})
        self.last_images = tuple(v.bgr for v in views)
        w, h = pair.frames[0].size
        self._size = (w, h)
        points = {name: _target_point([per_cam[c][name] for c in range(N_CAMERAS)]) for name in TARGETS}
        info = {
            "detections": {name: tuple(per_cam[c][name] for c in range(N_CAMERAS)) for name in TARGETS},
            "frame_index": (pair.frames[0].index, pair.frames[1].index),
            "sources": self.grabber.names,
            "skew": pair.skew,
        }
        obs = Observation(gripper=points["gripper"], object=points["object"], timestamps=pair.timestamps, image_size=(w, h), info=info)
        for name in TARGETS:
            for c in range(N_CAMERAS):
                d = per_cam[c][name]
                if not d.valid:
                    log.debug("%s in %s: %s", name, self.grabber.names[c], d.reason)
        self.last = obs
        if self.follower is not None:
            images = [v.bgr for v in views]
            for name, target in self.follower.observed(images, info["detections"]).items():
                self.config = dataclasses.replace(self.config, **{name: target})
                for cam in self.trackers:
                    cam[name].retarget(target)
        return obs

    @property
    def relearn_due(self) -> bool:
        """A learned appearance lost both targets in both cameras several observations in
        a row (a change of the light too sudden to follow): learn it again."""
        return self.follower is not None and self.follower.relearn_due

    def annotated(self, obs: Observation | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Both images of the last pair with the detections drawn."""
        obs = obs or self.last
        if obs is None or self.last_pair is None:
            raise RuntimeError("nothing observed yet")
        dets = obs.info["detections"]
        out = []
        for c, frame in enumerate(self.last_pair.frames):
            label = f"{self.grabber.names[c]} #{frame.index} t={frame.timestamp:.3f}"
            image = self.last_images[c] if len(self.last_images) > c else frame.image
            out.append(draw_detections(image, [dets[name][c] for name in TARGETS], label=label))
        return out[0], out[1]

    def predict(self, target: str, uv: Sequence[tuple[float, float] | None], *, exact: bool = False,
                sure: bool = False) -> None:
        """Hand each camera's tracker of ``target`` the position it is expected at (one
        inside the image; see :meth:`Observer.predict`; ``exact``, ``sure``: see
        :meth:`vision.track.Tracker.predict`)."""
        w, h = self.image_size
        for cam, p in enumerate(uv[:N_CAMERAS]):
            if p is not None and 0.0 <= p[0] < w and 0.0 <= p[1] < h:
                self.trackers[cam][target].predict(p, exact=exact, sure=sure)

    def back_at(self, target: str, uv: Sequence[tuple[float, float] | None]) -> None:
        """Each camera's tracker of ``target`` told it is where it was seen at this pose
        (see :meth:`Observer.back_at`)."""
        self.predict(target, uv, exact=True)

    def moved_to(self, target: str, uv: Sequence[tuple[float, float] | None]) -> None:
        """Each camera's tracker of ``target`` told where a motion made in full carried
        it (see :meth:`Observer.moved_to`)."""
        self.predict(target, uv, sure=True)

    def depth_changed(self, target: str) -> None:
        """Tell each camera's tracker of ``target`` that its size may have changed (see
        :meth:`Observer.depth_changed`)."""
        for cam in self.trackers:
            cam[target].expect_rescale()

    def moved_unseen(self, target: str) -> None:
        """Each camera's tracker of ``target`` forgets where it was (see
        :meth:`Observer.moved_unseen`)."""
        for cam in self.trackers:
            cam[target].forget_position()

    def reset(self) -> None:
        """Forget tracked positions and learned areas (next observation searches full frames)."""
        for cam in self.trackers:
            for tr in cam.values():
                tr.reset()

    # --------------------------------------------------------------- lifecycle
    def start(self) -> VisionObserver:
        self.grabber.start()
        return self

    def close(self) -> None:
        """Stop the grabber (and close its sources, unless it was built not to). Idempotent."""
        self.grabber.stop()

    def __enter__(self) -> VisionObserver:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def _target_point(dets: list[Detection]) -> TargetPoint:
    uv = tuple(d.uv if d.valid else None for d in dets)
    reasons = tuple("" if d.valid else (d.reason or d.kind) for d in dets)
    cands = tuple(d.best.centroid if (not d.valid and d.best is not None) else None for d in dets)
    sigma = tuple(d.sigma if d.valid else None for d in dets)
    kinds = tuple("" if d.valid else d.kind for d in dets)
    clearance = tuple(d.clearance if d.valid else math.inf for d in dets)
    return TargetPoint(uv, reasons, cands, sigma, kinds, clearance)  # type: ignore[arg-type]
