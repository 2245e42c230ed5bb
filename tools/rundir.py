"""The folders runs write, and every file name in them: the one place that spells them.

:class:`RunDir` is one campaign's folder (``rvm2 campaign --out``, a sweep's cell, or
``--kb-dir``, which holds the memories only):

* ``campaign.jsonl``: the journal, every trial as it ends (``tools.campaign.journal``);
* ``campaign.json`` and ``campaign.csv``: the result, written atomically when it is done;
* ``learning_curve.png`` and ``kb_fill.png``: the plots;
* ``error.json``: why a sweep's cell failed (removed when it succeeds);
* ``campaign.lock``: held (``flock``, with the holder's pid) while a campaign runs in the
  folder (:meth:`RunDir.hold`): a second campaign on the same folder is refused before it
  touches the journal, ``--fresh`` or not;
* ``kb-<strategy>.rvm2kb``: each strategy's memory (``kb.memory.MEMORY_SUFFIX``). A
  folder that holds only the memory's old name (``kb-<strategy>.json``) is read and
  resumed under that name.

:class:`SweepDir` is a sweep's folder: ``sweep.toml`` (a copy of the sweep file),
``summary.csv``, ``summary.md``, the plots, and a :class:`RunDir` per cell.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from kb.atomicfile import atomic_path, write_atomic
from kb.filelock import WriterLock
from kb.memory import LEGACY_MEMORY_SUFFIX, MEMORY_SUFFIX
from movemaster.outfiles import check_output
from kb.records import TrialRecord, read_json, write_csv, write_json

def check_writable(folder: Path, what: str) -> None:
    """Make sure ``folder`` exists and takes files, before the first grasp; ``ValueError``
    naming ``what`` (the option that gave it) if not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".rvm2-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"{what} {folder} is not a writable folder: {exc.strerror or exc}") from exc


def write_figure(fig: Any, path: Path, dpi: int = 110) -> Path:
    """A matplotlib figure as the PNG file ``path``, atomically (never through a symbolic
    link, a full disk named); ``path``."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path


def write_image(image: Any, path: str | Path) -> Path:
    """An image (BGR uint8) as the file ``path``, encoded by its suffix (``.png``, ``.jpg``)
    and written atomically (never through a symbolic link, a full disk named); ``path``."""
    import cv2

    target = Path(path)
    ok, data = cv2.imencode(target.suffix or ".png", image)
    if not ok:
        raise ValueError(f"cannot encode an image as {target.suffix or '.png'} for {target}")
    write_atomic(target, data.tobytes())
    return target


class RunDirBusyError(ValueError):
    """Another campaign runs in the folder (it holds ``campaign.lock``)."""


class FolderLock(WriterLock):
    """One campaign per folder: ``flock`` on ``campaign.lock`` in it (the holder's pid
    inside), released when the campaign ends or its process dies."""

    error = RunDirBusyError

    def busy_message(self, pid: int | None) -> str:
        who = "pid unknown" if pid is None else f"pid {pid}, this process" if pid == os.getpid() else f"pid {pid}"
        return (f"{self.base} is in use by another campaign ({who}; lock file {self.path}): "
                "wait for it to end, or choose another --out folder")


class _File:
    """A file of a folder by its name: ``RunDir(d).result`` is ``d / "campaign.json"``
    (``RunDir.result`` is ``Path("campaign.json")``)."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, folder: _Folder | None, owner: type | None = None) -> Path:
        return Path(self.name) if folder is None else folder.path / self.name  # on the class: the bare name


class _Folder:
    """A folder that names its files (:class:`_File` attributes)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r})"


class RunDir(_Folder):
    """One campaign's folder (see the module docstring for its files)."""

    #: Every trial as it ends (:class:`tools.campaign.journal.CampaignJournal`).
    journal = _File("campaign.jsonl")
    #: The result: every record and the summary (and the same records as a table).
    result, table = _File("campaign.json"), _File("campaign.csv")
    #: Why a sweep's cell failed.
    error = _File("error.json")
    #: The plots.
    learning_curve, kb_fill = _File("learning_curve.png"), _File("kb_fill.png")

    #: Held while a campaign runs in the folder (:meth:`hold`).
    lock = _File("campaign.lock")

    def hold(self) -> FolderLock:
        """Make this process the folder's one campaign until the lock is released (or the
        process ends); :class:`RunDirBusyError` naming the folder and the holder's pid if
        another campaign runs in it."""
        return FolderLock(self.path, self.lock).acquire()

    def check_outputs(self, what: str) -> None:
        """``ValueError`` naming ``what`` if a file the run will write cannot be (a symbolic
        link, a folder, read-only), before the run; checks only, creates nothing."""
        for path in (self.journal, self.result, self.table, self.learning_curve, self.kb_fill):
            check_output(path, what)

    def memory(self, strategy: str) -> Path:
        """``strategy``'s memory file: ``kb-<strategy>.rvm2kb``, or the old ``.json`` name
        where only that file is there (it is read and resumed in place)."""
        current, legacy = self._memory_names(strategy)
        return legacy if legacy.exists() and not current.exists() else current

    def forget_memories(self, strategies: Iterable[str]) -> None:
        """Remove the memory files of ``strategies`` (either name): a fresh start."""
        for s in strategies:
            for path in self._memory_names(s):
                path.unlink(missing_ok=True)

    def _memory_names(self, strategy: str) -> tuple[Path, Path]:
        stem = f"kb-{strategy}"
        return self.path / f"{stem}{MEMORY_SUFFIX}", self.path / f"{stem}{LEGACY_MEMORY_SUFFIX}"

    def write_result(self, records: Sequence[TrialRecord], meta: dict) -> list[Path]:
        """``campaign.json`` and ``campaign.csv`` (each atomically); the paths written."""
        self.path.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.table) as tmp:
            write_csv(tmp, records)
        with atomic_path(self.result) as tmp:
            write_json(tmp, records, meta)
        return [self.result, self.table]

    def read_result(self) -> tuple[list[TrialRecord], dict]:
        """The records and document of ``campaign.json``."""
        return read_json(self.result)

    def write_error(self, text: str) -> None:
        """``error.json`` (atomically)."""
        self.path.mkdir(parents=True, exist_ok=True)
        write_atomic(self.error, text)


class SweepDir(_Folder):
    """A sweep's folder (see the module docstring for its files)."""

    #: A copy of the sweep file the cells were run from.
    sweep_file = _File("sweep.toml")
    #: One row per cell; the mean and interval over seeds (``tools.sweep.report``).
    summary_csv, summary_md = _File("summary.csv"), _File("summary.md")
    #: The comparison plots.
    learning_curves, recovery = _File("learning_curves.png"), _File("recovery.png")

    def cell(self, name: str) -> RunDir:
        """The folder of the cell ``name``."""
        return RunDir(self.path / name)


__all__ = ["FolderLock", "RunDir", "RunDirBusyError", "SweepDir", "check_writable", "write_figure", "write_image"]
