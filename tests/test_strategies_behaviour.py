"""What each strategy of kb.strategies does beyond the contract: on the kinematic fake arm
with pinhole turret cameras (tests/kb_fakes.py), and on synthetic lessons."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_kb_controller import over_object, placements, rig

from kb.controller import GraspConfig
from kb.memory import Lesson, Recall
from kb.strategies import make_memory, memory_names
from kb.strategies._common import RateLimit, camera_norm, read_lesson, unreachable_direction

#: Strategies whose recall is meant to reach the target by itself.
DIRECT = ("paper-jacobian", "kalman", "adaptive", "factored")
JAC = np.array([[3.0, -2.0, -3.0], [-4.0, -4.5, -1.0], [3.0, 2.0, 3.0], [3.5, -4.5, -1.0]])
VERTICAL = np.array([0.0, -0.84, 0.0, -0.84])
HOVER_MM = GraspConfig().hover_mm


def campaign(name: str, n: int, seed: int = 3, event=None, **options):
    memory = make_memory(name, image_size=(512, 512), **options)
    _, cams, ctl = rig(kb=memory)
    outs = []
    for k, obj in enumerate(placements(n, seed=seed)):
        if event is not None and k == event[0]:
            event[1](cams)
        cams.object_xyz = obj
        outs.append(ctl.grasp(check=over_object(cams)))
    return memory, outs


@pytest.mark.parametrize("name", memory_names())
def test_every_strategy_grasps_and_learns_on_the_fake_rig(name: str) -> None:
    memory, outs = campaign(name, 60)
    assert np.mean([o.success for o in outs]) >= 0.95
    late = outs[-20:]
    assert np.mean([o.approach_motions for o in late]) < np.mean([o.approach_motions for o in outs[:5]])
    assert memory.stats()["items"] > 0


def test_the_direct_strategies_land_several_times_closer_than_the_paper() -> None:
    def late_error(name: str) -> float:
        _, outs = campaign(name, 60)
        return float(np.median([o.first_error_px for o in outs[-20:] if o.first_error_px is not None]))

    paper = late_error("paper")
    errors = {name: late_error(name) for name in DIRECT}
    assert all(e < paper / 4 for e in errors.values()), (paper, errors)


def _yaw_camera_1(cams, deg: float = 5.0) -> None:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    cams.rot[0] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ cams.rot[0]


def test_factored_carries_on_with_the_camera_that_did_not_move() -> None:
    memory, outs = campaign("factored", 80, event=(60, _yaw_camera_1))
    err1, err2 = memory.stats()["base_error_px"]
    assert err1 > 3 * err2  # camera 1's base is the one that went wrong
    assert np.mean([o.approach_motions for o in outs[61:80]]) <= np.mean([o.approach_motions for o in outs[40:60]]) + 0.5


def _synthetic(name: str, n: int = 200, drift: float = 0.0, jump_at: int | None = None, seed: int = 0, **options):
    """Lessons of a linear mapping over a 2-D set of index points (as objects on a table
    make), with image noise; from lesson 80 on the control words drift by ``drift`` deg
    a lesson, and jump by 5 deg at ``jump_at``."""
    memory = make_memory(name, image_size=(512, 512), **options)
    rng = np.random.default_rng(seed)
    e1, e2 = np.array([1.0, 0.2, 0.9, 0.1]), np.array([0.1, 1.0, -0.2, 1.0])
    slope, centre = np.linalg.pinv(JAC), np.full(4, 256.0)
    offset, errors = 0.0, []
    for i in range(n):
        p = centre + rng.uniform(-80, 80) * e1 + rng.uniform(-80, 80) * e2
        offset += drift if i >= 80 else 0.0
        offset += 5.0 if i == jump_at else 0.0
        c = np.array([0.0, 14.0, -95.0]) + slope @ (p - centre) + np.array([offset, 0.0, 0.0]) + slope @ rng.normal(0, 0.4, 4)
        r = memory.recall(p)
        close = r is not None and camera_norm(JAC @ (r.control - c)) < 1.5
        errors.append(np.inf if r is None else camera_norm(JAC @ (r.control - c)))
        memory.learn(Lesson(p, r.control if close else c, hover_mm=HOVER_MM, recalled=r, recalled_was_close=close,
                            jacobian=JAC, vertical=VERTICAL))
    return memory, np.array(errors)


def test_kalman_tells_a_slow_drift_from_a_sudden_change() -> None:
    still, err = _synthetic("kalman")
    assert still.stats()["change_lessons"] == [] and np.median(err[-50:]) < 1.0
    drifting, err = _synthetic("kalman", drift=0.05)  # 0.2 px a lesson
    kinds = [e.split("@")[0] for e in drifting.stats()["change_lessons"]]
    assert kinds and set(kinds) == {"drift"}  # noticed, and not taken for a jump
    assert np.median(err[-50:]) < 1.5  # and followed
    jumped, err = _synthetic("kalman", jump_at=120)
    assert jumped.stats()["change_lessons"] == ["jump@120"]  # at the first lesson after it
    assert np.median(err[125:150]) < 1.5


def test_kalman_can_restart_empty_on_a_sudden_change_as_the_paper_suggests() -> None:
    memory, _ = _synthetic("kalman", n=121, jump_at=120, on_change="reset")
    assert memory.stats()["change_lessons"] == ["jump@120"]
    assert memory.stats()["items"] <= 16  # only the lesson after the restart


def test_a_lesson_takes_the_goals_unreachable_part_from_the_measurement() -> None:
    n = unreachable_direction(JAC)
    assert np.allclose(JAC.T @ n, 0.0, atol=1e-9)
    recalled = Recall((0.0, 14.0, -95.0), JAC, VERTICAL)
    measured = VERTICAL + 0.02 * n + np.array([0.004, 0.0, 0.0, 0.0])
    lesson = read_lesson(Lesson(np.full(4, 256.0), (0.0, 14.0, -95.0), hover_mm=HOVER_MM, recalled=recalled,
                                jacobian=JAC, vertical=measured))
    assert lesson.goal_known
    assert math.isclose(float(n @ lesson.vertical), float(n @ measured), abs_tol=1e-12)
    d = measured - VERTICAL
    tangent = d - n * float(n @ d)
    assert np.allclose(lesson.vertical, VERTICAL + n * float(n @ d) + 0.2 * tangent)  # the rest a fifth of the way
    assert HOVER_MM * camera_norm(lesson.vertical - VERTICAL - n * float(n @ d)) < 0.1
    far = read_lesson(Lesson(np.full(4, 256.0), (0.0, 14.0, -95.0), hover_mm=HOVER_MM, recalled=recalled,
                             jacobian=JAC, vertical=VERTICAL + 0.2))
    assert not far.goal_known and np.allclose(far.vertical, VERTICAL + 0.2)  # the servo measured anew: the measurement


def test_a_lesson_told_its_error_carries_the_control_words_onto_the_goal() -> None:
    recalled = Recall((0.0, 14.0, -95.0), JAC, VERTICAL)
    error = JAC @ np.array([0.1, -0.2, 0.05])
    lesson = read_lesson(Lesson(np.full(4, 256.0), (1.0, 14.0, -95.0), hover_mm=HOVER_MM, recalled=recalled,
                                jacobian=JAC, vertical=VERTICAL, error=error))
    assert np.allclose(lesson.control, [0.9, 14.2, -95.05])


def test_the_rate_limit_holds_an_early_extrapolation_back() -> None:
    limit = RateLimit()
    p = np.full(4, 256.0)
    limit.learn(p, np.array([0.0, 14.0, -95.0]))
    far = p + 300.0
    assert np.allclose(limit.clip(far, np.array([30.0, -10.0, -95.0])), [0.0 + 30 * 96 / 600, 14 - 24 * 96 / 600, -95.0])
    limit.learn(p + 50.0, np.array([5.0, 14.5, -90.0]))  # 100 px away: rates 0.05, 0.005, 0.05 deg/px
    got = limit.clip(far, np.array([30.0, -10.0, -95.0]))
    assert math.isclose(got[1], 14.5 - (1.5 * 0.005 * 500 + 1.0))  # the shoulder may not run away


def test_adaptive_memory_stays_under_its_cap() -> None:
    memory, _ = _synthetic("adaptive", n=80, max_samples=20)
    st = memory.stats()
    assert st["items"] == 20 and st["merges"] >= 60 and st["memory_bytes"] < 20 * 216 + 8_000  # + the rate limit, the change


def test_broyden_keeps_one_matrix_whatever_the_number_of_grasps() -> None:
    small, _ = _synthetic("broyden", n=5)
    large, _ = _synthetic("broyden", n=150)
    assert small.stats()["memory_bytes"] == large.stats()["memory_bytes"] < 400


def test_local_linear_nodes_spread_over_the_lessons() -> None:
    memory, err = _synthetic("local-linear", n=150)
    w = memory.nodes["w"]
    assert memory.stats()["items"] == len(w) == 64
    assert np.median(err[-30:]) < np.median(err[5:20])  # it learns


def test_adaptive_remaps_the_whole_table_after_a_camera_turned() -> None:
    memory, outs = campaign("adaptive", 80, event=(60, _yaw_camera_1))
    st = memory.stats()
    assert st["change_lessons"] == ["jump@60"]  # told by the first grasp after the turn
    assert st["remap_samples"] == 20 or not st["remap_active"]
    assert np.mean([o.approach_motions for o in outs[61:80]]) <= np.mean([o.approach_motions for o in outs[40:60]]) + 0.5
    assert all(o.success for o in outs[60:])
