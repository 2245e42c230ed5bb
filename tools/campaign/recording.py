"""Let people look: the frames of chosen grasps kept as a replayable session and a video.

``rvm2 campaign --record DIR --cameras rendered`` wraps the campaign's vision observer
in a :class:`RecordingObserver`. It buffers every stereo pair a grasp looks at, with
the observation made from it and the phase of the grasp. When the grasp ends,
:class:`GraspRecorder` decides whether to keep it (``failures``: failed grasps only,
the default; ``all``; or ``every:N``: every Nth trial and every failure). A kept grasp
becomes ``DIR/<strategy>-<trial>/``, a session that ``rvm2 vision view --source DIR/...``
replays, and ``DIR/<strategy>-<trial>.mp4``: both cameras side by side with the
detections, each point's uncertainty circle (3 sigma), the approach goal and the phase.
A grasp that is not kept costs only memory while it runs.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vision.detect import Detection
from vision.draw import draw_detections
from vision.observation import TARGETS, Observation, ObserverWrapper
from vision.pipeline import VisionObserver
from vision.record import SessionRecorder
from vision.stereo import StereoPair

log = logging.getLogger(__name__)

#: Frames per second of the videos: one observation per frame, slowed for watching.
VIDEO_FPS = 6.0
#: Uncertainty circles are drawn at this many sigma.
SIGMA_CIRCLE = 3.0
#: Colours (BGR) of the goal cross and the phase banner.
GOAL_BGR = (255, 0, 255)
BANNER_BGR = (255, 255, 255)
KEEP_MODES = ("failures", "all", "every")


def parse_keep(text: str) -> tuple[str, int]:
    """``failures``, ``all`` or ``every:N`` as (mode, N); ``ValueError`` otherwise."""
    t = text.strip().lower()
    if t in ("failures", "all"):
        return t, 0
    if t.startswith("every:"):
        try:
            n = int(t.split(":", 1)[1])
        except ValueError:
            n = 0
        if n >= 1:
            return "every", n
    raise ValueError(f"--keep must be failures, all or every:N (N >= 1), got {text!r}")


@dataclass
class _Shot:
    pair: StereoPair
    obs: Observation
    phase: str


@dataclass
class _Grasp:
    strategy: str
    trial: int
    shots: list[_Shot] = field(default_factory=list)
    phase: str = "approach"


class RecordingObserver(ObserverWrapper):
    """The vision observer, with every pair it observes handed to the recorder."""

    def __init__(self, inner: VisionObserver, recorder: GraspRecorder) -> None:
        super().__init__(inner)
        self.vision, self.recorder = inner, recorder

    def observe(self) -> Observation:
        obs = self.vision.observe()
        if self.vision.last_pair is not None:
            self.recorder.add(self.vision.last_pair, obs)
        return obs


class GraspRecorder:
    """Buffers one grasp at a time; keeps the ones ``keep`` names (see the module docstring)."""

    def __init__(self, directory: str | Path, keep: str = "failures") -> None:
        self.directory = Path(directory)
        self.mode, self.every = parse_keep(keep)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._grasp: _Grasp | None = None
        self.kept: list[Path] = []

    def begin(self, strategy: str, trial: int) -> None:
        self._grasp = _Grasp(strategy, trial)

    def phase(self, name: str) -> None:
        """The controller's phase callback: what the following frames show."""
        if self._grasp is not None:
            self._grasp.phase = {"approached": "descent", "at_grasp": "grasp", "lifted": "lift and put down"}.get(name, name)

    def add(self, pair: StereoPair, obs: Observation) -> None:
        if self._grasp is not None:
            self._grasp.shots.append(_Shot(pair, obs, self._grasp.phase))

    def wanted(self, trial: int, success: bool) -> bool:
        if self.mode == "all":
            return True
        if not success:
            return True
        return self.mode == "every" and trial % self.every == 0

    def end(self, success: bool, reason: str = "", goal_px: list[float] | None = None) -> Path | None:
        """Finish the grasp: write it if it is wanted; the session folder, else None."""
        g, self._grasp = self._grasp, None
        if g is None or not g.shots or not self.wanted(g.trial, success):
            return None
        stem = f"{g.strategy}-{g.trial:04d}"
        session = self.directory / stem
        with SessionRecorder(session, overwrite=True) as rec:
            for shot in g.shots:
                rec.add(shot.pair)
        self._video(self.directory / f"{stem}.mp4", g, success, reason, goal_px)
        self.kept.append(session)
        log.info("kept grasp %s %d (%s) in %s", g.strategy, g.trial, "success" if success else "failure", session)
        return session

    def _video(self, path: Path, g: _Grasp, success: bool, reason: str, goal_px: list[float] | None) -> None:
        frames = [annotate(s.pair, s.obs, f"{g.strategy} trial {g.trial}: {s.phase}", goal_px) for s in g.shots]
        h, w = frames[0].shape[:2]
        verdict = annotate_verdict(frames[-1].copy(), success, reason)
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), VIDEO_FPS, (w, h))
        if not writer.isOpened():
            log.warning("cannot write %s (no MP4 encoder in this OpenCV): the session folder holds the frames", path)
            return
        try:
            for f in [*frames, *[verdict] * int(VIDEO_FPS)]:  # the verdict shown for a second at the end
                writer.write(f)
        finally:
            writer.release()


def annotate(pair: StereoPair, obs: Observation, label: str, goal_px: list[float] | None = None) -> np.ndarray:
    """Both images side by side: detections, 3-sigma circles, the goal cross, the label."""
    dets = obs.info.get("detections", {})
    sides = []
    for cam, frame in enumerate(pair.frames):
        found: list[Detection] = [dets[name][cam] for name in TARGETS if name in dets]
        img = draw_detections(frame.image, found, label=f"camera {cam + 1} t={frame.timestamp:.2f} s")
        for tp in (obs.gripper, obs.object):
            uv, s = tp.uv[cam], tp.sigma_in(cam)
            if uv is not None and s is not None:
                r = max(1, int(round(SIGMA_CIRCLE * s * 16)))
                cv2.circle(img, (int(round(uv[0] * 16)), int(round(uv[1] * 16))), r, (0, 255, 255), 1, cv2.LINE_AA, 4)
        if goal_px is not None and len(goal_px) == 4 and all(np.isfinite(goal_px)):
            gu, gv = goal_px[2 * cam], goal_px[2 * cam + 1]
            cv2.drawMarker(img, (int(round(gu)), int(round(gv))), GOAL_BGR, cv2.MARKER_TILTED_CROSS, 12, 1)
        sides.append(img)
    out = np.hstack(sides)
    cv2.putText(out, label, (8, out.shape[0] - 26), cv2.FONT_HERSHEY_SIMPLEX, 0.5, BANNER_BGR, 1, cv2.LINE_AA)
    return out


def annotate_verdict(image: np.ndarray, success: bool, reason: str) -> np.ndarray:
    text = "grasped" if success else f"failed: {reason}"
    colour = (60, 220, 60) if success else (0, 0, 255)
    for k, chunk in enumerate([text[i : i + 90] for i in range(0, len(text), 90)][:3]):
        cv2.putText(image, chunk, (8, 40 + 20 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return image


__all__ = ["GraspRecorder", "KEEP_MODES", "RecordingObserver", "annotate", "parse_keep"]
