"""The read-out judges (pure functions) and the ask-again loop at 5 % byte loss.

A WH is judged field by field against the joint count: a lost byte spoils one field of a
reply, so the in-step pose is put together from several replies, and a disagreement
needs every field confirmed by several replies (two replies that lost the same byte no
longer make a SyncError)."""

from __future__ import annotations

import math
import random

import pytest

from movemaster import protocol as P
from movemaster.errors import ProtocolError
from movemaster.model import RV_M2
from movemaster.readout import (
    CONFIRMATIONS,
    POSE_CONFIRMATIONS,
    confirmed_fields,
    fit_expected,
    judge_pose,
    judge_scalar,
    pose_problem,
)

EXPECTED = (250.0, -12.5, 300.0, -90.0, -54.8)
NO_SIGN = (250.0, -12.5, 300.0, -90.0, 54.8)  # the roll's '-' lost
NO_DIGIT = (25.0, -12.5, 300.0, -90.0, -54.8)  # a '0' of x lost


def fits(pose, expected) -> bool:
    return math.dist(pose[:3], expected[:3]) <= 1.0 and max(abs(a - b) for a, b in zip(pose[3:], expected[3:])) <= 0.5


def test_an_error_status_other_than_0_needs_agreeing_replies_not_two_in_a_row() -> None:
    ordinary = lambda code: code == 0  # noqa: E731
    assert judge_scalar([0], ordinary=ordinary) == 0
    assert judge_scalar([1, 0], ordinary=ordinary) == 0  # the ordinary reply wins at once
    assert judge_scalar([1] * (CONFIRMATIONS - 1), ordinary=ordinary) is None
    assert judge_scalar([1, 2] * (CONFIRMATIONS - 1) + [1], ordinary=ordinary) == 1  # not in a row
    assert judge_scalar([2] * CONFIRMATIONS, ordinary=ordinary) == 2


def test_the_pose_in_step_is_put_together_from_replies_each_spoiled_in_another_field() -> None:
    replies = [NO_SIGN, NO_DIGIT]  # neither reply is whole, together they are
    assert judge_pose(replies[:1], [EXPECTED], fits) is None
    assert judge_pose(replies, [EXPECTED], fits) == EXPECTED


def test_two_replies_that_lost_the_same_byte_are_not_a_disagreement() -> None:
    assert judge_pose([NO_SIGN, NO_SIGN], [EXPECTED], fits) is None  # a SyncError before
    assert judge_pose([NO_SIGN, NO_SIGN, EXPECTED], [EXPECTED], fits) == EXPECTED


def test_a_disagreement_confirmed_in_every_field_is_believed() -> None:
    moved = (250.0, -12.5, 308.0, -90.0, -54.8)
    assert judge_pose([moved] * (POSE_CONFIRMATIONS - 1), [EXPECTED], fits) is None
    assert judge_pose([moved] * POSE_CONFIRMATIONS, [EXPECTED], fits) == moved


def test_each_field_is_taken_from_the_reply_nearest_the_expectation() -> None:
    replies = [(250.3, -12.5, 308.0, -90.0, 54.8), (25.0, -12.9, 300.2, -90.0, -54.8)]
    assert fit_expected(replies, EXPECTED) == (250.3, -12.5, 300.2, -90.0, -54.8)
    assert fit_expected([(0.0, 0.0, 0.0, 0.0, 179.9)], (0.0, 0.0, 0.0, 0.0, -179.9))[4] == 179.9  # roll wraps
    assert fit_expected([], EXPECTED) is None


def test_confirmed_fields_needs_a_clear_majority_in_each_field() -> None:
    moved = (250.0, -12.5, 308.0, -90.0, -54.8)
    other = (250.0, -12.5, 318.0, -90.0, -54.8)
    assert confirmed_fields([moved] * POSE_CONFIRMATIONS + [other] * POSE_CONFIRMATIONS) is None  # a tie in z
    assert confirmed_fields([moved] * POSE_CONFIRMATIONS + [other]) == moved


def test_the_start_or_the_target_whichever_fits() -> None:
    start = (250.0, -12.5, 320.0, -90.0, 0.0)
    assert judge_pose([EXPECTED], [start, EXPECTED], fits) == EXPECTED
    assert judge_pose([start], [start, EXPECTED], fits) == start


def test_without_an_expectation_a_plausible_pose_is_taken_at_once() -> None:
    assert judge_pose([NO_SIGN], [], fits) == NO_SIGN


def _corrupt(rng: random.Random, raw: bytes, drop: float) -> bytes:
    return bytes(b for b in raw if rng.random() >= drop)


def _first_line(data: bytes) -> bytes | None:
    text = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    return text.split(b"\n")[0] if b"\n" in text else None


def test_at_5_percent_byte_loss_no_false_disagreement_in_2000_checks() -> None:
    """The issue's measurement (26 false SyncErrors in 2,000 checks at 5 % drop), run on
    the judge with the emulator's drop rule: each reply byte lost with probability 0.05."""
    rng = random.Random(24)
    false, unresolved = 0, 0
    for _ in range(2000):
        w, s, e, r = rng.uniform(-100, 100), rng.uniform(0, 80), rng.uniform(-110, -20), rng.uniform(-90, 90)
        pose = tuple(round(v, 1) for v in RV_M2.forward(RV_M2.vertical_joints(w, s, e, r)))
        raw = (P.format_pose(pose) + "\r\n").encode()
        replies: list[tuple[float, ...]] = []
        for _attempt in range(20):
            line = _first_line(_corrupt(rng, raw, 0.05))
            try:
                value = P.parse_pose(line.decode("ascii")) if line is not None else None
            except ProtocolError:
                value = None
            if value is None or pose_problem(RV_M2, value):
                continue
            replies.append(value)
            believed = judge_pose(replies, [pose], fits)
            if believed is not None:
                false += not fits(believed, pose)
                break
        else:
            unresolved += 1
    assert false == 0 and unresolved <= 2


@pytest.mark.parametrize("replies", [[], [NO_SIGN]])
def test_nothing_confirmed_from_too_few(replies) -> None:
    assert confirmed_fields(replies) is None
