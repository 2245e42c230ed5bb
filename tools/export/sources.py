"""What ``rvm2 export`` reads: a campaign's folder, a folder of recorded grasps, one
recorded grasp, or a serial session log, turned into time-ordered messages.

:func:`kind_of` tells which a path is; :func:`collect` gives its messages and the
file's metadata. The campaign's own files are read, never written.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from movemaster.sessionlog import LOG_FORMAT, read_log
from tools.rundir import RunDir

from .schemas import DEFAULT_JPEG_QUALITY
from .messages import (Message, grasp_messages, memory_events_from_record, memory_messages, serial_messages,
                       sorted_messages, topic, trial_messages)

log = logging.getLogger(__name__)

KINDS = ("campaign", "record", "grasp", "grasp-mcap", "session-log")
#: What the times of each kind of export are measured on (the file's metadata says it too).
CLOCKS = {
    "campaign": "the twin's simulated clock of each strategy (s since its twin started); serial lines on their "
                "session log's t (the same clock, counted from the log's start)",
    "record": "the twin's simulated clock of each strategy (s since its twin started)",
    "grasp": "the frames' timestamps (the twin's simulated clock in a campaign's recording)",
    "grasp-mcap": "the twin's simulated clock",
    "session-log": "the session log's t (s since the log began, on the clock its header names)",
}


def _is_session_log(path: Path) -> bool:
    if not path.is_file():
        return False
    with open(path, encoding="ascii", errors="replace") as fh:
        first = fh.readline()
    try:
        head = json.loads(first)
    except json.JSONDecodeError:
        return False
    return isinstance(head, dict) and head.get("format") == LOG_FORMAT


def kind_of(path: str | Path) -> str:
    """Which of :data:`KINDS` ``path`` is; ``ValueError`` saying what it holds if none."""
    from vision.record import is_session

    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p} does not exist")
    if p.is_dir():
        if RunDir(p).journal.is_file():
            return "campaign"
        if is_session(p):
            return "grasp"
        if any(p.glob("grasps-*.jsonl")) or any(is_session(c) for c in p.iterdir() if c.is_dir()) or any(p.glob("*.mcap")):
            return "record"
        raise ValueError(f"{p} is not a campaign folder (no {RunDir.journal}), a recorded grasp (no session.json) "
                         "nor a folder of recorded grasps")
    if p.suffix == ".mcap":
        return "grasp-mcap"
    if _is_session_log(p):
        return "session-log"
    raise ValueError(f"{p} is neither a {LOG_FORMAT} file nor a folder rvm2 export reads")


@dataclass
class Collected:
    """An export's messages (time order) and the MCAP metadata that says what they are."""

    kind: str
    messages: list[Message]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    grasps: int = 0


def collect(path: str | Path, *, record: str | Path | None = None, logs: Sequence[str | Path] = (),
            strategy: str | None = None, jpeg_quality: int = DEFAULT_JPEG_QUALITY) -> Collected:
    """The messages of ``path`` (:func:`kind_of`). A campaign's recorded grasps and session
    logs are found from its configuration unless ``record`` / ``logs`` name them;
    ``strategy`` keeps one strategy's topics only."""
    p = Path(path)
    kind = kind_of(p)
    grasps = 0
    if kind == "session-log":
        msgs = list(serial_messages(read_log(p)))
    elif kind == "grasp":
        msgs, grasps = list(_grasp_folder(p, "", jpeg_quality)), 1
    elif kind == "grasp-mcap":
        msgs, grasps = list(_grasp_mcap(p, "")), 1
    elif kind == "record":
        msgs, grasps = _record_folder(p, strategy, jpeg_quality)
    else:
        msgs, grasps = _campaign(p, record, logs, strategy, jpeg_quality)
    meta = {"rvm2": {"kind": kind, "source": str(p), "clock": CLOCKS[kind], "grasps": str(grasps)}}
    return Collected(kind, sorted_messages(msgs), meta, grasps)


# -- recorded grasps ---------------------------------------------------------------------
def _jpeg_reader(entries: Sequence[tuple[float, float, Path, Path]], quality: int):  # type: ignore[no-untyped-def]
    """``jpeg(pair, camera)`` for a recorded session: its image read and re-encoded as JPEG
    (reading the PNGs is most of an export's time: 8 ms a 512x512 frame here, and two
    threads made it no faster on this loaded 2-core machine)."""
    import cv2

    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]

    def jpeg(n: int, cam: int) -> bytes:
        path = entries[n][2 + cam]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"cannot read the recorded image {path}")
        ok, data = cv2.imencode(".jpg", image, params)
        if not ok:
            raise ValueError(f"cannot encode {path} as JPEG")
        return data.tobytes()

    return jpeg


def _grasp_folder(folder: Path, prefix: str, quality: int, *, memory: bool = True) -> Iterator[Message]:
    """A kept grasp's session folder (or any recorded session: frames only)."""
    from tools.campaign.recording import load_shots
    from vision.record import load_session

    session = load_session(folder)
    shots, grasp = load_shots(folder)
    if not shots:  # a plain recorded session: its frames and times
        shots = [{"pair": n, "t": [e[0], e[1]]} for n, e in enumerate(session.entries)]
    if len(shots) != len(session):
        raise ValueError(f"{folder}: {len(shots)} shots but {len(session)} recorded pairs")
    yield from grasp_messages(grasp, shots, _jpeg_reader(session.entries, quality), prefix)
    if memory:
        yield from memory_messages(grasp.get("memory", ()), prefix)


def _grasp_mcap(path: Path, prefix: str, *, memory: bool = True) -> Iterator[Message]:
    """A grasp recorded as MCAP (``--record-format mcap``): its messages as stored."""
    from .mcapfile import read_mcap

    for m in read_mcap(path, decode=False):
        if not memory and m.topic == "/memory/events":
            continue
        yield Message(topic(prefix, m.topic), m.t, m.schema, {}, raw=m.raw)


def _read_index(folder: Path, strategy: str) -> dict[int, dict]:
    from tools.campaign.recording import index_path

    path = index_path(folder, strategy)
    out: dict[int, dict] = {}
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                log.warning("%s: a line that is not JSON (cut by a kill?) is skipped", path)
                continue
            out[int(entry["trial"])] = entry  # a resumed campaign's later line wins
    return out


def _kept(folder: Path, strategy: str, index: dict[int, dict]) -> list[Path]:
    """The kept grasps of ``strategy`` in ``folder``, in trial order."""
    names = {e["kept"] for e in index.values() if e.get("kept")}
    found = sorted(set(folder.glob(f"{strategy}-[0-9][0-9][0-9][0-9]")) | set(folder.glob(f"{strategy}-[0-9][0-9][0-9][0-9].mcap")))
    return [p for p in found if not names or p.name in names]


def _grasps_of(folder: Path, strategy: str, prefix: str, quality: int, index: dict[int, dict], *, memory: bool
               ) -> tuple[list[Message], int]:
    msgs: list[Message] = []
    kept = _kept(folder, strategy, index)
    for p in kept:
        msgs += list(_grasp_mcap(p, prefix, memory=memory) if p.suffix == ".mcap" else _grasp_folder(p, prefix, quality, memory=memory))
    return msgs, len(kept)


def _strategies_in(folder: Path) -> list[str]:
    names = {p.name[len("grasps-"):-len(".jsonl")] for p in folder.glob("grasps-*.jsonl")}
    for p in folder.iterdir():
        stem = p.name[:-len(".mcap")] if p.name.endswith(".mcap") else p.name
        head, _, num = stem.rpartition("-")
        if head and len(num) == 4 and num.isdigit() and (p.is_dir() or p.suffix == ".mcap"):
            names.add(head)
    return sorted(names)


def _prefix(strategy: str, strategies: Sequence[str]) -> str:
    """Topics of one strategy are bare (``/camera1/...``); several go under ``/<strategy>``."""
    return "" if len(strategies) == 1 else f"/{strategy}"


def _record_folder(folder: Path, only: str | None, quality: int) -> tuple[list[Message], int]:
    strategies = [s for s in _strategies_in(folder) if only is None or s == only]
    if not strategies:
        raise ValueError(f"{folder} holds no recorded grasps" + (f" of {only}" if only else ""))
    msgs: list[Message] = []
    n = 0
    for s in strategies:
        pre = _prefix(s, strategies)
        index = _read_index(folder, s)
        got, k = _grasps_of(folder, s, pre, quality, index, memory=False)
        msgs += got
        n += k
        msgs += list(memory_messages((e for entry in index.values() for e in entry.get("memory", ())), pre))
    return msgs, n


# -- a campaign's folder -----------------------------------------------------------------
def read_journal(path: Path) -> tuple[dict, list[dict]]:
    """A campaign journal's header and entries, read only (a last line cut by a kill is skipped)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines:
        raise ValueError(f"{path} is empty: not a campaign journal")
    entries = []
    for n, line in enumerate(lines, 1):
        try:
            entries.append(json.loads(line))
        except json.JSONDecodeError:
            if n == len(lines):
                log.warning("%s: the last line was cut (the campaign was killed mid-write); ignored", path)
                break
            raise ValueError(f"{path}: line {n} is not JSON") from None
    head = entries[0]
    if not isinstance(head, dict) or head.get("kind") != "header":
        raise ValueError(f"{path} is not a campaign journal (no header)")
    return head, entries[1:]


def _existing(value: Any, *bases: Path) -> Path | None:
    if not value:
        return None
    p = Path(value)
    for candidate in (p, *(b / p for b in bases if not p.is_absolute())):
        if candidate.exists():
            return candidate
    return None


def _log_paths(run: Path, logs: Sequence[str | Path], strategies: Sequence[str]) -> dict[str, Path]:
    """Each strategy's session log: from ``logs`` (the files, or the campaign's ``--log``
    name), else from the campaign's result (``campaign.json`` keeps ``--log``)."""
    given = [Path(x) for x in logs]
    if not given and RunDir(run).result.is_file():
        cfg = json.loads(RunDir(run).result.read_text(encoding="utf-8")).get("config", {})
        if cfg.get("log"):
            given = [Path(cfg["log"])]
    out: dict[str, Path] = {}
    for g in given:
        for s in strategies:
            named = g.with_name(f"{g.stem}-{s}{g.suffix}")  # the campaign's --log: one file per strategy
            own = g.stem.endswith(f"-{s}") or len(strategies) == 1  # or that strategy's file itself
            for candidate in (named, g) if own else (named,):
                found = _existing(candidate, run)
                if found is not None and found.is_file() and s not in out:
                    out[s] = found
    return out


def _campaign(run: Path, record: str | Path | None, logs: Sequence[str | Path], only: str | None, quality: int
              ) -> tuple[list[Message], int]:
    head, entries = read_journal(RunDir(run).journal)
    config = head.get("config", {})
    strategies = [s for s in config.get("strategies", []) if only is None or s == only]
    if not strategies:
        raise ValueError(f"{run}: no strategy {only!r} in this campaign (it ran {', '.join(config.get('strategies', []))})")
    rec_dir = _existing(record if record is not None else config.get("record"), run)
    if record is not None and rec_dir is None:
        raise ValueError(f"--record {record}: no such folder")
    if config.get("record") and rec_dir is None:
        log.warning("the campaign recorded grasps into %s, which is not there: exported without frames", config["record"])
    log_files = _log_paths(run, logs, strategies)
    msgs: list[Message] = [Message("/campaign/config", 0.0, "rvm2/CampaignConfig", config)]
    grasps = 0
    for s in strategies:
        pre = _prefix(s, strategies)
        index = _read_index(rec_dir, s) if rec_dir is not None else {}
        clock = 0.0  # where the index has no times: the trials' own durations laid end to end
        for e in entries:
            if e.get("kind") == "learning" and e.get("strategy") == s:
                before = index.get(int(e["learning"].get("before_trial", 1)), {})
                msgs.append(Message(topic(pre, "/vision/learning"), float(before.get("begin_t") or 0.0), "rvm2/Learning",
                                    e["learning"]))
            if e.get("kind") != "trial" or e["record"].get("strategy") != s:
                continue
            r = e["record"]
            i = int(r["index"])
            got = index.get(i)
            if got is not None and got.get("end_t") is not None:
                t_end = float(got["end_t"])
                events = got.get("memory", [])
            else:
                t_start, t_end = clock, clock + float(r.get("sim_seconds") or 0.0)
                events = memory_events_from_record(r, t_start, t_end)
            clock = t_end
            msgs += list(trial_messages(t_end, r, e.get("kb"), e.get("appearance"), pre))
            msgs += list(memory_messages(events, pre))
        if rec_dir is not None:
            got, k = _grasps_of(rec_dir, s, pre, quality, index, memory=False)
            msgs += got
            grasps += k
        if s in log_files:
            msgs += list(serial_messages(read_log(log_files[s]), pre))
        elif config.get("backend", "serial") == "serial":
            log.info("no session log of %s found (the campaign's --log, or rvm2 export --log): no serial topics", s)
    return msgs, grasps


def topics_of(messages: Iterable[Message]) -> dict[str, int]:
    """Messages per topic."""
    out: dict[str, int] = {}
    for m in messages:
        out[m.topic] = out.get(m.topic, 0) + 1
    return out
