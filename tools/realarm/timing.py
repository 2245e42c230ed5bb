"""The robot model's timing fitted to the barrier times of a recorded session; the probe
that records such a session; the override file the fit is written as.

``rvm2 fit-timing`` (``tools.cli.fit_timing``) is the command over this module.

A motion that was sent to an idle unit and followed by ``ER`` (:class:`tools.realarm.exchanges.Barrier`
with ``alone``) took, from sending it until the ``ER`` answered::

    barrier = motion time (the model) + wire time of the command and the reply + c

* motion time: :meth:`movemaster.model.RobotModel.move_duration` -- each joint's
  trapezoid (triangle for short moves) at speed ``joint_speed_deg_s[j] *
  speed_fractions[level]`` and acceleration ``joint_accel_deg_s2[j]`` (times
  ``low_accel_fraction`` at ``SP n,L``), the slowest joint's; a gripper move takes
  ``gripper_seconds``;
* wire time: the command's and the reply's characters at the log's framing
  (:meth:`SerialSettings.wire_seconds`), computed, not fitted;
* ``c``: one constant, fitted: what the rest costs (the ER line's own wire time where the
  unit holds it back, the unit's and the host's reaction).

Fitted, by Levenberg-Marquardt on the logarithms (all positive): the five joint speeds at
SP 9, the speed fraction of SP 0..8 (SP 9's is 1 by definition of the speeds), the five
accelerations, the low-acceleration fraction, the gripper time; and ``c``. A setting the
session does not exercise (a joint that never moved alone, an SP level never used) keeps
its base value and is reported as not measured. Samples whose residual exceeds
:data:`OUTLIER_SIGMAS` robust standard deviations (a real machine's hiccup) are dropped
once and the fit repeated.

The probe (:func:`probe_plan`, :func:`run_probe`) homes the arm and moves each joint alone
out and back from the nest, short (triangular profiles: the accelerations) and long
(cruising: the speeds) at SP 9 and at SP 4, the waist at every SP level, short moves at
low acceleration (``SP 9,L``) and the gripper, each followed by ``ER``. The override file
(:func:`override_text`) is a robot-model TOML that :func:`movemaster.model.load_model`
loads, with the fit's residuals in comments.
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from movemaster.errors import ProtocolError
from movemaster.errors import LimitError
from movemaster.model import (JOINT_NAMES, N_JOINTS, SPEED_LEVELS, RobotModel, SerialSettings, nest_phases,
                              nest_switch_deg)
from movemaster.protocol import parse_command, parse_pose

from .exchanges import GRIPPER_COMMANDS, Session

log = logging.getLogger(__name__)

#: Motions whose time the model gives from the command alone.
FITTED_COMMANDS = frozenset({"MJ", "DJ"}) | GRIPPER_COMMANDS
#: Residuals beyond this many robust standard deviations (and :data:`OUTLIER_FLOOR_S`) are dropped.
OUTLIER_SIGMAS = 6.0
OUTLIER_FLOOR_S = 0.005
#: Huber weighting: residuals beyond this many robust standard deviations count linearly,
#: so a few delayed answers (a busy host) do not pull the fit; rounds of reweighting.
HUBER_K = 1.5
HUBER_ROUNDS = 4
#: A parameter whose column of the Jacobian is smaller than this (seconds per unit of its
#: logarithm) is not measured by the session.
SENSITIVITY_FLOOR = 1e-6
#: A direction of the parameters whose singular value is below this fraction of the largest
#: is one the samples do not determine.
DEGENERATE_RATIO = 1e-6
#: Levenberg-Marquardt iterations and the relative cost change that ends them.
MAX_ITERATIONS = 200
TOLERANCE = 1e-12
#: Step of the numerical derivative, in the logarithm of a parameter.
LOG_STEP = 1e-6

N_LEVELS = SPEED_LEVELS[1] - SPEED_LEVELS[0] + 1
#: Parameter names, in the order of the fit's vector.
PARAM_NAMES: tuple[str, ...] = (
    tuple(f"joint_speed_deg_s[{j}]" for j in JOINT_NAMES)
    + tuple(f"joint_accel_deg_s2[{j}]" for j in JOINT_NAMES)
    + tuple(f"speed_fractions[{k}]" for k in range(N_LEVELS - 1))
    + ("low_accel_fraction", "gripper_seconds", "c")
    + ("nest_search_fraction", "nest_z_backoff_deg", "nest_z_speed_deg_s")
)
_V, _A, _F = slice(0, 5), slice(5, 10), slice(10, 10 + N_LEVELS - 1)
_LAM, _G, _C = 10 + N_LEVELS - 1, 11 + N_LEVELS - 1, 12 + N_LEVELS - 1
_NF, _NB, _NZ = _C + 1, _C + 2, _C + 3
#: NT's settings, in the order they are held at the base's value when the samples do not
#: separate them: the crawl speed first (NT's time has the back-off only as backoff/speed
#: plus a shorter return, so barrier times never tell the two apart), then the back-off,
#: then the search fraction.
NEST_KEYS = ("nest_z_speed_deg_s", "nest_z_backoff_deg", "nest_search_fraction")
_NEST_HOLD_ORDER = (_NZ, _NB, _NF)
#: NT samples from fewer distinct starts than this leave NT's settings at the base's value:
#: one start gives one time, which the search fraction and the back-off share.
MIN_NEST_STARTS = 2
#: Two NT start poses closer than this (largest joint difference, deg) count as one start.
NEST_START_TOL_DEG = 0.5


@dataclass
class Sample:
    """One barrier time the model predicts: a joint move or a gripper move."""

    command: str
    index: int  # the motion's position among the host lines
    seconds: float  # measured barrier time
    wire: float  # computed wire time of the command and the ER reply
    delta: tuple[float, ...] = (0.0,) * N_JOINTS
    level: int = SPEED_LEVELS[1]
    high_accel: bool = True
    gripper: bool = False
    #: NT: the joint angles it started from (None: not an NT).
    start: tuple[float, ...] | None = None

    @property
    def group(self) -> str:
        """``SP 9 H waist``, ``GO/GC``, ``NT``: what the sample measures."""
        if self.gripper:
            return "GO/GC"
        if self.start is not None:
            return "NT"
        joints = "+".join(n for n, d in zip(JOINT_NAMES, self.delta) if d) or "none"
        return f"SP {self.level} {'H' if self.high_accel else 'L'} {joints}"


def _delta(mnemonic: str, text: str) -> tuple[float, ...] | None:
    try:
        args = parse_command(text).args
    except ProtocolError:
        return None
    if mnemonic == "MJ":
        return tuple(float(a) for a in args)
    joint, degrees = int(args[0]), float(args[1])
    return tuple(float(degrees) if j == joint - 1 else 0.0 for j in range(N_JOINTS))


def _tool_length(text: str) -> float | None:
    try:
        return float(parse_command(text).args[0])
    except (ProtocolError, ValueError, IndexError):
        return None


def nest_starts(session: Session, model: RobotModel) -> dict[int, tuple[float, ...]]:
    """The joint angles each NT of ``session`` started from, where the log gives them, by
    the NT's host-line index: the joint count since an earlier NT (at ``model``'s nest)
    plus every MJ and DJ since, or a WH reply read since the last motion the count cannot
    follow (joints by ``model``'s inverse kinematics, elbow up, at the tool length of the
    last TL). A motion the count cannot follow (MP, MO, DS, ...) or an ER other than 0
    makes the pose unknown until the next NT or WH."""
    status = {b.motion.index: b.status for b in session.barriers()}
    tool = model.tool_length_mm
    joints: list[float] | None = None
    out: dict[int, tuple[float, ...]] = {}
    for ex in session.exchanges:
        m = ex.mnemonic
        if ex.partial or m is None:
            continue
        if m == "TL":
            tool = _tool_length(ex.text) if _tool_length(ex.text) is not None else tool
        elif m == "WH" and ex.replies and joints is None:
            try:
                x, y, z, pitch, roll = parse_pose(ex.replies[0].text)
                joints = list(model.with_tool_length(tool).inverse(x, y, z, pitch, roll, check=False))
            except (ProtocolError, LimitError, ValueError):
                joints = None
        elif ex.motion:
            if status.get(ex.index, 0) != 0:
                joints = None
            elif m == "NT":
                if joints is not None:
                    out[ex.index] = tuple(round(q, 3) for q in joints)
                joints = list(model.nest_joints_deg)
            elif m in ("MJ", "DJ") and joints is not None and (d := _delta(m, ex.text)) is not None:
                joints = [q + dq for q, dq in zip(joints, d)]
            elif m not in GRIPPER_COMMANDS:
                joints = None
    return out


def samples_from(session: Session, framing: SerialSettings | None = None, *, wire: bool = True,
                 model: RobotModel | None = None) -> list[Sample]:
    """The fit's samples: MJ, DJ, GO and GC barriers of ``session`` sent to an idle unit,
    answered ER 0, after an SP; with ``model``, also the NTs whose start it can tell
    (:func:`nest_starts`). ``framing`` (default: the log's) gives the wire time."""
    framing = framing or session.framing or SerialSettings()
    starts = nest_starts(session, model) if model is not None else {}
    out = []
    for b in session.barriers():
        m = b.motion.mnemonic
        if m == "NT" and b.alone and b.status == 0 and b.motion.index in starts:
            w = framing.wire_seconds(len(b.motion.raw) + len(b.er.replies[0].raw)) if wire else 0.0
            out.append(Sample(m, b.motion.index, b.seconds, w, start=starts[b.motion.index]))
            continue
        if not b.alone or b.status != 0 or m not in FITTED_COMMANDS or b.motion.partial:
            continue
        w = framing.wire_seconds(len(b.motion.raw) + len(b.er.replies[0].raw)) if wire else 0.0
        high = b.motion.high_accel is not False
        if m in GRIPPER_COMMANDS:
            out.append(Sample(m, b.motion.index, b.seconds, w, gripper=True, high_accel=high))
            continue
        if b.motion.level is None:
            continue  # the speed in force is unknown before the first SP
        delta = _delta(m, b.motion.text)
        if delta is None or not any(delta):
            continue
        out.append(Sample(m, b.motion.index, b.seconds, w, delta, b.motion.level, high))
    return out


def initial_vector(model: RobotModel) -> np.ndarray:
    """The fit's start: the base model's timing (SP 9's fraction folded into the speeds)."""
    f = np.asarray(model.speed_fractions, float)
    top = f[-1]
    theta = np.empty(len(PARAM_NAMES))
    theta[_V] = np.log(np.asarray(model.joint_speed_deg_s, float) * top)
    theta[_A] = np.log(np.asarray(model.joint_accel_deg_s2, float))
    theta[_F] = np.log(f[:-1] / top)
    theta[_LAM] = math.log(model.low_accel_fraction)
    theta[_G] = math.log(max(model.gripper_seconds, 1e-3))
    theta[_C] = 0.0
    theta[_NF] = math.log(model.nest_search_fraction / top)  # of the speeds at SP 9 (top folded in)
    theta[_NB] = math.log(max(model.nest_z_backoff_deg, 1e-3))
    theta[_NZ] = math.log(model.nest_z_speed_deg_s)
    return theta


class _Problem:
    """The samples as arrays, and the predicted barrier times for a parameter vector."""

    def __init__(self, samples: list[Sample], model: RobotModel | None = None) -> None:
        self.nt = np.array([s.start is not None for s in samples], bool)
        self.starts = [s.start for s in samples if s.start is not None]
        if self.starts and model is None:
            raise ValueError("NT samples need the model (its nest and limit switches)")
        self.switch = nest_switch_deg(model) if model is not None else ()
        self.nest = model.nest_joints_deg if model is not None else ()
        self.dist = np.abs(np.array([s.delta for s in samples], float)).reshape(len(samples), N_JOINTS)
        self.level = np.array([s.level for s in samples], int)
        self.high = np.array([s.high_accel for s in samples], bool)
        self.grip = np.array([s.gripper for s in samples], bool)
        self.wire = np.array([s.wire for s in samples], float)
        self.measured = np.array([s.seconds for s in samples], float)

    def predict(self, theta: np.ndarray) -> np.ndarray:
        v, a = np.exp(theta[_V]), np.exp(theta[_A])
        fractions = np.append(np.exp(theta[_F]), 1.0)
        vel = v[None, :] * fractions[self.level][:, None]
        acc = a[None, :] * np.where(self.high, 1.0, math.exp(theta[_LAM]))[:, None]
        d = self.dist
        tri = 2.0 * np.sqrt(d / acc)
        trap = d / vel + vel / acc
        t = np.where(d <= vel * vel / acc, tri, trap)
        motion = np.where(self.grip, math.exp(theta[_G]), np.where(d > 0, t, 0.0).max(axis=1))
        if self.starts:
            motion[self.nt] = [self._nest_seconds(theta, s) for s in self.starts]
        return motion + self.wire + theta[_C]

    def _nest_seconds(self, theta: np.ndarray, start: tuple[float, ...]) -> float:
        speeds = np.exp(theta[_V]) * math.exp(theta[_NF])
        phases = nest_phases(start, switch=self.switch, nest=self.nest, speeds=speeds, accels=np.exp(theta[_A]),
                             backoff_deg=math.exp(theta[_NB]), z_speed_deg_s=math.exp(theta[_NZ]))
        return sum(p.seconds for p in phases)

    def jacobian(self, theta: np.ndarray, free: np.ndarray) -> np.ndarray:
        base = self.predict(theta)
        cols = []
        for i in np.flatnonzero(free):
            step = np.zeros_like(theta)
            step[i] = LOG_STEP if i != _C else 1e-7
            cols.append((self.predict(theta + step) - base) / step[i])
        return np.stack(cols, axis=1) if cols else np.zeros((len(base), 0))


def _levenberg_marquardt(problem: _Problem, theta: np.ndarray, free: np.ndarray,
                         weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted least squares of the residuals (``weights`` per sample, default 1)."""
    w = np.ones(len(problem.measured)) if weights is None else weights
    sw = np.sqrt(w)
    theta = theta.copy()
    r = (problem.predict(theta) - problem.measured) * sw
    cost = float(r @ r)
    damping = 1e-3
    for _ in range(MAX_ITERATIONS):
        J = problem.jacobian(theta, free) * sw[:, None]
        A = J.T @ J
        g = J.T @ r
        improved = False
        for _ in range(30):
            M = A + damping * np.diag(np.diag(A) + 1e-12)
            step = np.linalg.lstsq(M, -g, rcond=1e-12)[0]
            trial = theta.copy()
            trial[free] += np.clip(step, -2.0, 2.0)
            rt = (problem.predict(trial) - problem.measured) * sw
            ct = float(rt @ rt)
            if ct < cost:
                improved = True
                done = cost - ct <= TOLERANCE * max(cost, 1e-30)
                theta, r, cost = trial, rt, ct
                damping = max(damping / 3.0, 1e-12)
                break
            damping *= 4.0
        if not improved or done:
            break
    return theta


def _robust_sigma(residuals: np.ndarray) -> float:
    """The residuals' standard deviation from their median absolute deviation."""
    return 1.4826 * float(np.median(np.abs(residuals - np.median(residuals))))


def _robust_fit(problem: _Problem, theta: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Least squares, then :data:`HUBER_ROUNDS` rounds reweighted by Huber's rule."""
    theta = _levenberg_marquardt(problem, theta, free)
    for _ in range(HUBER_ROUNDS):
        r = problem.measured - problem.predict(theta)
        cut = HUBER_K * _robust_sigma(r)
        if cut <= 1e-9:  # an exact fit: nothing to weigh down
            break
        theta = _levenberg_marquardt(problem, theta, free, np.minimum(1.0, cut / np.maximum(np.abs(r), 1e-12)))
    return theta


@dataclass
class TimingFit:
    """What :func:`fit_timing` found: the fitted model and how well it fits."""

    base: RobotModel
    model: RobotModel
    samples: list[Sample]
    residuals: np.ndarray  # measured - fitted, seconds, of the samples kept
    measured: dict[str, bool]  # parameter name -> the session determines it
    constant_s: float
    dropped: list[Sample] = field(default_factory=list)
    #: Parameters that only combinations of the samples fix (see :func:`_undetermined`).
    undetermined: list[str] = field(default_factory=list)

    @property
    def rms_s(self) -> float:
        return float(np.sqrt(np.mean(self.residuals**2))) if len(self.residuals) else 0.0

    @property
    def max_s(self) -> float:
        return float(np.max(np.abs(self.residuals))) if len(self.residuals) else 0.0

    def groups(self) -> list[tuple[str, int, float, float]]:
        """``(group, n, rms, max)`` of the residuals by what each sample measures."""
        by: dict[str, list[float]] = {}
        for s, r in zip(self.samples, self.residuals):
            by.setdefault(s.group, []).append(float(r))
        return [(g, len(v), float(np.sqrt(np.mean(np.square(v)))), float(np.max(np.abs(v)))) for g, v in by.items()]


def fit_timing(samples: list[Sample], base: RobotModel, *, name: str | None = None) -> TimingFit:
    """Fit ``base``'s timing to ``samples``; see the module docstring. ``ValueError`` without samples."""
    if not samples:
        raise ValueError("no usable motion in the session: the fit needs MJ, DJ, GO or GC each followed by ER "
                         "(rvm2 fit-timing --probe records such a session)")
    theta0 = initial_vector(base)
    problem = _Problem(samples, base)
    free = _sensitivity(problem, theta0) > SENSITIVITY_FLOOR
    held = _held_nest_settings(samples, free)
    free[held] = False
    theta = _robust_fit(problem, theta0, free)
    while (more := _nest_to_hold(problem, theta, free)) is not None:
        held.append(more)
        free[more] = False
        theta[more] = theta0[more]
        theta = _robust_fit(problem, theta, free)
    if problem.nt.any() and not free[list(_NEST_HOLD_ORDER)].any():
        # NT's settings all held: its times would only pull the joints' (the model's NT is off)
        log.info("%d NT barriers set aside: they do not determine NT's settings", int(problem.nt.sum()))
        nest_samples = [s for s in samples if s.start is not None]
        samples = [s for s in samples if s.start is None]
        if not samples:
            raise ValueError("only NT barriers, from fewer than two start poses: nothing to fit")
        problem = _Problem(samples, base)
        theta = _robust_fit(problem, theta0, free)
        held = [i for i in held if i in _NEST_HOLD_ORDER] or list(_NEST_HOLD_ORDER)
        measured_nest = {PARAM_NAMES[i] for i in _NEST_HOLD_ORDER} if nest_samples else set()
    else:
        measured_nest = set()
    residuals = problem.measured - problem.predict(theta)
    dropped: list[Sample] = []
    bad = np.abs(residuals) > max(OUTLIER_SIGMAS * _robust_sigma(residuals), OUTLIER_FLOOR_S)
    if bad.any() and bad.sum() <= 0.1 * len(samples):
        dropped = [s for s, b in zip(samples, bad) if b]
        samples = [s for s, b in zip(samples, bad) if not b]
        problem = _Problem(samples, base)
        theta = _robust_fit(problem, theta, free)
        residuals = problem.measured - problem.predict(theta)
    measured = {n: bool(s > SENSITIVITY_FLOOR) or n in measured_nest
                for n, s in zip(PARAM_NAMES, _sensitivity(problem, theta))}
    held_names = [PARAM_NAMES[i] for i in sorted(held) if measured[PARAM_NAMES[i]]]
    for n in held_names:
        log.info("%s: not determined by the session's NTs, kept at the base's value", n)
    model = _model_from(base, theta, {**measured, **{n: False for n in held_names}}, name)
    return TimingFit(base, model, samples, residuals, measured, float(theta[_C]), dropped,
                     _undetermined(problem, theta, free) + held_names)


def _sensitivity(problem: _Problem, theta: np.ndarray) -> np.ndarray:
    """Each parameter's largest effect on a barrier time. NT's settings count by the NT
    samples, the rest by the other motions only: NT moves every joint, but its time gives
    the search fraction times a joint's speed, so a joint that no MJ or DJ moved alone
    keeps its base speed rather than trade it against the fraction."""
    J = np.abs(problem.jacobian(theta, np.ones(len(theta), bool)))
    nest = np.zeros(len(theta), bool)
    nest[list(_NEST_HOLD_ORDER)] = True
    rows_nt, rows_motion = J[problem.nt], J[~problem.nt]
    by_nt = rows_nt.max(axis=0) if len(rows_nt) else np.zeros(len(theta))
    by_motion = rows_motion.max(axis=0) if len(rows_motion) else np.zeros(len(theta))
    by_motion[_C] = max(by_motion[_C], by_nt[_C])
    return np.where(nest, by_nt, by_motion)


def _distinct_starts(samples: Sequence[Sample]) -> int:
    """How many different poses the NT samples started from."""
    seen: list[tuple[float, ...]] = []
    for s in samples:
        if s.start is not None and all(max(abs(a - b) for a, b in zip(s.start, o)) > NEST_START_TOL_DEG
                                       for o in seen):
            seen.append(s.start)
    return len(seen)


def _held_nest_settings(samples: Sequence[Sample], free: np.ndarray) -> list[int]:
    """NT's settings held from the start: all of them with NTs from fewer than
    :data:`MIN_NEST_STARTS` starts (see there)."""
    if _distinct_starts(samples) >= MIN_NEST_STARTS:
        return []
    return [i for i in _NEST_HOLD_ORDER if free[i]]


def _nest_to_hold(problem: _Problem, theta: np.ndarray, free: np.ndarray) -> int | None:
    """The next NT setting to hold at the base's value (:data:`NEST_KEYS`' order) while the
    samples leave one of them undetermined; None when they are all determined or held."""
    undetermined = set(_undetermined(problem, theta, free))
    if not undetermined & {PARAM_NAMES[i] for i in _NEST_HOLD_ORDER}:
        return None
    return next((i for i in _NEST_HOLD_ORDER if free[i]), None)


def _undetermined(problem: _Problem, theta: np.ndarray, free: np.ndarray) -> list[str]:
    """Parameters the samples move but do not pin down one by one: those with a share of a
    direction in which the barrier times do not change (too few distinct moves)."""
    J = problem.jacobian(theta, free)
    if J.size == 0:
        return []
    _, sv, vt = np.linalg.svd(J, full_matrices=True)
    rank = int(np.sum(sv > DEGENERATE_RATIO * sv[0])) if len(sv) else 0
    null = vt[rank:]
    names = [n for n, f in zip(PARAM_NAMES, free) if f]
    return [n for n, share in zip(names, np.abs(null).max(axis=0) if len(null) else np.zeros(len(names)))
            if share > 0.1]


def _model_from(base: RobotModel, theta: np.ndarray, measured: dict[str, bool], name: str | None) -> RobotModel:
    """``base`` with the fitted values of the measured parameters."""
    top = base.speed_fractions[-1]
    v = np.exp(theta[_V])
    a = np.exp(theta[_A])
    f = np.exp(theta[_F])
    speeds = tuple(float(v[j]) if measured[f"joint_speed_deg_s[{n}]"] else base.joint_speed_deg_s[j] * top
                   for j, n in enumerate(JOINT_NAMES))
    accels = tuple(float(a[j]) if measured[f"joint_accel_deg_s2[{n}]"] else base.joint_accel_deg_s2[j]
                   for j, n in enumerate(JOINT_NAMES))
    fractions = tuple(float(f[k]) if measured[f"speed_fractions[{k}]"] else base.speed_fractions[k] / top
                      for k in range(N_LEVELS - 1)) + (1.0,)
    lam = min(1.0, math.exp(theta[_LAM])) if measured["low_accel_fraction"] else base.low_accel_fraction
    grip = math.exp(theta[_G]) if measured["gripper_seconds"] else base.gripper_seconds
    nf = min(1.0, math.exp(theta[_NF])) if measured["nest_search_fraction"] else base.nest_search_fraction / top
    nb = math.exp(theta[_NB]) if measured["nest_z_backoff_deg"] else base.nest_z_backoff_deg
    nz = math.exp(theta[_NZ]) if measured["nest_z_speed_deg_s"] else base.nest_z_speed_deg_s
    return dataclasses.replace(base, name=name or f"{base.name} (fitted timing)", joint_speed_deg_s=speeds,
                               joint_accel_deg_s2=accels, speed_fractions=fractions, low_accel_fraction=lam,
                               gripper_seconds=grip, nest_search_fraction=nf, nest_z_backoff_deg=nb,
                               nest_z_speed_deg_s=nz)


def fit_session(session: Session, base: RobotModel, *, framing: SerialSettings | None = None, wire: bool = True,
                name: str | None = None) -> TimingFit:
    """:func:`samples_from` then :func:`fit_timing`."""
    return fit_timing(samples_from(session, framing, wire=wire, model=base), base, name=name)


# -- the probe ------------------------------------------------------------------------------
#: Largest single-joint move of the probe, degrees (each joint also stays inside its
#: limits less the model's margin) [guess: clear of the table from the nest].
PROBE_MAX_DEG = 90.0
#: Smallest move of the probe, degrees.
PROBE_MIN_DEG = 2.0
#: The probe's middle SP level, where every joint is also moved far (cruising).
PROBE_MID_LEVEL = 4
#: Joint moves from the nest (deg) before the probe's NTs: three starts whose NT searches
#: differ in their phases' lengths, so the search fraction and the back-off are told apart
#: (``fit_timing``); each within the probe's caps and the joints' room, about 10 s of arm
#: time per NT on the RV-M2.
PROBE_NEST_STARTS: tuple[tuple[float, ...], ...] = ((40.0, 0.0, 0.0, 0.0, 0.0), (0.0, -20.0, 20.0, 0.0, 0.0),
                                                    (-60.0, 0.0, 0.0, 30.0, 90.0))
#: Keys the fit writes; a base robot file's other keys are copied into the output.
TIMING_KEYS = ("joint_speed_deg_s", "joint_accel_deg_s2", "speed_fractions", "low_accel_fraction", "gripper_seconds")


@dataclass(frozen=True)
class Step:
    """One step of the probe: ``speed`` (level, high), ``move`` (delta), ``gripper`` (open) or
    ``nest`` (NT)."""

    kind: str
    level: int = 0
    high_accel: bool = True
    delta: tuple[float, ...] = ()
    open_: bool = True


def _room(model: RobotModel, j: int, sign: float) -> float:
    lo, hi = model.joint_limits_deg[j]
    m = model.limit_margin_deg + 0.5
    q = model.nest_joints_deg[j]
    return (hi - m - q) if sign > 0 else (q - lo - m)


def probe_plan(model: RobotModel, *, max_deg: float = PROBE_MAX_DEG, repeat: int = 1) -> list[Step]:
    """The probe's steps, planned with ``model``'s timing as the first guess (see the module
    docstring); ``repeat`` times over, for more samples on a line that jitters."""
    if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
        raise ValueError(f"repeat must be a whole number >= 1, got {repeat!r}")
    top = min(model.max_speed_level, SPEED_LEVELS[1])
    mid = min(PROBE_MID_LEVEL, top)
    steps: list[Step] = []

    def threshold(j: int, level: int, high: bool = True) -> float:
        v, a = model.joint_rates(level, high)
        return v[j] ** 2 / a[j]  # beyond this distance the move cruises

    def out_back(j: int, d: float) -> None:
        sign = 1.0 if _room(model, j, 1.0) >= _room(model, j, -1.0) else -1.0
        d = round(min(d, _room(model, j, sign), max_deg, model.max_move_deg), 1)
        if d < PROBE_MIN_DEG:
            return
        for s in (sign, -sign):
            steps.append(Step("move", delta=tuple(s * d if k == j else 0.0 for k in range(N_JOINTS))))

    def reach(j: int) -> float:
        return max(_room(model, j, 1.0), _room(model, j, -1.0))

    steps.append(Step("speed", top, True))
    for j in range(N_JOINTS):
        t = threshold(j, top)
        for d in sorted({max(PROBE_MIN_DEG, 0.3 * t), 0.8 * t, reach(j)}):
            out_back(j, d)
    steps.append(Step("speed", mid, True))
    for j in range(N_JOINTS):
        out_back(j, reach(j))
    waist = 0
    for level in range(SPEED_LEVELS[0], top):
        if level == mid:
            continue
        steps.append(Step("speed", level, True))
        far = min(reach(waist), max(10.0, 2.0 * threshold(waist, level)))
        out_back(waist, far)
        out_back(waist, min(reach(waist), 1.6 * far))
    steps.append(Step("speed", top, False))
    out_back(waist, max(PROBE_MIN_DEG, 0.3 * threshold(waist, top, False)))
    out_back(waist, reach(waist))
    steps.append(Step("speed", top, True))
    for open_ in (True, False, True, False):
        steps.append(Step("gripper", open_=open_))
    for start in PROBE_NEST_STARTS:  # NT from known starts (the joint count since the last NT): its search
        delta = tuple(max(-_room(model, j, -1.0), min(_room(model, j, 1.0), d, max_deg)) if d >= 0
                      else -min(_room(model, j, -1.0), -d, max_deg) for j, d in enumerate(start))
        if any(abs(d) >= PROBE_MIN_DEG for d in delta):
            steps.append(Step("move", delta=tuple(round(d, 1) for d in delta)))
            steps.append(Step("nest"))
    return steps * repeat


def run_probe(arm: Any, steps: Sequence[Step]) -> None:
    """Home ``arm`` (a connected :class:`~movemaster.arm.Arm`) and carry the steps out."""
    arm.home()
    for step in steps:
        if step.kind == "speed":
            arm.set_speed(step.level, step.high_accel)
        elif step.kind == "move":
            arm.move_joints(step.delta)
        elif step.kind == "gripper":
            (arm.open_gripper if step.open_ else arm.close_gripper)()
        elif step.kind == "nest":
            arm.home()
        else:  # pragma: no cover - plan bug
            raise ValueError(f"unknown probe step {step!r}")


# -- the override file ---------------------------------------------------------------------------
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(round(v, 6)) if math.isfinite(v) else "nan"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def override_text(fit: TimingFit, *, base_spec: Mapping[str, Any], source: str, clock: str) -> str:
    """The override file: ``base_spec`` (``base`` and any other keys of the base robot
    file), the fitted timing, and the fit's residuals in comments."""
    m, b = fit.model, fit.base
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        f"# Timing of {b.name} fitted by rvm2 fit-timing from {source} ({clock} clock), {when}.",
        f"# {len(fit.samples)} motions, each sent to an idle unit and followed by ER: barrier = motion time "
        "(this model)",
        f"# + wire time of the command and the reply (computed) + c; c = {fit.constant_s * 1000:.1f} ms (fitted: "
        "the ER's own wire",
        "# time where the unit holds it back, the unit's and the host's reaction).",
        f"# Residuals (measured - fitted): rms {fit.rms_s * 1000:.2f} ms, max {fit.max_s * 1000:.2f} ms; by group:",
    ]
    lines += [f"#   {g:<28} {n:>3} motions  rms {r * 1000:7.2f} ms  max {x * 1000:7.2f} ms" for g, n, r, x in fit.groups()]
    if fit.dropped:
        lines.append(f"# Dropped as outliers: {', '.join(f'#{s.index + 1} {s.command} ({s.seconds:.3f} s)' for s in fit.dropped)}")
    unmeasured = [n for n, ok in fit.measured.items() if not ok and n != "c"]
    if unmeasured:
        lines.append(f"# Not measured by the session (kept from {b.name}): {', '.join(unmeasured)}")
    if fit.undetermined:
        lines.append(f"# Not determined one by one (too few distinct moves; record more): {', '.join(fit.undetermined)}")
    lines.append("")
    keys = dict(base_spec)
    nest_fitted = [k for k in NEST_KEYS if fit.measured.get(k) and k not in fit.undetermined]
    for key, value in keys.items():
        if key not in TIMING_KEYS and key not in nest_fitted and not isinstance(value, Mapping):
            lines.append(f"{key} = {_toml_value(value)}")
    if "name" not in keys:
        lines.append(f"name = {_toml_value(m.name)}")
    lines += [
        f"# per joint ({', '.join(JOINT_NAMES)}), deg/s at SP {SPEED_LEVELS[1]}; was {_toml_value(list(b.joint_speed_deg_s))}",
        f"joint_speed_deg_s = {_toml_value([round(v, 2) for v in m.joint_speed_deg_s])}",
        f"# per joint, deg/s^2 at SP n,H; was {_toml_value(list(b.joint_accel_deg_s2))}",
        f"joint_accel_deg_s2 = {_toml_value([round(v, 1) for v in m.joint_accel_deg_s2])}",
        f"# SP {SPEED_LEVELS[0]}..{SPEED_LEVELS[1]}; was {_toml_value([round(v, 4) for v in b.speed_fractions])}",
        f"speed_fractions = {_toml_value([round(v, 4) for v in m.speed_fractions])}",
        f"# SP n,L against SP n,H; was {b.low_accel_fraction:g}",
        f"low_accel_fraction = {_toml_value(round(m.low_accel_fraction, 4))}",
        f"# GO / GC, s; was {b.gripper_seconds:g}",
        f"gripper_seconds = {_toml_value(round(m.gripper_seconds, 4))}",
    ]
    for key in reversed(NEST_KEYS):  # only what the session's NTs determined
        if key in nest_fitted:
            lines += [f"# NT's search (from NTs whose start the log gives); was {getattr(b, key):g}",
                      f"{key} = {_toml_value(round(getattr(m, key), 4))}"]
    for key, value in keys.items():
        if isinstance(value, Mapping):
            lines += ["", f"[{key}]"] + [f"{k} = {_toml_value(v)}" for k, v in value.items()]
    return "\n".join(lines) + "\n"


def base_spec(model_arg: str | None) -> dict[str, Any]:
    """``base`` (and the other keys) of the override: the named model, or the robot file's content."""
    from movemaster.model import MODELS
    from movemaster.tomlconf import load_toml

    if model_arg is None or str(model_arg).upper().replace("_", "-") in MODELS:
        return {"base": str(model_arg or "RV-M2").upper().replace("_", "-")}
    data = load_toml(model_arg)
    data.setdefault("base", "RV-M2")
    return {"base": data.pop("base"), **data}


def report(fit: TimingFit) -> str:
    """The fitted values against the base's, for the terminal."""
    m, b = fit.model, fit.base
    rows = [f"{'setting':<30} {'base':>10} {'fitted':>10} {'change':>8}"]

    def row(name: str, old: float, new: float, key: str) -> None:
        flag = "" if fit.measured.get(key, True) else "  (not measured)"
        change = (new - old) / old * 100 if old else 0.0
        rows.append(f"{name:<30} {old:>10.4g} {new:>10.4g} {change:>+7.1f}%{flag}")

    for j, n in enumerate(JOINT_NAMES):
        row(f"joint_speed_deg_s {n}", b.joint_speed_deg_s[j] * b.speed_fractions[-1], m.joint_speed_deg_s[j],
            f"joint_speed_deg_s[{n}]")
    for j, n in enumerate(JOINT_NAMES):
        row(f"joint_accel_deg_s2 {n}", b.joint_accel_deg_s2[j], m.joint_accel_deg_s2[j], f"joint_accel_deg_s2[{n}]")
    for k in range(len(m.speed_fractions) - 1):
        row(f"speed_fractions SP {k}", b.speed_fractions[k] / b.speed_fractions[-1], m.speed_fractions[k],
            f"speed_fractions[{k}]")
    row("low_accel_fraction", b.low_accel_fraction, m.low_accel_fraction, "low_accel_fraction")
    row("gripper_seconds", b.gripper_seconds, m.gripper_seconds, "gripper_seconds")
    for key in reversed(NEST_KEYS):
        row(key, getattr(b, key), getattr(m, key), key)
    if fit.undetermined:
        rows.append(f"not determined one by one (too few distinct moves): {', '.join(fit.undetermined)}")
    rows.append(f"{len(fit.samples)} motions; residuals rms {fit.rms_s * 1000:.2f} ms, max {fit.max_s * 1000:.2f} ms; "
                f"c = {fit.constant_s * 1000:.1f} ms")
    return "\n".join(rows)


__all__ = ["FITTED_COMMANDS", "NEST_KEYS", "PARAM_NAMES", "PROBE_MAX_DEG", "Sample", "Step", "TIMING_KEYS", "TimingFit", "base_spec",
           "fit_session", "fit_timing", "initial_vector", "nest_starts", "override_text", "probe_plan", "report", "run_probe", "samples_from"]
