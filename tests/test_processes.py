"""The tools' process runner: posts and outcomes come back, a failing or dying child
fails its job only, and jobs need distinct keys."""

from __future__ import annotations

import os
import sys

import pytest

from movemaster.errors import ControllerError
from tools.processes import Job, JobOutcome, ProcessRunner

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the runner forks")


def _count(post, n: int, end: str) -> int:
    for i in range(n):
        post(i)
    if end == "die":
        os._exit(3)
    if end == "raise":
        raise RuntimeError("no")
    return 10 * n


def test_posts_and_outcomes_come_back_and_a_dead_child_fails_its_job_only() -> None:
    posts: list[tuple[str, int]] = []
    outcomes: dict[str, JobOutcome] = {}
    jobs = [Job("ok", _count, (3, "return")), Job("raise", _count, (1, "raise")), Job("die", _count, (0, "die")),
            Job("ok-too", _count, (2, "return"))]
    ProcessRunner(2, name="test").run(jobs, lambda o: outcomes.__setitem__(o.key, o),
                                      on_post=lambda key, message: posts.append((key, message)))
    assert [m for k, m in posts if k == "ok"] == [0, 1, 2] and [m for k, m in posts if k == "ok-too"] == [0, 1]
    assert outcomes["ok"] == JobOutcome("ok", True, value=30) and outcomes["ok-too"].value == 20
    assert not outcomes["raise"].ok and outcomes["raise"].error == "RuntimeError: no"
    assert "RuntimeError" in outcomes["raise"].traceback
    assert not outcomes["die"].ok and "died (exit code 3)" in outcomes["die"].error


def test_jobs_need_distinct_keys_and_a_runner_a_worker() -> None:
    with pytest.raises(ValueError, match="distinct"):
        ProcessRunner(1).run([Job("a", _count, (0, "return"))] * 2, lambda o: None)
    with pytest.raises(ValueError, match="at least 1"):
        ProcessRunner(0)


def _unpicklable(post, how: str) -> object:
    if how == "post":
        post(lambda: None)  # a lambda does not pickle
    if how == "mode-one":
        raise ControllerError("error mode I (hardware): power-cycle the drive unit", code=1, history=("> ER", "< 1"))
    return (lambda: None) if how == "return" else 7


def test_what_cannot_be_sent_fails_its_job_with_the_reason_and_the_others_go_on() -> None:
    outcomes: dict[str, JobOutcome] = {}
    jobs = [Job("post", _unpicklable, ("post",)), Job("return", _unpicklable, ("return",)),
            Job("mode-one", _unpicklable, ("mode-one",)), Job("fine", _unpicklable, ("fine",))]
    ProcessRunner(2, name="test").run(jobs, lambda o: outcomes.__setitem__(o.key, o), on_post=lambda k, m: None)
    assert outcomes["fine"] == JobOutcome("fine", True, value=7)
    for key in ("post", "return"):  # not "the worker process died": the reason
        assert not outcomes[key].ok and "cannot be sent to the parent" in outcomes[key].error, outcomes[key]
    mode_one = outcomes["mode-one"]
    assert not mode_one.ok and mode_one.error.startswith("ControllerError: error mode I")
    assert "power-cycle the drive unit" in mode_one.error and "< 1" in mode_one.error
