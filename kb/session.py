"""A grasp session: what every run of the grasp controller sets up the same way.

Shared by ``rvm2 grasp`` (a real arm) and the campaign on the twin, so that a base
learned on one works on the other and both behave alike:

* the strategy's memory (``kb.strategies``; the paper's knowledge base by default) is
  opened (or created) with the observer's image size and saved after every grasp that
  taught it something, to its file: a checksummed binary file of the strategy's own
  format (``kb.storage`` for the paper's base, ``kb.strategies._file`` for the others),
  recognised by its content whatever its name (``kb.memory.MEMORY_SUFFIX`` names new
  ones; older ones end in ``.json``); the session is the memory's one writer
  (it holds the base file's lock until :meth:`GraspSession.close`, the end of a
  ``with`` block, or the process's end);
* the speed is checked before anything moves: one policy, **refuse** a level above the
  model's cap (``max_speed_level``) rather than silently slowing down;
* connect, home (NT), set the speed; every grasp starts from the ready pose.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from movemaster.arm import Arm
from movemaster.clock import Clock, RealClock
from movemaster.errors import LimitError
from movemaster.model import RESOLUTION, check_speed_level
from vision.observation import Observer

from .controller import GraspController, GraspOutcome, ready_joints
from .grasp_types import GraspCheck, GraspConfig
from .knowledge_base import PAPER_GRID_CONSTANT_PX, Grid, KnowledgeBase
from .memory import Memory
from .strategies import NO_MEMORY, make_memory

log = logging.getLogger(__name__)

#: SP level of ``rvm2 grasp`` on a real arm unless told otherwise: slow enough to stop
#: by hand [guess]; the paper names no speed.
GRASP_SPEED_LEVEL = 3


def open_knowledge_base(path: str | Path | None, image_size: tuple[int, int], *,
                        grid_constant: float = PAPER_GRID_CONSTANT_PX, update_rule: str = "paper",
                        lock: bool = False) -> KnowledgeBase:
    """The base in ``path`` (resumed; its grid must match) or a new empty one; ``lock``:
    as its one writer (:class:`~kb.knowledge_base.KnowledgeBaseLockedError` if it has one)."""
    grid = Grid(grid_constant, tuple(image_size))  # type: ignore[arg-type]
    if path is None:
        return KnowledgeBase(grid, update_rule=update_rule)
    return KnowledgeBase.open(path, grid, update_rule=update_rule, lock=lock)


def check_speed(arm: Arm, level: int) -> int:
    """``level`` if the arm's model allows it; :class:`LimitError` (before anything moves) if not."""
    check_speed_level(level)
    if level > arm.model.max_speed_level:
        raise LimitError(f"speed level {level} exceeds the {arm.model.name}'s cap of {arm.model.max_speed_level}")
    return level


class GraspSession:
    """One arm, one pair of cameras, one strategy and its memory file: see the module docstring.

    ``strategy``: a name of ``kb.strategies`` (``paper`` by default), or
    ``trial-and-error`` for no memory at all. ``kb_path``: the memory's file (resumed,
    saved after every grasp that taught it something; none: the memory lives in this
    process only). ``memory_options`` go to the strategy (``grid_constant``,
    ``update_rule`` for the paper's base). ``grasp`` overrides fields of
    :class:`GraspConfig` (the ready pose is always the model's). :attr:`memory` is the
    strategy's memory (None for trial and error), its figures ``memory.stats()``.
    """

    def __init__(
        self,
        arm: Arm,
        observer: Observer,
        *,
        speed: int = GRASP_SPEED_LEVEL,
        strategy: str = "paper",
        kb_path: str | Path | None = None,
        memory_options: dict[str, Any] | None = None,
        grasp: dict[str, Any] | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.arm = arm
        self.observer = observer
        self.speed = check_speed(arm, speed)
        self.clock = clock or RealClock()
        self.strategy = strategy
        self.kb_path = Path(kb_path) if kb_path is not None else None
        self.memory: Memory | None = None
        if strategy != NO_MEMORY:
            self.memory = make_memory(strategy, image_size=observer.image_size, path=self.kb_path, lock=True,
                                      **(memory_options or {}))
        self.ready = ready_joints(arm.model)
        self.config = dataclasses.replace(GraspConfig(ready_joints=self.ready), **(grasp or {}))
        self._controller: GraspController | None = None

    def start(self) -> None:
        """Connect (never moves), home (NT) and set the speed."""
        self.arm.connect()
        self.arm.home()
        self.arm.set_speed(self.speed)

    def controller(self, on_phase: Callable[[str, GraspOutcome], None] | None = None) -> GraspController:
        """The grasp controller of this session (built once)."""
        if self._controller is None:
            # Not a bound method: the controller must not keep the session (and the lock) alive.
            self._controller = GraspController(self.arm, self.observer, self.memory, self.config, clock=self.clock,
                                               on_learned=_save if self.kb_path else None, on_phase=on_phase)
        return self._controller

    def grasp(self, check: GraspCheck | None = None) -> GraspOutcome:
        """One grasp cycle with the session's controller."""
        return self.controller().grasp(check)

    def to_ready(self) -> None:
        """Move to the ready pose unless the arm is there already (to the wire's resolution:
        after Cartesian moves the joint count is finer than one MJ step can correct)."""
        if max(abs(a - b) for a, b in zip(self.arm.joints, self.ready)) > RESOLUTION / 2:
            self.arm.move_to_joints(self.ready)

    def close(self) -> None:
        """Release the memory file's lock (the memory stays usable; a later save takes it again)."""
        if self.memory is not None:
            self.memory.close()

    def __enter__(self) -> GraspSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _save(memory: Memory) -> None:
    memory.save()  # to the file the session opened it from, as its writer


__all__ = ["GRASP_SPEED_LEVEL", "GraspSession", "check_speed", "open_knowledge_base"]
