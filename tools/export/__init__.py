"""Recordings that robotics viewers open: a campaign's folder, its recorded grasps or a
serial session log as one MCAP file (ROS 2 message types; Foxglove, Rerun and ROS 2 read
it). ``rvm2 export PATH --mcap FILE``; docs/recordings.md lists the topics.

:mod:`.messages`: pure functions from what a run wrote to messages; :mod:`.sources`:
reading the run's files into them; :mod:`.mcapfile`: the writer and a reader. Needs the
``export`` extra (``pip install -e '.[export]'``) to write or read MCAP. Importing this
package imports none of them (the command line's ``--help`` stays light).
"""

from __future__ import annotations

from typing import Any

from .schemas import DEFAULT_JPEG_QUALITY

__all__ = ["DEFAULT_JPEG_QUALITY", "export"]


def export(path: str, mcap: str, **options: Any) -> tuple[Any, Any]:
    """Collect ``path`` (:func:`.sources.collect`, which takes ``options``) and write it to
    the MCAP file ``mcap``; (the :class:`~.sources.Collected`, the writer's
    :class:`~.mcapfile.WriteStats`)."""
    from .mcapfile import require_mcap, write_mcap
    from .sources import collect

    require_mcap()  # before reading: a missing extra is named at once
    got = collect(path, **options)
    return got, write_mcap(mcap, got.messages, metadata=got.metadata)
