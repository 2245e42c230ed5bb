"""The servo's maths on image-space errors, steps and Jacobians.

Pure functions of arrays and observations: nothing here moves the arm or looks at a
camera. ``d = G - O`` is the 4-D difference (u1, v1, u2, v2) of the gripper's and the
object's image points; J is its 4x3 Jacobian with respect to the control words.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from movemaster.model import RESOLUTION
from vision.observation import Observation

#: A full step shrunk below this fraction by the joint limits is compared with the
#: steps that hold one or two joints instead (a sliver of the full step barely helps).
SHRUNK_FRACTION = 0.25


def camera_errors(e: np.ndarray) -> tuple[float, float]:
    """Euclidean error in camera 1 and camera 2 of a 4-D image-space error."""
    return float(np.hypot(e[0], e[1])), float(np.hypot(e[2], e[3]))


def max_camera_error(e: np.ndarray) -> float:
    """The larger of the two cameras' errors (what the tolerance applies to)."""
    return max(camera_errors(e))


def reachable_part(error: np.ndarray, jacobian: np.ndarray) -> tuple[np.ndarray, float]:
    """The part of the 4-D ``error`` that motions can change, and the size of the rest
    (px, the larger camera's).

    Four image coordinates name a 3-D point only where the two views agree (the
    epipolar constraint): near the arm's pose, d = G - O changes only within the 3-D
    range of the 4x3 Jacobian, and no motion moves it along the fourth direction,
    normal to that range. The gripper's marker is a sphere, its centroid in each image
    the image of its centre; the object's two blob centroids are each the centre of what
    that camera sees of it, not the images of one point, so the error keeps a part
    along the normal that no step removes (0.2-1.9 px on the realistic scene's renders,
    against the 1.5 px tolerance): the servo stalled there and probed again and again.
    Judged on the rest, the object's point is taken as the nearest consistent one.
    """
    e = np.asarray(error, dtype=float)
    normal = np.linalg.svd(np.asarray(jacobian, dtype=float), full_matrices=True)[0][:, -1]
    rest = float(normal @ e) * normal
    return e - rest, max_camera_error(rest)


def difference(obs: Observation) -> np.ndarray:
    """d = G - O in the 4-D image space; :class:`NotVisibleError` if either is not seen."""
    return obs.gripper.point("gripper") - obs.object.point("object")


def dls_step(jacobian: np.ndarray, error: np.ndarray, damping: float, weights: np.ndarray | None = None) -> np.ndarray:
    """Damped least-squares step that reduces ``error``: argmin |W (J dq + e)|^2 + l^2 |dq|^2,
    ``weights`` (one per image coordinate, default 1) the diagonal of W."""
    j = np.asarray(jacobian, dtype=float)
    e = np.asarray(error, dtype=float)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        j, e = j * w[:, None], e * w
    a = j.T @ j + (damping**2) * np.eye(j.shape[1])
    return -np.linalg.solve(a, j.T @ e)


def camera_weights(obs: Observation, nominal_px: float) -> np.ndarray:
    """Per image coordinate (u1, v1, u2, v2): how much a camera's view of d = G - O
    counts, from the uncertainty the vision reports for the gripper and the object:
    1 at the nominal noise or better, less for a camera whose points are less certain."""
    out = np.ones(4)
    for c in (0, 1):
        sg = obs.gripper.sigma_in(c)
        so = obs.object.sigma_in(c)
        s = float(np.hypot(sg if sg is not None else nominal_px, so if so is not None else nominal_px))
        out[2 * c : 2 * c + 2] = min(1.0, float(np.hypot(nominal_px, nominal_px)) / s)
    return out


def untrusted(obs: Observation, limit_px: float, targets: tuple[str, ...] = ("gripper", "object")) -> str:
    """Why the points of ``targets`` in ``obs`` are not to be stopped on, or "".

    An object point bridged over a gap (not valid in a camera) is the last trusted
    sighting carried over the waist motion: trusted."""
    why = []
    for name in targets:
        tp = getattr(obs, name)
        for c in (0, 1):
            s = tp.sigma_in(c)
            if s is not None and s > limit_px:
                why.append(f"{name} in camera {c + 1} +-{s:.2f} px")
    return ", ".join(why)


def hidden_not_ambiguous(obs: Observation) -> bool:
    """The gripper not seen in a camera for another reason than two look-alikes (a
    finger in front of it, say): what turning the wrist roll can help."""
    g = obs.gripper
    return not g.valid and not all(g.refused_as(c, "ambiguous") for c in (0, 1) if not g.valid_in(c))


def broyden_update(jacobian: np.ndarray, dq: np.ndarray, dd: np.ndarray) -> np.ndarray:
    """Broyden's rank-one correction so that the new Jacobian maps ``dq`` to ``dd``."""
    dq = np.asarray(dq, dtype=float)
    n = float(dq @ dq)
    if n < 1e-12:
        return jacobian
    return jacobian + np.outer(np.asarray(dd, dtype=float) - jacobian @ dq, dq) / n


def cap_step(dq: np.ndarray, caps: tuple[float, ...]) -> np.ndarray:
    """Scale ``dq`` uniformly so that no joint exceeds its cap (the direction is kept)."""
    ratio = np.max(np.abs(dq) / np.asarray(caps, dtype=float))
    return dq / ratio if ratio > 1.0 else dq


def shrink_to_limits(dq: np.ndarray, feasible: Callable[[np.ndarray], bool]) -> np.ndarray | None:
    """``dq`` halved until ``feasible`` takes it (at most eight times); None if it never does."""
    for _ in range(8):
        if feasible(dq):
            return dq
        dq = dq * 0.5
    return None


def limited_step(jacobian: np.ndarray, error: np.ndarray, weights: np.ndarray, damping: float,
                 caps: tuple[float, ...], feasible: Callable[[np.ndarray], bool]) -> tuple[np.ndarray | None, bool]:
    """The next step toward the goal within the joint limits (``feasible``: a step stays
    inside them), and whether it holds joints: the full damped least-squares step, capped
    per joint (``caps``) and shrunk if it must be, or else the best step with one or two
    joints held where the full one would leave the limits. (None, False) if there is none."""
    jac, e = jacobian, error
    dq = cap_step(dls_step(jac, e, damping, weights), caps)
    if np.all(np.abs(dq) < RESOLUTION / 2):  # rounds to no motion: one step of the largest
        k = int(np.argmax(np.abs(dq)))
        dq = np.where(np.arange(3) == k, np.copysign(RESOLUTION, dq[k]), 0.0)
    full = shrink_to_limits(dq, feasible)
    if full is not None and np.max(np.abs(full)) >= SHRUNK_FRACTION * np.max(np.abs(dq)):
        return full, False
    best: tuple[float, np.ndarray] | None = None
    if full is not None and not np.all(np.abs(full) < RESOLUTION / 2):
        best = (max_camera_error(e + jac @ full), full)
    for held in ((0,), (1,), (2,), (0, 1), (0, 2), (1, 2)):
        free = [i for i in range(3) if i not in held]
        sub = np.zeros(3)
        sub[free] = dls_step(jac[:, free], e, damping, weights)
        sub = shrink_to_limits(cap_step(sub, caps), feasible)
        if sub is None or np.all(np.abs(sub) < RESOLUTION / 2):
            continue
        predicted = max_camera_error(e + jac @ sub)
        if predicted < max_camera_error(e) and (best is None or predicted < best[0] - 1e-9):
            best = (predicted, sub)
    if best is None:
        return None, False
    return best[1], full is None or best[1] is not full


def split_uv(p: Sequence[float] | np.ndarray | None) -> list[tuple[float, float] | None] | None:
    """(u1, v1, u2, v2) as one (u, v) per camera, None where unknown (NaN)."""
    if p is None:
        return None
    q = [float(x) for x in p]
    return [None if math.isnan(q[2 * c]) else (q[2 * c], q[2 * c + 1]) for c in (0, 1)]

