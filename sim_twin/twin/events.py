"""Scene events: changes of the twin's scene for experiments.

An :class:`Event` is ``target.field op value [/trial] [@trial]``, e.g.
``"camera1.yaw+5@100"``: turn camera 1 by 5 degrees before trial 100, or
``"light.level*0.6@100"``: dim the lamp by 40 %. A drift, ``"camera1.yaw+0.05/trial@50"``,
changes a little before every trial from trial 50 on (issue 9's slow change). Events come from the scene file
(``events = [...]`` strings or ``[[events]]`` tables, see ``docs/scene.md``) or from the
command line (``rvm2 campaign --event``); :meth:`Twin.apply_event
<sim_twin.twin.twin.Twin.apply_event>` applies one now and :meth:`Twin.apply_events_for_trial
<sim_twin.twin.twin.Twin.apply_events_for_trial>` those scheduled for a trial.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from movemaster.tomlconf import setting

_EVENT_RE = re.compile(
    r"^\s*(?P<target>[A-Za-z_][\w]*)\.(?P<field>[A-Za-z_][\w]*)"
    r"(?:\s*(?P<op>[-+=*])\s*(?P<value>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?))?"
    r"(?P<per>\s*/\s*trial)?"
    r"\s*(?:@\s*(?P<trial>\d+))?\s*$"
)
#: The grammar, for error messages and the docs.
EVENT_GRAMMAR = "TARGET.FIELD[OP VALUE][/trial][@TRIAL]"
CAMERA_FIELDS = ("x", "y", "z", "yaw", "pitch", "roll", "focal", "fx", "fy", "cx", "cy",
                 "k1", "k2", "p1", "p2", "k3", "noise", "pixel_noise",
                 "white_balance_r", "white_balance_g", "white_balance_b")
JOINT_FIELDS = ("waist", "shoulder", "elbow", "pitch", "roll")
OBJECT_FIELDS = ("random",)
#: ``light.*``: the lamp (``[render]`` light_level, light_direction as azimuth and
#: elevation in degrees, shadows on (value != 0) or off).
LIGHT_FIELDS = ("level", "azimuth", "elevation", "shadows")
#: ``render.*``: the cameras' image effects, event field -> ``[render]`` key.
RENDER_FIELDS = {"exposure": "exposure_drift", "defocus": "defocus_px", "jpeg": "jpeg_quality"}
#: ``timing.*``: the frame sources, event field -> ``[timing]`` key.
TIMING_FIELDS = {"drop": "drop_probability", "delay": "camera2_delay_s"}
#: Scene-wide event targets and their fields.
SCENE_TARGETS = {"light": LIGHT_FIELDS, "render": tuple(RENDER_FIELDS), "timing": tuple(TIMING_FIELDS)}


@dataclass(frozen=True)
class Event:
    """A scene change: ``target.field op value [@trial]``.

    Targets and fields:

    * ``cameraN`` (or a camera's name): ``x y z`` (mount, mm, turret frame), ``yaw pitch
      roll`` (deg), ``focal`` (fx and fy together, px), ``fx fy cx cy``, ``k1 k2 p1 p2 k3``,
      ``noise`` (px), ``pixel_noise``, ``white_balance_r white_balance_g white_balance_b``
      (one gain of the camera's white balance: ``camera1.white_balance_r*1.1@100`` casts
      camera 1's frames 10 % redder).
    * ``joint``: ``waist shoulder elbow pitch roll``: a mechanical offset (deg) between
      the commanded and the physical joint; WH still reports the commanded kinematics.
    * ``object.random``: place the object at a new random position (no value).
    * ``light``: ``level`` (the lamp, 1 = the scene's), ``azimuth`` and ``elevation`` of
      the light direction (deg; azimuth 0 = +Y, + toward +X), ``shadows`` (1 on, 0 off).
    * ``render``: ``exposure`` (drift std), ``defocus`` (px), ``jpeg`` (quality, 0 off).
    * ``timing``: ``drop`` (frame-drop probability), ``delay`` (camera 2's delay, s).

    Operators: ``+`` and ``-`` add, ``=`` sets, ``*`` scales. ``trial`` says before which
    trial the caller should apply it; :meth:`Twin.apply_event` applies it now. A drift
    (``/trial``, ``per_trial``) is applied again before every later trial, so that
    ``camera1.yaw+0.05/trial@50`` has turned the camera by 0.05 * (n - 49) degrees by trial
    n; it adds or scales (``=`` would not drift) and starts at trial 1 without ``@``.
    """

    target: str = setting(doc="cameraN or a camera's name, joint, object, light, render or timing")
    field: str = setting(doc="what changes: a field of the target (listed below)")
    op: Literal["+", "-", "=", "*"] = setting("=", doc="+ and - add, = sets, * scales")
    value: float | None = setting(None, doc="the operand; none for object.random")
    trial: int | None = setting(None, ge=0, doc="applied before this trial (the campaign counts from 1); none: when the caller says")
    per_trial: bool = setting(False, doc="a drift: applied again before every trial after the first (written /trial)")

    @classmethod
    def parse(cls, text: str) -> Event:
        """Parse ``"camera1.yaw+5@100"``; :class:`ValueError` with the grammar otherwise."""
        m = _EVENT_RE.match(text)
        if not m:
            raise ValueError(
                f"cannot parse scene event {text!r}: expected {EVENT_GRAMMAR}, "
                "e.g. 'camera1.yaw+5@100', 'joint.shoulder+2', 'object.random@50'"
            )
        op, value = m.group("op"), m.group("value")
        trial = int(m.group("trial")) if m.group("trial") else None
        per_trial = m.group("per") is not None
        if per_trial and trial is None:
            trial = 1
        ev = cls(m.group("target"), m.group("field"), op or "=", float(value) if value is not None else None, trial,
                 per_trial)
        ev.validate()
        return ev

    def validate(self) -> None:
        """Raise :class:`ValueError` for an unknown field or a missing value."""
        if self.per_trial:
            if self.target == "object" or self.op == "=" or self.value is None:
                raise ValueError(f"event {self}: a drift (/trial) adds or scales a value ('+', '-' or '*')")
            if self.trial is None:
                raise ValueError(f"event {self}: a drift (/trial) needs the trial it starts at")
        if self.target == "object":
            if self.field not in OBJECT_FIELDS:
                raise ValueError(f"event {self}: the object only knows 'object.random'")
            return
        if self.op not in "+-=*":
            raise ValueError(f"event {self}: unknown operator {self.op!r}")
        if self.value is None:
            raise ValueError(f"event {self}: needs an operator and a value")
        if self.target == "joint":
            if self.field not in JOINT_FIELDS:
                raise ValueError(f"event {self}: joint field must be one of {', '.join(JOINT_FIELDS)}")
        elif self.target in SCENE_TARGETS:
            if self.field not in SCENE_TARGETS[self.target]:
                raise ValueError(f"event {self}: {self.target} field must be one of {', '.join(SCENE_TARGETS[self.target])}")
        elif self.field not in CAMERA_FIELDS:
            raise ValueError(f"event {self}: camera field must be one of {', '.join(CAMERA_FIELDS)}")

    def apply_to(self, old: float) -> float:
        """The new value of a field that was ``old``."""
        v = float(self.value if self.value is not None else 0.0)
        return {"+": old + v, "-": old - v, "=": v, "*": old * v}[self.op]

    def __str__(self) -> str:
        s = f"{self.target}.{self.field}"
        if self.value is not None:
            s += f"{self.op}{self.value:g}"
        if self.per_trial:
            s += "/trial"
        if self.trial is not None:
            s += f"@{self.trial}"
        return s


def events_due(events: Iterable[Event], trial: int) -> list[Event]:
    """The events to apply before ``trial`` (in their given order): those scheduled for it
    and every drift that has started."""
    return [e for e in events
            if e.trial == trial or (e.per_trial and e.trial is not None and trial > e.trial)]


def events_through(events: Iterable[Event], trial: int) -> list[Event]:
    """Every application due before trials 0..``trial``, in order (a drift once per trial):
    what brings a fresh scene to where it stood after ``trial``, for a resumed campaign."""
    events = list(events)
    return [e for i in range(trial + 1) for e in events_due(events, i)]
