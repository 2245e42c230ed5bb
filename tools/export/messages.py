"""A recording as messages: pure functions from what a run wrote (a grasp's shots, a
session log's records, a campaign's trial records) to :class:`Message` values, which
:mod:`.mcapfile` writes. Nothing here touches a file.

Times are seconds on the recording's own clock (the twin's simulated clock for a
campaign, the log's ``t`` for a session log: docs/recordings.md says which).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from movemaster.model import JOINT_NAMES

from . import schemas

#: The twin's finger joints in its URDF (``sim_twin.twin.urdf.FINGER_JOINTS``; a test
#: checks they agree): prismatic, metres from the gripper axis.
FINGER_JOINTS = ("finger_a", "finger_b")
CAMERAS = ("camera1", "camera2")
TARGETS = ("gripper", "object")
#: Annotation colours (RGBA 0..1): the marker green, the object orange, the truth white.
TARGET_RGBA = {"gripper": (0.24, 0.86, 0.24, 1.0), "object": (1.0, 0.55, 0.0, 1.0)}
TRUTH_RGBA = (1.0, 1.0, 1.0, 1.0)
CLEAR_RGBA = (0.0, 0.0, 0.0, 0.0)
TEXT_BACKGROUND_RGBA = (0.0, 0.0, 0.0, 0.6)
#: Uncertainty circles are drawn at this many sigma (as in the videos:
#: ``tools.campaign.recording.SIGMA_CIRCLE``), never smaller than MIN_CIRCLE_PX across.
SIGMA_CIRCLE = 3.0
MIN_CIRCLE_PX = 4.0
#: Size of the truth crosses (px, arm length) and of the labels' font (px).
CROSS_PX = 6.0
FONT_PX = 12.0
#: The arm's frame: the world frame of the twin (the base on the table, metres).
BASE_FRAME = "base"


@dataclass(frozen=True)
class Message:
    """One message: its topic, time (s), type (a key of :data:`schemas.ROS2` or
    :data:`schemas.JSON`) and content (the ROS 2 message's fields as a dict, or the JSON
    object). ``raw``: the encoded bytes as they are (copied from another MCAP file)."""

    topic: str
    t: float
    schema: str
    data: Mapping[str, Any]
    raw: bytes | None = None


def topic(prefix: str, name: str) -> str:
    """``name`` under ``prefix`` (``""`` or ``/paper``)."""
    return f"{prefix}{name}"


def stamp(t: float) -> dict[str, int]:
    """A ``builtin_interfaces/Time`` for ``t`` seconds (never negative)."""
    ns = max(0, int(round(t * 1e9)))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def header(t: float, frame_id: str) -> dict[str, Any]:
    return {"stamp": stamp(t), "frame_id": frame_id}


def joint_state(t: float, degrees: Sequence[float], fingers_mm: Sequence[float] | None = None) -> dict[str, Any]:
    """A ``sensor_msgs/JointState``: the arm's joints (degrees in, radians out, in the
    URDF's names and sign) and, if given, the fingers (mm in, metres out)."""
    names = list(JOINT_NAMES[: len(degrees)])
    pos = [math.radians(float(d)) for d in degrees]
    if fingers_mm is not None:
        names += list(FINGER_JOINTS)
        pos += [float(f) * 1e-3 for f in fingers_mm]
    return {"header": header(t, BASE_FRAME), "name": names, "position": pos, "velocity": [], "effort": []}


def _rgba(c: Sequence[float]) -> dict[str, float]:
    return dict(zip("rgba", (float(v) for v in c)))


def _point2(uv: Sequence[float]) -> dict[str, float]:
    return {"x": float(uv[0]), "y": float(uv[1])}


def detection_annotations(t: float, cam: int, observation: Mapping[str, Any]) -> dict[str, Any]:
    """Foxglove ``ImageAnnotations`` of camera ``cam``: each valid target's position as a
    circle of its 3-sigma uncertainty, and a label (its sigma, or why it is not valid)."""
    circles, texts = [], []
    for name in TARGETS:
        tp = observation.get(name) or {}
        uv = (tp.get("uv") or [None, None])[cam]
        sigma = (tp.get("sigma") or [None, None])[cam]
        colour = TARGET_RGBA[name]
        if uv is not None:
            d = max(MIN_CIRCLE_PX, 2.0 * SIGMA_CIRCLE * sigma) if sigma is not None else MIN_CIRCLE_PX
            circles.append({"timestamp": stamp(t), "position": _point2(uv), "diameter": d, "thickness": 1.0,
                            "fill_color": _rgba(CLEAR_RGBA), "outline_color": _rgba(colour)})
            label = name if sigma is None else f"{name} {SIGMA_CIRCLE:g}σ={SIGMA_CIRCLE * sigma:.2f} px"
            at = (uv[0] + d / 2.0 + 2.0, uv[1])
        else:
            kind = (tp.get("kinds") or ["", ""])[cam] or "not seen"
            label, at = f"{name}: {kind}", (4.0, FONT_PX * (2 + TARGETS.index(name)))
        texts.append({"timestamp": stamp(t), "position": _point2(at), "text": label, "font_size": FONT_PX,
                      "text_color": _rgba(colour), "background_color": _rgba(TEXT_BACKGROUND_RGBA)})
    return {"circles": circles, "points": [], "texts": texts}


def truth_annotations(t: float, cam: int, truth: Mapping[str, Any]) -> dict[str, Any]:
    """Foxglove ``ImageAnnotations``: the twin's exact image points as white crosses."""
    points = []
    for key in ("gripper_blob_uv", "object_uv"):
        uv = (truth.get(key) or [None, None])[cam]
        if uv is None:
            continue
        u, v = uv
        cross = [(u - CROSS_PX, v), (u + CROSS_PX, v), (u, v - CROSS_PX), (u, v + CROSS_PX)]
        points.append({"timestamp": stamp(t), "type": 4, "points": [_point2(p) for p in cross],  # LINE_LIST
                       "outline_color": _rgba(TRUTH_RGBA), "outline_colors": [], "fill_color": _rgba(CLEAR_RGBA),
                       "thickness": 1.0})
    return {"circles": [], "points": points, "texts": []}


def grasp_messages(grasp: Mapping[str, Any], shots: Sequence[Mapping[str, Any]], jpeg: Callable[[int, int], bytes],
                   prefix: str = "") -> Iterator[Message]:
    """One recorded grasp: per stereo pair both images (``jpeg(pair, camera)`` gives
    the JPEG bytes), the detections with their uncertainty, the phase where it changes,
    the commanded joints and, from the twin, the true joints, positions and image
    points; then the grasp's summary (``grasp``: the recording's ``grasp.json``)."""
    phase = None
    for shot in shots:
        n, times = int(shot["pair"]), shot["t"]
        t = float(min(times))
        for cam, name in enumerate(CAMERAS):
            tc = float(times[cam])
            yield Message(topic(prefix, f"/{name}/image/compressed"), tc, schemas.COMPRESSED_IMAGE,
                          {"header": header(tc, name), "format": "jpeg", "data": jpeg(n, cam)})
            obs = shot.get("observation")
            if obs is not None:
                yield Message(topic(prefix, f"/{name}/annotations"), tc, schemas.IMAGE_ANNOTATIONS,
                              detection_annotations(tc, cam, obs))
            truth = shot.get("truth")
            if truth is not None:
                yield Message(topic(prefix, f"/truth/{name}/annotations"), tc, schemas.IMAGE_ANNOTATIONS,
                              truth_annotations(tc, cam, truth))
        if shot.get("observation") is not None:
            yield Message(topic(prefix, "/detections"), t, "rvm2/Detections",
                          {"pair": n, "phase": shot.get("phase"), **shot["observation"]})
        if shot.get("phase") is not None and shot.get("phase") != phase:
            phase = shot.get("phase")
            yield Message(topic(prefix, "/grasp/phase"), t, schemas.STRING, {"data": str(phase)})
        truth = shot.get("truth")
        if truth is not None:
            tt = float(truth.get("t", t))
            yield Message(topic(prefix, "/joint_states"), tt, schemas.JOINT_STATE, joint_state(tt, truth["commanded_joints"]))
            yield Message(topic(prefix, "/truth/joint_states"), tt, schemas.JOINT_STATE,
                          joint_state(tt, truth["physical_joints"], truth.get("fingers_mm")))
            for key in ("gripper", "object"):
                x, y, z = (float(v) * 1e-3 for v in truth[f"{key}_mm"])
                yield Message(topic(prefix, f"/truth/{key}"), tt, schemas.POINT_STAMPED,
                              {"header": header(tt, BASE_FRAME), "point": {"x": x, "y": y, "z": z}})
            yield Message(topic(prefix, "/truth/image_points"), tt, "rvm2/TruthImagePoints",
                          {k: truth.get(k) for k in ("gripper_uv", "gripper_blob_uv", "object_uv", "held")})
    if shots:
        end = grasp.get("end_t")
        t_end = float(end) if end is not None else max(max(s["t"]) for s in shots)
        yield Message(topic(prefix, "/grasp"), t_end, "rvm2/Grasp",
                      {k: v for k, v in grasp.items() if k != "memory"})


def serial_messages(records: Iterable[Mapping[str, Any]], prefix: str = "") -> Iterator[Message]:
    """A session log's records (``movemaster.sessionlog.read_log``): each line as a
    ``std_msgs/String`` on ``/serial/tx`` or ``/serial/rx`` (the direction) at its ``t``,
    each event as JSON on ``/serial/events``."""
    for rec in records:
        kind, t = rec.get("kind"), float(rec["t"])
        if kind == "line":
            yield Message(topic(prefix, f"/serial/{rec['dir']}"), t, schemas.STRING, {"data": str(rec.get("line", ""))})
        elif kind == "event":
            yield Message(topic(prefix, "/serial/events"), t, "rvm2/SerialEvent",
                          {k: (v.decode("latin-1") if isinstance(v, bytes) else v) for k, v in rec.items() if k != "kind"})


def trial_messages(t: float, record: Mapping[str, Any], kb: Mapping[str, Any] | None = None,
                   appearance: Mapping[str, Any] | None = None, prefix: str = "") -> Iterator[Message]:
    """One trial's record (and its memory's statistics, its appearance state) as JSON on
    ``/trials`` at ``t`` (the trial's end)."""
    yield Message(topic(prefix, "/trials"), t, "rvm2/TrialRecord",
                  {"record": dict(record), "kb": None if kb is None else dict(kb),
                   "appearance": None if appearance is None else dict(appearance)})


def memory_messages(events: Iterable[Mapping[str, Any]], prefix: str = "") -> Iterator[Message]:
    """The memory's recall and learn events (each with its ``t``) as JSON on ``/memory/events``."""
    for event in events:
        yield Message(topic(prefix, "/memory/events"), float(event["t"]), "rvm2/MemoryEvent", dict(event))


def memory_events_from_record(record: Mapping[str, Any], t_start: float, t_end: float) -> list[dict[str, Any]]:
    """The memory's recall and learn of a trial that was not recorded, from its record:
    the recall at the trial's start, the learn at its end (the record keeps no finer time)."""
    i = int(record["index"])
    return [
        {"t": t_start, "event": "recall", "trial": i, "used": bool(record.get("used_kb")),
         "close": bool(record.get("recall_close")), "undone": bool(record.get("recall_undone")),
         "first_error_px": record.get("first_error_px")},
        {"t": t_end, "event": "learn", "trial": i, "success": bool(record.get("success")), "filled": record.get("kb_filled")},
    ]


def sorted_messages(messages: Iterable[Message]) -> list[Message]:
    """Time order (stable: messages of one instant keep their order)."""
    return sorted(messages, key=lambda m: m.t)
