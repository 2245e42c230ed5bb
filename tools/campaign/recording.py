"""Let people look: the frames of chosen grasps kept as a replayable session and a video.

``rvm2 campaign --record DIR --cameras rendered`` wraps the campaign's vision observer
in a :class:`RecordingObserver`. It buffers every stereo pair a grasp looks at, with
the observation made from it and the phase of the grasp. When the grasp ends,
:class:`GraspRecorder` decides whether to keep it (``failures``: failed grasps only,
the default; ``all``; or ``every:N``: every Nth trial and every failure). A kept grasp
becomes ``DIR/<strategy>-<trial>/``, a session that ``rvm2 vision view --source DIR/...``
replays, with ``shots.jsonl`` beside its frames (per stereo pair: the time, the phase,
the observation with each point's uncertainty and, given a ``truth`` sampler, the twin's
ground truth and joints) and ``grasp.json`` (the outcome, the memory's recall and learn);
or, with ``record_format="mcap"``, the same as one MCAP file ``DIR/<strategy>-<trial>.mcap``
(:mod:`tools.export`). Either way ``DIR/<strategy>-<trial>.mp4`` shows both cameras side
by side with the detections, each point's uncertainty circle (3 sigma), the approach goal
and the phase (H.264 where PyAV is installed: :func:`vision.record.write_video`).
``DIR/grasps-<strategy>.jsonl`` gets one line per trial, kept or not: its times on the
campaign's clock and the memory's events, which ``rvm2 export`` stamps the trials with.
A grasp that is not kept costs only memory while it runs.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tools.export.schemas import DEFAULT_JPEG_QUALITY
from vision.detect import Detection
from vision.errors import CameraError
from vision.draw import draw_detections
from vision.observation import TARGETS, Observation, ObserverWrapper
from vision.pipeline import VisionObserver
from vision.record import SessionRecorder, write_video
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
#: How a kept grasp is written: a replayable session folder (PNG frames, ``shots.jsonl``,
#: ``grasp.json``) or one MCAP file; the video either way.
RECORD_FORMATS = ("session", "mcap")
SHOTS_FILE, GRASP_FILE = "shots.jsonl", "grasp.json"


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


def index_path(directory: str | Path, strategy: str) -> Path:
    """``DIR/grasps-<strategy>.jsonl``: every trial's times and memory events."""
    return Path(directory) / f"grasps-{strategy}.jsonl"


def _finite(v: Any) -> Any:
    """JSON-safe: None for a value that is not finite."""
    return None if isinstance(v, float) and not np.isfinite(v) else v


def observation_dict(obs: Observation) -> dict[str, Any]:
    """What an observation saw, as JSON: per target its positions, 1-sigma uncertainties,
    refusal kinds and reasons per camera; per detection its kind, position, area, sigma."""
    out: dict[str, Any] = {}
    for name, tp in (("gripper", obs.gripper), ("object", obs.object)):
        out[name] = {"uv": [None if uv is None else [float(uv[0]), float(uv[1])] for uv in tp.uv],
                     "sigma": [None if s is None else float(s) for s in tp.sigma],
                     "kinds": list(tp.kinds), "reasons": list(tp.reasons)}
    dets = obs.info.get("detections", {})
    out["detections"] = {
        name: [{"kind": d.kind, "reason": d.reason, "uv": None if d.uv is None else [float(d.uv[0]), float(d.uv[1])],
                "area": int(d.area), "sigma": None if d.sigma is None else float(d.sigma), "hidden": float(d.hidden)}
               for d in dets[name]]
        for name in TARGETS if name in dets
    }
    return out


@dataclass
class _Shot:
    pair: StereoPair
    obs: Observation
    phase: str
    truth: dict | None = None


@dataclass
class _Grasp:
    strategy: str
    trial: int
    begin_t: float | None = None
    shots: list[_Shot] = field(default_factory=list)
    phase: str = "approach"
    phases: dict[str, float] = field(default_factory=dict)
    memory: list[dict] = field(default_factory=list)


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
    """Buffers one grasp at a time; keeps the ones ``keep`` names (see the module docstring).

    ``truth``: called at each observation for the twin's ground truth as a JSON-able dict
    (:func:`twin_truth`), or None on a real arm. ``clock``: the campaign's clock (its
    ``now()`` stamps the trial's begin, phases and end)."""

    def __init__(self, directory: str | Path, keep: str = "failures", *, record_format: str = "session",
                 truth: Callable[[], dict | None] | None = None, clock: Any = None,
                 jpeg_quality: int = DEFAULT_JPEG_QUALITY) -> None:
        if record_format not in RECORD_FORMATS:
            raise ValueError(f"--record-format must be one of {', '.join(RECORD_FORMATS)}, got {record_format!r}")
        self.directory = Path(directory)
        self.mode, self.every = parse_keep(keep)
        self.record_format = record_format
        self.truth, self.clock, self.jpeg_quality = truth, clock, jpeg_quality
        self.directory.mkdir(parents=True, exist_ok=True)
        self._grasp: _Grasp | None = None
        self.kept: list[Path] = []

    def _now(self) -> float | None:
        return None if self.clock is None else float(self.clock.now())

    def begin(self, strategy: str, trial: int) -> None:
        self._grasp = _Grasp(strategy, trial, self._now())

    def phase(self, name: str, out: Any = None) -> None:
        """The controller's phase callback: what the following frames show. At
        ``approached`` the outcome (``out``) says what the memory recalled."""
        g = self._grasp
        if g is None:
            return
        t = self._now()
        if t is not None:
            g.phases[name] = t
        if name == "approached" and out is not None:
            first = min(g.shots[0].pair.frames[0].timestamp, g.shots[0].pair.frames[1].timestamp) if g.shots else t
            g.memory.append({"t": first, "event": "recall", "trial": g.trial, "used": bool(out.used_kb),
                             "close": bool(out.recall_close), "undone": bool(getattr(out, "recall_undone", False)),
                             "first_error_px": _finite(out.first_error_px),
                             "target_px": None if out.target_px is None else [_finite(v) for v in out.target_px]})
        g.phase = {"approached": "descent", "at_grasp": "grasp", "lifted": "lift and put down"}.get(name, name)

    def add(self, pair: StereoPair, obs: Observation) -> None:
        if self._grasp is not None:
            self._grasp.shots.append(_Shot(pair, obs, self._grasp.phase, self.truth() if self.truth else None))

    def wanted(self, trial: int, success: bool) -> bool:
        if self.mode == "all":
            return True
        if not success:
            return True
        return self.mode == "every" and trial % self.every == 0

    def end(self, success: bool, reason: str = "", goal_px: list[float] | None = None, outcome: Any = None) -> Path | None:
        """Finish the grasp: note it in the index, write it if it is wanted; the session
        folder (or MCAP file), else None. ``outcome``: the grasp's outcome (what the
        memory learned)."""
        g, self._grasp = self._grasp, None
        if g is None:
            return None
        end_t = self._now()
        if end_t is None and g.shots:
            end_t = max(g.shots[-1].pair.frames[0].timestamp, g.shots[-1].pair.frames[1].timestamp)
        if outcome is not None and end_t is not None:
            g.memory.append({"t": end_t, "event": "learn", "trial": g.trial, "success": bool(success),
                             "changed": int(getattr(outcome, "learned_points", 0))})
        summary = {"strategy": g.strategy, "trial": g.trial, "success": bool(success), "reason": reason,
                   "goal_px": None if goal_px is None else [_finite(float(v)) for v in goal_px],
                   "begin_t": g.begin_t, "end_t": end_t, "phases": g.phases, "memory": g.memory}
        kept = None
        if g.shots and self.wanted(g.trial, success):
            kept = self._write(g, summary)
        with open(index_path(self.directory, g.strategy), "a", encoding="utf-8") as fh:
            fh.write(json.dumps({**summary, "kept": None if kept is None else kept.name}) + "\n")
        return kept

    def _write(self, g: _Grasp, summary: dict) -> Path:
        stem = f"{g.strategy}-{g.trial:04d}"
        shots = [shot_dict(n, s) for n, s in enumerate(g.shots)]
        if self.record_format == "mcap":
            from tools.export.messages import grasp_messages, memory_messages, sorted_messages
            from tools.export.mcapfile import write_mcap

            params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]

            def jpeg(n: int, cam: int) -> bytes:
                ok, data = cv2.imencode(".jpg", g.shots[n].pair.frames[cam].image, params)
                if not ok:
                    raise ValueError(f"cannot encode pair {n} camera {cam + 1} as JPEG")
                return data.tobytes()

            kept = self.directory / f"{stem}.mcap"
            write_mcap(kept, sorted_messages([*grasp_messages(summary, shots, jpeg), *memory_messages(g.memory)]),
                       metadata={"rvm2": {"kind": "grasp", "strategy": g.strategy, "trial": str(g.trial)}})
        else:
            kept = self.directory / stem
            with SessionRecorder(kept, overwrite=True) as rec:
                for shot in g.shots:
                    rec.add(shot.pair)
            (kept / SHOTS_FILE).write_text("".join(json.dumps(s) + "\n" for s in shots), encoding="utf-8")
            (kept / GRASP_FILE).write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
        self._video(self.directory / f"{stem}.mp4", g, summary["success"], summary["reason"], summary["goal_px"])
        self.kept.append(kept)
        log.info("kept grasp %s %d (%s) in %s", g.strategy, g.trial, "success" if summary["success"] else "failure", kept)
        return kept

    def _video(self, path: Path, g: _Grasp, success: bool, reason: str, goal_px: list[float] | None) -> str | None:
        frames = [annotate(s.pair, s.obs, f"{g.strategy} trial {g.trial}: {s.phase}", goal_px) for s in g.shots]
        verdict = annotate_verdict(frames[-1].copy(), success, reason)
        try:  # the verdict shown for a second at the end
            return write_video(path, [*frames, *[verdict] * int(VIDEO_FPS)], VIDEO_FPS)
        except CameraError as exc:
            log.warning("%s: the recording holds the frames", exc)
            return None


def shot_dict(n: int, shot: _Shot) -> dict[str, Any]:
    """One stereo pair of a recorded grasp as ``shots.jsonl`` holds it."""
    return {"pair": n, "t": [float(f.timestamp) for f in shot.pair.frames], "phase": shot.phase,
            "observation": observation_dict(shot.obs), "truth": shot.truth}


def twin_truth(twin: Any) -> Callable[[], dict]:
    """A ``truth`` sampler for :class:`GraspRecorder`: the twin's ground truth now
    (``sim_twin.twin.truth.ground_truth``) and its fingers, as JSON."""
    from sim_twin.twin.truth import ground_truth

    def sample() -> dict:
        gt = ground_truth(twin)
        return {"t": float(gt.time), "gripper_mm": list(gt.gripper_mm), "object_mm": list(gt.object_mm),
                "gripper_uv": [None if uv is None else list(uv) for uv in gt.gripper.uv],
                "gripper_blob_uv": [None if uv is None else list(uv) for uv in gt.gripper_blob_uv],
                "object_uv": [None if uv is None else list(uv) for uv in gt.object.uv], "held": bool(gt.held),
                "commanded_joints": [float(v) for v in gt.commanded_joints],
                "physical_joints": [float(v) for v in gt.physical_joints],
                "fingers_mm": [float(v) for v in twin.finger_positions_mm()]}

    return sample


def load_shots(session: str | Path) -> tuple[list[dict], dict]:
    """A kept grasp's ``shots.jsonl`` and ``grasp.json`` (empty where the session has
    none: a plain ``rvm2 vision record`` session)."""
    d = Path(session)
    shots = [json.loads(line) for line in (d / SHOTS_FILE).read_text(encoding="utf-8").splitlines() if line.strip()] \
        if (d / SHOTS_FILE).is_file() else []
    grasp = json.loads((d / GRASP_FILE).read_text(encoding="utf-8")) if (d / GRASP_FILE).is_file() else {}
    return shots, grasp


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


__all__ = ["GraspRecorder", "KEEP_MODES", "RECORD_FORMATS", "RecordingObserver", "annotate", "index_path", "load_shots",
           "observation_dict", "parse_keep", "twin_truth"]
