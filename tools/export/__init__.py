"""Recordings that robotics viewers open: a campaign's folder, its recorded grasps or a
serial session log as one MCAP file (ROS 2 message types; Foxglove, Rerun and ROS 2 read
it). ``rvm2 export PATH --mcap FILE``; docs/recordings.md lists the topics.

:mod:`.messages`: pure functions from what a run wrote to messages; :mod:`.sources`:
reading the run's files into them; :mod:`.mcapfile`: the writer and a reader. Needs the
``export`` extra (``pip install -e '.[export]'``) to write or read MCAP.
"""

from __future__ import annotations

from .messages import Message
from .sources import DEFAULT_JPEG_QUALITY, KINDS, Collected, collect, kind_of

__all__ = ["Collected", "DEFAULT_JPEG_QUALITY", "KINDS", "Message", "collect", "export", "kind_of"]


def export(path: str, mcap: str, **options: object) -> tuple[Collected, object]:
    """:func:`collect` ``path`` and write it to the MCAP file ``mcap``; (what was
    collected, the writer's :class:`~.mcapfile.WriteStats`)."""
    from .mcapfile import require_mcap, write_mcap

    require_mcap()  # before reading: a missing extra is named at once
    got = collect(path, **options)  # type: ignore[arg-type]
    return got, write_mcap(mcap, got.messages, metadata=got.metadata)
