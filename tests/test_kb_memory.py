"""Every strategy's memory honours the one recall/learn contract (kb.memory.check_memory)."""

from __future__ import annotations

import numpy as np
import pytest

from kb.controller import GraspConfig
from kb.memory import LEGACY_MEMORY_SUFFIX, MEMORY_SUFFIX, Lesson, Memory, Recall, check_memory
from kb.strategies import NO_MEMORY, make_memory, memory_names

HOVER_MM = GraspConfig().hover_mm


@pytest.mark.parametrize("name", memory_names())
def test_every_strategy_passes_the_memory_contract(name: str) -> None:
    memory = make_memory(name, image_size=(512, 512))
    assert memory.name == name
    check_memory(memory, hover_mm=HOVER_MM)


@pytest.mark.parametrize("name", memory_names())
def test_a_memory_with_a_file_is_resumed_from_it_whatever_its_name(name: str, tmp_path) -> None:
    path = tmp_path / f"kb-{name}{MEMORY_SUFFIX}"
    with make_memory(name, image_size=(512, 512), path=path, lock=True) as memory:
        p = np.array([250.0, 260.0, 240.0, 250.0])
        for k in range(5):
            memory.learn(Lesson(p + k, (1.0, 40.0 + k, -90.0), hover_mm=HOVER_MM, jacobian=np.eye(4, 3),
                                vertical=np.array([0.0, -1.0, 0.0, -1.0])))
        memory.save()
        before = memory.recall(p).control
    legacy = path.with_suffix(LEGACY_MEMORY_SUFFIX)
    legacy.write_bytes(path.read_bytes())  # as a file named before the suffix was its own
    for name_of_file in (path, legacy):
        again = make_memory(name, image_size=(512, 512), path=name_of_file)
        assert np.allclose(again.recall(p).control, before)


def test_an_unknown_strategy_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match=f"unknown strategy 'magic'; known: .*{NO_MEMORY}"):
        make_memory("magic", image_size=(512, 512))


class Forgetful(Memory):
    name, source = "forgetful", "a test double"

    def recall(self, target):
        return Recall((0.0, 0.0, 0.0))  # recalls something even when empty

    def learn(self, lesson):
        return 1


def test_the_contract_catches_a_broken_memory() -> None:
    with pytest.raises(AssertionError, match="empty memory recalled"):
        check_memory(Forgetful(), hover_mm=HOVER_MM)


def test_a_lesson_needs_a_positive_hover_height() -> None:
    for bad in (0.0, -75.0, float("nan"), None, True):
        with pytest.raises(ValueError, match="hover height"):
            Lesson((256.0, 256.0, 256.0, 256.0), (0.0, 14.0, -95.0), hover_mm=bad)


class Spy(Memory):
    """Wraps a memory and keeps every lesson it is taught."""

    name, source = "spy", "a test double"

    def __init__(self, inner: Memory) -> None:
        self.inner, self.lessons = inner, []

    def recall(self, target):
        return self.inner.recall(target)

    def learn(self, lesson):
        self.lessons.append(lesson)
        return self.inner.learn(lesson)


def test_the_controller_teaches_one_lesson_per_grasp_with_its_own_hover_height() -> None:
    from test_kb_controller import over_object, placements, rig

    spy = Spy(make_memory("kalman", image_size=(512, 512)))
    _, cams, ctl = rig(kb=spy, hover_mm=70.0)
    outs = []
    for obj in placements(3, seed=1):
        cams.object_xyz = obj
        outs.append(ctl.grasp(check=over_object(cams)))
    assert all(o.success for o in outs) and len(spy.lessons) == 3
    assert all(lesson.hover_mm == 70.0 for lesson in spy.lessons)
    first, last = spy.lessons[0], spy.lessons[-1]
    assert first.recalled is None and last.recalled is not None  # the third grasp used what the first two taught
    assert np.allclose(first.target, outs[0].target_px) and first.jacobian.shape == (4, 3) and first.vertical.shape == (4,)


def test_the_papers_statistics_are_its_bases_own() -> None:
    memory = make_memory("paper", image_size=(512, 512))
    memory.learn(Lesson((100.0, 150.0, 300.0, 20.0), (5.0, 40.0, -80.0), hover_mm=HOVER_MM))
    st = memory.stats()
    assert st["items"] == st["filled"] == 16 and st["grasps_learned"] == 1
    assert st["memory_bytes"] == memory.kb.nbytes > 6561 * 7 * 8  # the whole grid's rows, at least


def test_drops_are_recalled_with_the_descent_near_where_they_were_seen() -> None:
    """``learn_drop``: what straight drops did in the images comes back with the descent
    (the weighted mean of the nearest), only where enough were seen, and goes with forget."""
    mem = make_memory("paper", image_size=(512, 512))
    here = np.array([200.0, 300.0, 220.0, 310.0])
    for k in range(3):
        mem.learn_descent(here + k, 40.0, [0.0, 30.0, 0.0, 28.0])
    assert mem.recall_descent(here, 2).drop_px is None  # no drop seen yet
    mem.learn_drop(here + 1.0, [0.5, -40.0, -0.5, -38.0])
    assert mem.recall_descent(here, 2).drop_px is None  # one is not enough
    mem.learn_drop(here - 1.0, [1.5, -42.0, 0.5, -40.0])
    mem.learn_drop(here + 500.0, [90.0, 90.0, 90.0, 90.0])  # far away: does not count
    mem.learn_drop(here, [np.nan, 0.0, 0.0, 0.0])  # not finite: ignored
    got = mem.recall_descent(here, 2)
    assert got is not None and got.drop_px is not None
    assert np.allclose(got.drop_px, [1.0, -41.0, 0.0, -39.0])  # equal distances: the plain mean
    mem.forget()
    assert mem.recall_descent(here, 2) is None
