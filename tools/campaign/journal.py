"""A campaign's journal: every trial on disk as it ends, so nothing finished is lost.

``campaign.jsonl`` (beside the final ``campaign.json``) holds one JSON object per line:
a header with the campaign's configuration, then one line per finished trial (its
record and the knowledge base's statistics after it) and, with ``--vision learn``, one
per strategy and process run saying what learning the targets' appearance found and
cost. Each line is written whole and
flushed when its trial ends, so a killed campaign (SIGKILL included) keeps every trial
it finished; at most a last line cut in half is lost, and it is ignored on reading.
A re-run with the same output folder and configuration resumes after the last
finished trial of each strategy; another configuration is refused, naming the keys
that differ (start a new folder, or pass ``fresh``).

Only one process writes the journal (the campaign's parent); workers send it their
records.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, TextIO

from kb.records import TrialRecord, json_default, record_from_dict
from movemaster.outfiles import naming, open_output, refuse_symlink
from tools.rundir import RunDir

log = logging.getLogger(__name__)

JOURNAL_SCHEMA = 1
#: Configuration keys that may change between a run and its resumption: how the
#: trials are run (workers; windows: whole rendered images or the vision's windows, which
#: observe the same), what is recorded of them, and how many (a longer campaign
#: continues a shorter one: each trial's placement depends on the seed and its number only).
RESUMABLE_KEYS = frozenset({"workers", "trials", "record", "keep", "record_format", "windows"})
#: Configuration keys added since schema 1, with the value a header without them meant
#: (so that an older journal still resumes).
ADDED_KEYS: dict[str, Any] = {"vision": "builtin", "object_hint": None, "record_format": "session"}


class JournalError(ValueError):
    """A journal that cannot be resumed: another campaign's, or not a journal."""


class CampaignJournal:
    """The journal in folder ``out``. ``config`` is the campaign's configuration as a
    JSON-able mapping; an existing journal must hold the same one (but for
    :data:`RESUMABLE_KEYS`), else :class:`JournalError`."""

    def __init__(self, out: str | Path, config: Mapping[str, Any], *, fresh: bool = False) -> None:
        self.path = RunDir(out).journal
        self.config = json.loads(json.dumps(dict(config), default=json_default))
        self.done: dict[str, dict[int, tuple[TrialRecord, dict | None]]] = {}
        #: Each strategy's appearance learning, one per process run (``--vision learn``).
        self.learned: dict[str, list[dict]] = {}
        self._fh: TextIO | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        refuse_symlink(self.path)  # never written through: a link's target is not ours
        if fresh and self.path.exists():
            self.path.unlink()
        if self.path.exists():
            self._read()
            if self._ends_cut:  # a line cut by a kill: drop its half, so the file stays clean
                raw = self.path.read_bytes()
                with naming(self.path), open_output(self.path, "r+b") as fh:
                    fh.truncate(raw.rfind(b"\n") + 1)
            self._fh = open_output(self.path, "a")  # held until close()
        else:
            self._fh = open_output(self.path, "w")  # held until close()
            self._write({"kind": "header", "schema": JOURNAL_SCHEMA, "config": self.config})

    # -- reading ----------------------------------------------------------------------
    def _read(self) -> None:
        raw = self.path.read_text(encoding="utf-8")
        self._ends_cut = bool(raw) and not raw.endswith("\n")
        lines = raw.splitlines()
        if not lines:
            raise JournalError(f"{self.path} is empty: not a campaign journal (remove it, or pass --fresh)")
        try:
            head = json.loads(lines[0])
        except json.JSONDecodeError as exc:
            raise JournalError(f"{self.path} is not a campaign journal: {exc}") from exc
        if not isinstance(head, dict) or head.get("kind") != "header" or head.get("schema") != JOURNAL_SCHEMA:
            raise JournalError(f"{self.path} is not a campaign journal of schema {JOURNAL_SCHEMA}")
        older = {**ADDED_KEYS, **head["config"]}
        differ = sorted(k for k in set(older) | set(self.config)
                        if k not in RESUMABLE_KEYS and older.get(k) != self.config.get(k))
        if differ:
            raise JournalError(
                f"{self.path} holds a campaign with another configuration ({', '.join(differ)} differ): "
                "use another --out folder, or --fresh to start this one anew")
        for n, line in enumerate(lines[1:], start=2):
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                if n == len(lines) and self._ends_cut:
                    log.warning("%s: the last line was cut (the campaign was killed mid-write); ignored", self.path)
                    continue
                raise JournalError(f"{self.path}: line {n} is not JSON") from None
            if entry.get("kind") == "learning":
                self.learned.setdefault(entry["strategy"], []).append(entry["learning"])
            if entry.get("kind") != "trial":
                continue
            rec = record_from_dict(entry["record"])
            self.done.setdefault(rec.strategy, {})[rec.index] = (rec, entry.get("kb"))

    def finished(self, strategy: str) -> int:
        """How many trials of ``strategy`` are done without a gap (1..n)."""
        got = self.done.get(strategy, {})
        n = 0
        while n + 1 in got:
            n += 1
        return n

    def records(self, strategy: str) -> list[TrialRecord]:
        got = self.done.get(strategy, {})
        return [got[i][0] for i in sorted(got)]

    def kb_stats(self, strategy: str) -> list[dict]:
        got = self.done.get(strategy, {})
        return [{"index": i, **got[i][1]} for i in sorted(got) if got[i][1] is not None]

    def learnings(self, strategy: str) -> list[dict]:
        """What each run of ``strategy`` learned of the targets' appearance, and its cost."""
        return list(self.learned.get(strategy, []))

    # -- writing ----------------------------------------------------------------------
    def note_learning(self, strategy: str, learning: Mapping[str, Any]) -> None:
        """A strategy's appearance learning (before its run's first trial), written whole."""
        self._write({"kind": "learning", "strategy": strategy, "learning": dict(learning)})
        self.learned.setdefault(strategy, []).append(dict(learning))

    def append(self, record: TrialRecord, kb_stats: Mapping[str, Any] | None = None,
               appearance: Mapping[str, Any] | None = None) -> None:
        """One finished trial, written whole and flushed before this returns; with a
        learned appearance, where following the light has taken it (``appearance``)."""
        entry = {"kind": "trial", "record": record.to_dict(), "kb": None if kb_stats is None else dict(kb_stats)}
        if appearance is not None:
            entry["appearance"] = dict(appearance)
        self._write(entry)
        self.done.setdefault(record.strategy, {})[record.index] = (record, None if kb_stats is None else dict(kb_stats))

    def _write(self, entry: Mapping[str, Any]) -> None:
        if self._fh is None:
            raise ValueError(f"the journal {self.path} is closed")
        with naming(self.path):
            self._fh.write(json.dumps(entry, default=json_default, separators=(",", ":")) + "\n")
            self._fh.flush()  # in the OS before the next trial starts: a killed process loses nothing

    def sync(self) -> None:
        """fsync: the journal survives a power cut too (called at the end of a campaign)."""
        if self._fh is not None:
            with naming(self.path):
                self._fh.flush()
                os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            try:
                self.sync()
            finally:
                fh, self._fh = self._fh, None
                with contextlib.suppress(OSError):  # sync said what failed; the data is what it is
                    fh.close()

    def __enter__(self) -> CampaignJournal:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


__all__ = ["ADDED_KEYS", "CampaignJournal", "JournalError", "RESUMABLE_KEYS"]
