"""``paper``: the paper's 4-D knowledge base as a strategy.

Sections 3-4, eqs. 1-6: 9^4 support points on a 64 px grid over the two 512x512
images; recall by eq. (5) from the 16 corners of the target's cell with the weights of
eq. (4); relearning by eq. (6) when the recalled motion was not close enough; 4.3's
initialisation. The reference: tuned to nothing but the paper. (``paper-jacobian``,
the same grid with derivatives per support point, is :mod:`.paper_jacobian`; it is
importable from here too, as it was.)

Stores per support point 3 control words, the 4-D image point they belong to, a 4x3
Jacobian and the vertical's 4-D image velocity, with update counts: about 2 MB for the
paper's grid, whatever the number of grasps.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..knowledge_base import PAPER_GRID_CONSTANT_PX, Grid, KnowledgeBase
from ..memory import Lesson, Memory, Recalled
from .paper_jacobian import PaperJacobianMemory  # importable from here, where it was before it had a module


class PaperMemory(Memory):
    """The knowledge base of the paper behind the :class:`Memory` interface."""

    name = "paper"
    source = "the paper, sections 3-4 (eqs. 1-6)"

    def __init__(self, kb: KnowledgeBase) -> None:
        self.kb = kb

    @classmethod
    def create(cls, *, image_size: tuple[int, int], path: Path | None = None, lock: bool = False,
               grid_constant: float = PAPER_GRID_CONSTANT_PX, update_rule: str = "paper") -> PaperMemory:
        grid = Grid(grid_constant, tuple(image_size))  # type: ignore[arg-type]
        if path is None:
            return cls(KnowledgeBase(grid, update_rule=update_rule))
        return cls(KnowledgeBase.open(path, grid, update_rule=update_rule, lock=lock))

    def recall(self, target: Sequence[float]) -> Recalled | None:
        return self.kb.recall(target)

    def learn(self, lesson: Lesson) -> int:
        """Eq. (6) and 4.3 (:meth:`KnowledgeBase.learn`): the paper's base takes no recall
        and no error (the servo's stopping point is what it stores) and no hover height
        (it keeps the measured vertical as it is)."""
        return self.kb.learn(lesson.target, lesson.control, recalled_was_close=lesson.recalled_was_close,
                             jacobian=lesson.jacobian, vertical=lesson.vertical)

    def stats(self) -> dict[str, Any]:
        """The base's own figures (:meth:`KnowledgeBase.stats`: ``filled`` among them), its
        filled support points as ``items`` and its arrays' bytes."""
        st = self.kb.stats()
        return {**st, "items": st["filled"], "memory_bytes": self.kb.nbytes}

    def forget(self) -> None:
        super().forget()  # the descents every memory keeps (kb.memory)
        self.kb.forget()

    def save(self, path: str | Path | None = None) -> None:
        if path is not None or self.kb.file is not None:
            self.kb.save(path)

    def close(self) -> None:
        self.kb.close()


__all__ = ["PaperJacobianMemory", "PaperMemory"]
