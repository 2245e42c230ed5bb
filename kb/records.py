"""Per-grasp records of a campaign and the figures computed from them (pure functions).

The keys of :class:`TrialRecord` are the campaign file's schema: every record in the
JSON list ``trials`` and every CSV row has them.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from movemaster.outfiles import naming, open_output

SCHEMA_VERSION = 2
#: Fields renamed since schema 1 (read back under their new names).
RENAMED_FIELDS = {"final_error_px": "approach_error_px"}


@dataclass
class TrialRecord:
    """One grasp: what the campaign writes per trial."""

    strategy: str
    index: int  # 1-based trial number
    success: bool
    approach_motions: int  # every motion until the approach target was reached, test motions included
    test_motions: int
    used_kb: bool
    first_error_px: float | None  # after the first motion, the larger of the two cameras
    approach_error_px: float | None  # in the images, at the end of the approach (the larger camera)
    sim_seconds: float  # motions, wire time, frame and processing time of the whole cycle
    grasp_motions: int = 0  # descent, grasp servo, lift and put-down motions
    approach_seconds: float | None = None  # simulated seconds until the approach target was reached
    recall_close: bool = False  # the recalled motion alone reached the target
    kb_filled: int = 0  # support points holding data after this trial
    #: Against the twin's ground truth (None on a real arm), mm: the tool point at the
    #: end of the approach against the point hover_mm above the object's point, its
    #: horizontal part, and the tool point when the gripper closed against the grasp
    #: point (grasp_mm above the object's point): "the 3-D error".
    approach_error_mm: float | None = None
    hover_lateral_mm: float | None = None
    grasp_error_mm: float | None = None
    grasp_error_px: float | None = None  # in the images, when the gripper closed (the larger camera)
    #: The part of the approach's last error no motion could change (px, the larger
    #: camera's; kb.servo_maths.reachable_part), set aside: approach_error_px is the rest.
    approach_unreachable_px: float | None = None
    object: str = ""  # the object grasped (scene name), where the scene has several
    looks: int = 0  # stereo looks of the whole grasp (each a frame time on a real arm)
    straight_descent: bool = False  # the descent went straight down to the depth the memory recalled
    recall_undone: bool = False  # the recall motion left the gripper further off and was undone
    #: The approach's last step was made on the straight descent's way down: the approach
    #: ended within GraspConfig.straight_handoff_px, approach_error_px is what it left.
    last_step_down: bool = False
    reason: str = ""
    events: list[str] = field(default_factory=list)
    seed: int = 0
    wall_seconds: float = 0.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


FIELDS = [f.name for f in dataclasses.fields(TrialRecord)]


def record_from_dict(d: dict) -> TrialRecord:
    """A record from its dict, of this schema or an earlier one (renamed fields mapped,
    fields no longer kept dropped)."""
    d = {RENAMED_FIELDS.get(k, k): v for k, v in d.items()}
    return TrialRecord(**{k: v for k, v in d.items() if k in FIELDS})


def moving_average(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing moving average (shorter windows at the start)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    out = np.empty_like(v)
    for i in range(v.size):
        lo = max(0, i + 1 - window)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def _mean(xs: Iterable[float | None]) -> float | None:
    vals = [float(x) for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.mean(vals)) if vals else None


def _max(xs: Iterable[float | None]) -> float | None:
    vals = [float(x) for x in xs if x is not None]
    return float(np.max(vals)) if vals else None


def window(records: Sequence[TrialRecord], first: int, last: int) -> list[TrialRecord]:
    """Records with ``first <= index <= last`` (1-based, inclusive)."""
    return [r for r in records if first <= r.index <= last]


def window_summary(records: Sequence[TrialRecord]) -> dict:
    """Mean figures of a set of records."""
    return {
        "n": len(records),
        "success_rate": _mean(float(r.success) for r in records),
        "approach_motions": _mean(r.approach_motions for r in records),
        "test_motions": _mean(r.test_motions for r in records),
        "used_kb": _mean(float(r.used_kb) for r in records),
        "sim_seconds": _mean(r.sim_seconds for r in records),
        "approach_seconds": _mean(r.approach_seconds for r in records),
        "first_error_px": _mean(r.first_error_px for r in records),
        "grasp_motions": _mean(r.grasp_motions for r in records),
        "looks": _mean(r.looks for r in records),
        "straight_descent": _mean(float(r.straight_descent) for r in records),
        "last_step_down": _mean(float(r.last_step_down) for r in records),
        "approach_error_px_mean": _mean(r.approach_error_px for r in records if r.success),
        "approach_error_px_max": _max(r.approach_error_px for r in records if r.success),
        **spread("approach_error_mm", [r.approach_error_mm for r in records if r.success]),
        **spread("grasp_error_mm", [r.grasp_error_mm for r in records if r.success]),
    }


def spread(name: str, values: Iterable[float | None]) -> dict:
    """``name_median``, ``name_p95`` and ``name_max`` of the values that exist."""
    v = np.array([float(x) for x in values if x is not None])
    if v.size == 0:
        return {f"{name}_median": None, f"{name}_p95": None, f"{name}_max": None}
    return {f"{name}_median": float(np.median(v)), f"{name}_p95": float(np.percentile(v, 95)), f"{name}_max": float(v.max())}


def by_object(records: Sequence[TrialRecord]) -> dict[str, dict[str, dict]]:
    """Per strategy and object: grasps, success rate and the grasp-point error's spread."""
    out: dict[str, dict[str, dict]] = {}
    for r in records:
        out.setdefault(r.strategy, {}).setdefault(r.object or "object", []).append(r)  # type: ignore[arg-type]
    return {s: {o: {"n": len(rs), "success_rate": _mean(float(r.success) for r in rs),
                    **spread("grasp_error_mm", [r.grasp_error_mm for r in rs if r.success])}
                for o, rs in objs.items()} for s, objs in out.items()}


def by_strategy(records: Sequence[TrialRecord]) -> dict[str, list[TrialRecord]]:
    out: dict[str, list[TrialRecord]] = {}
    for r in records:
        out.setdefault(r.strategy, []).append(r)
    return out


def summarize(records: Sequence[TrialRecord], *, early: tuple[int, int], late: tuple[int, int]) -> dict:
    """Per strategy: all trials, the early and the late window; paper/baseline ratios."""
    out: dict = {"early": list(early), "late": list(late), "strategies": {}}
    groups = by_strategy(records)
    for name, recs in groups.items():
        out["strategies"][name] = {
            "all": window_summary(recs),
            "early": window_summary(window(recs, *early)),
            "late": window_summary(window(recs, *late)),
        }
    s = out["strategies"]
    if "paper" in s and "trial-and-error" in s:
        p, t = s["paper"]["late"], s["trial-and-error"]["late"]
        if p["approach_motions"] is not None and t["approach_motions"]:
            out["late_motion_ratio"] = p["approach_motions"] / t["approach_motions"]
        if p["sim_seconds"] is not None and t["sim_seconds"]:
            out["late_seconds_ratio"] = p["sim_seconds"] / t["sim_seconds"]
        if p["approach_seconds"] is not None and t["approach_seconds"]:
            out["late_approach_seconds_ratio"] = p["approach_seconds"] / t["approach_seconds"]
    return out


def recovery(records: Sequence[TrialRecord], event_trial: int, *, baseline: int = 20, within: int = 40, factor: float = 1.25, smooth: int = 10) -> dict:
    """How fast a strategy regains its skill after an event at ``event_trial``.

    Baseline: the mean approach motions of the ``baseline`` trials before the event.
    Back: the first trial after the event at which the trailing ``smooth``-trial mean
    (of trials from the event on) is within ``factor`` times the baseline. Also counts
    the failed grasps after the event.
    """
    recs = sorted(records, key=lambda r: r.index)
    before = [r.approach_motions for r in recs if event_trial - baseline <= r.index < event_trial]
    after = [r for r in recs if r.index >= event_trial]
    base = float(np.mean(before)) if before else float("nan")
    back_at = None
    motions = [r.approach_motions for r in after]
    for k in range(smooth - 1, len(after)):
        if np.mean(motions[k - smooth + 1 : k + 1]) <= factor * base:
            back_at = after[k].index
            break
    window_recs = [r for r in after if r.index < event_trial + within]
    return {
        "event_trial": event_trial,
        "baseline_motions": base,
        "threshold_motions": factor * base,
        "back_at_trial": back_at,
        "trials_to_recover": None if back_at is None else back_at - event_trial + 1,
        "recovered_within": back_at is not None and back_at < event_trial + within,
        "failures_after_event": sum(not r.success for r in after),
        "failures_within": sum(not r.success for r in window_recs),
        "peak_motions_after": float(max(motions)) if motions else None,
    }


def write_json(path: str | Path, records: Sequence[TrialRecord], meta: dict) -> None:
    """The campaign file: ``{"schema": 1, "meta": ..., "summary": ..., "trials": [...]}``."""
    doc = {"schema": SCHEMA_VERSION, **meta, "trials": [r.to_dict() for r in records]}
    text = json.dumps(doc, indent=1, default=json_default)
    with naming(path), open_output(path, "w") as fh:
        fh.write(text)


def write_csv(path: str | Path, records: Sequence[TrialRecord]) -> None:
    with naming(path), open_output(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        for r in records:
            row = r.to_dict()
            row["events"] = ";".join(row["events"])
            w.writerow(row)


def read_json(path: str | Path) -> tuple[list[TrialRecord], dict]:
    """Read a campaign file back: its records and the rest of the document."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    trials = doc.pop("trials")
    return [record_from_dict(t) for t in trials], doc


def json_default(obj: object) -> object:
    """``json.dumps``' default for numpy scalars and arrays in records."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON-serialisable: {type(obj)}")
