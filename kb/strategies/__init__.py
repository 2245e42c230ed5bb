"""The memories a grasp controller can use, by the names ``--strategies`` knows.

Every strategy is a :class:`kb.memory.Memory` made by :func:`make_memory`; each names its
source in its module docstring and in ``docs/strategies.md``. ``trial-and-error`` has
no memory (the paper's baseline); ``oracle`` is the campaign's calibrated limit on the
twin and is not a memory. A strategy's former name (:data:`FORMER_NAMES`) is taken for
its new one by :func:`strategy_name`, with a logged note.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..memory import Memory
from .adaptive import AdaptiveMemory
from .broyden import BroydenMemory
from .factored import FactoredMemory
from .kalman import KalmanMemory
from .local_linear import LocalLinearMemory
from .paper import PaperMemory
from .paper_jacobian import PaperJacobianMemory

log = logging.getLogger(__name__)

#: The strategy without memory: trial and error alone.
NO_MEMORY = "trial-and-error"

MemoryFactory = Callable[..., Memory]

_MEMORIES: tuple[type[Memory], ...] = (PaperMemory, PaperJacobianMemory, KalmanMemory, AdaptiveMemory, FactoredMemory,
                                       LocalLinearMemory, BroydenMemory)
#: Name -> factory(image_size=(w, h), path=None | Path, lock=False, **options) -> Memory.
REGISTRY: dict[str, MemoryFactory] = {cls.name: cls.create for cls in _MEMORIES}  # type: ignore[attr-defined]
#: A name a strategy was known by before -> the name it is known by now.
FORMER_NAMES: dict[str, str] = {old: cls.name for cls in _MEMORIES for old in cls.former_names}


def strategy_name(name: str) -> str:
    """The name strategy ``name`` is known by now: a former name gives the new one, with a
    logged note; any other name comes back as it is (unknown ones are refused where used)."""
    new = FORMER_NAMES.get(name)
    if new is None:
        return name
    log.warning("strategy %r is now named %r; the old name is still accepted", name, new)
    return new


def memory_names() -> tuple[str, ...]:
    """Every strategy with a memory, in the order they are listed."""
    return tuple(REGISTRY)


def make_memory(name: str, *, image_size: tuple[int, int], path: str | Path | None = None, lock: bool = False,
                **options: Any) -> Memory:
    """The memory of strategy ``name`` (or a former name of it), empty or resumed from
    ``path``; ``lock``: as the file's one writer. ``ValueError`` naming the known
    strategies for an unknown one."""
    try:
        factory = REGISTRY[strategy_name(name)]
    except KeyError:
        known = ", ".join([*REGISTRY, NO_MEMORY])
        raise ValueError(f"unknown strategy {name!r}; known: {known}") from None
    return factory(image_size=tuple(image_size), path=None if path is None else Path(path), lock=lock, **options)


__all__ = ["FORMER_NAMES", "NO_MEMORY", "REGISTRY", "make_memory", "memory_names", "strategy_name"]
