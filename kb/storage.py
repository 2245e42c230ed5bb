"""The knowledge base's file: a snapshot and a journal of changes in one checksummed file.

Why this format (version 2). The base is saved after every grasp that taught it
something, and a grasp changes at most the 16 corners of one cell (eq. 6, 4.3): 16 of
the paper grid's 6,561 support points, 3.3 KB of a 1.4 MB base. Version 1 rewrote the
whole base as JSON with base64 arrays and a sha256 on every save (16-60 ms here, and
the write grows with the grid: 16x for g = 32 px, and a full-base fsync per grasp on
the SD card or laptop disk of a real arm). Version 2 appends what changed instead:

* **One file** (binary, whatever its name: ``kb.memory.MEMORY_SUFFIX`` for new files,
  ``.json`` for those named before), so that copying it copies the whole base (a
  journal beside it would be left behind without a word). Layout::

      [0, 512)     prelude: magic, version, length and sha256 of the header
      [512, 1024)  commit slot 0    [1024, 1536) commit slot 1
      [1536, ...)  header (JSON: grid, fields with dtypes and shapes)
                   record 0 (the snapshot), record 1, record 2 ... (the journal)

* **A record** holds the rows of the support points that differ from the previous
  state (found by comparing the arrays bitwise with a copy of what is on disk, so any
  change is caught, not only :meth:`learn`'s), as raw little-endian arrays, and the
  base's counters (JSON). Each record ends with ``sha256(previous hash + record)``: a
  chain from the header to the last record, so no record can be changed, dropped or
  reordered unnoticed. Record 0 holds every support point with data: the snapshot.
* **A save** appends a record, fdatasyncs it, then writes a commit slot (sequence
  number, end of the last record, chain hash, its own sha256). The two slots are
  written alternately, each in its own 512-byte sector, so a torn slot write leaves
  the other slot: the previous commit; a slot only ever names records already on disk
  (the next save's sync, or :meth:`BaseFile.close`, flushes it). A crash mid-save
  therefore leaves the previous state readable (the slot still ends before the
  half-written record, whose bytes are ignored); a process that dies loses nothing
  saved, a power cut at most the last save (as version 1's rename without a sync of the
  folder did). A file **shorter** than its last commit is refused as truncated: no
  truncation passes for an earlier state. One flush of ~3 KB per grasp: about 1 ms
  here on a quiet disk, the device's flush latency (~4 ms) when other work keeps it busy.
* **Compaction**: when the journal outgrows the snapshot (at least
  :data:`JOURNAL_MIN_BYTES`), the save writes the whole base as a new file with one
  record, atomically (temporary file, fsync, rename, fsync of the folder), as version
  1 did. The file stays under about twice the snapshot; loading replays at most that.

Considered and not taken: rewriting the whole base in a compact binary file each time
(simpler; 2-3 ms here for the paper's grid, but it grows with the grid and wears flash
by 1.4 MB per grasp); a journal of :meth:`learn` calls replayed on load (smaller, but a
change of the maths would change what an old file means); updating rows in place
(needs a journal anyway to stay atomic); a journal in a second file (see above).

Guarantees: nothing is unpickled; a file over :data:`MAX_FILE_BYTES` is refused before
it is read; a truncated, corrupt, foreign or future-version file is refused with
:class:`KnowledgeBaseFileError` naming it, and is never written over; values that are
not finite, flags other than 0/1, negative counts, indices off the grid are refused
even under a valid checksum; version 1 files are read (the next save writes version 2).

Why one module of about 640 lines, over the project's 600: it is one file format, whose
layout, reader (which must refuse every corruption and truncation), writer and
compaction are one design, tested together (``tests/test_kb_storage.py``). The parts
that can stand alone already do: the writer's lock is :mod:`kb.filelock`, the atomic
write :mod:`kb.atomicfile`. Version 1 (about 50 lines) shares the reader's checks of the
grid, counters and values, so a module of its own would import this one and be imported
by it.

One writer: whoever opens a base to learn into it holds an advisory lock
(``fcntl.flock`` on ``FILE.lock`` beside it, holding the writer's pid) until it closes
it or exits; a second writer gets :class:`KnowledgeBaseLockedError` naming the file and
the pid. A save without a held lock takes the lock for that save and checks that the
file is still the one it read. Readers take no lock: appends never change committed
bytes and a compaction replaces the file by a rename.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import logging
import math
import os
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomicfile import atomic_path, remove_stale_temporaries
from .errors import KnowledgeBaseFileError, KnowledgeBaseLockedError
from .filelock import WriterLock

log = logging.getLogger(__name__)

FORMAT = "rvm2-knowledge-base"
VERSION = 2
#: The first format: one JSON document with base64 arrays and a sha256 (read, not written).
VERSION_1 = 1
READ_VERSIONS = (VERSION_1, VERSION)
#: A base of the paper's grid takes about 1.4 MB (snapshot) plus at most as much journal,
#: 1.8 MB in version 1's JSON. 64 MiB admits grids twenty times finer (g = 32 px on
#: 640x480 images: 23 MB) and still refuses, before reading it whole, a file that is
#: not a base or was made huge by mistake.
MAX_FILE_BYTES = 64 * 1024 * 1024
#: The journal is compacted into a new snapshot when it grows past the snapshot's size
#: and at least this many bytes (about 75 grasps of 16 points).
JOURNAL_MIN_BYTES = 256 * 1024

MAGIC = b"\x89RVM2KB\n"
_PRELUDE = struct.Struct("<8sII32s")  # magic, version, header length, sha256 of the header
_SLOT = struct.Struct("<4sIQQ32s")  # b"KBSL", 0, sequence number, end of its last record, chain hash
_SLOT_MAGIC = b"KBSL"
_SECTOR = 512  # each commit slot in a sector of its own: a torn write of one leaves the other
_SLOT_OFFSETS = (_SECTOR, 2 * _SECTOR)
_HEADER_OFFSET = 3 * _SECTOR
_MAX_HEADER_BYTES = 16 * 1024
#: Objects and lists beyond a version 1 document's own that its strings' braces may add.
V1_CONTAINER_SLACK = 64
_FRAME = struct.Struct("<4sI")  # b"KBRC", body length; then the body and sha256(chain + body)
_FRAME_MAGIC = b"KBRC"
_BODY = struct.Struct("<QII")  # sequence number, length of the JSON counters, number of support points
_HASH = 32

#: (name, little-endian dtype, shape of one support point's entry) of every array.
Schema = tuple[tuple[str, str, tuple[int, ...]], ...]


def row_bytes(schema: Schema) -> int:
    """Bytes of one support point in a record: its index and its entry in every array."""
    return 4 + sum(np.dtype(dt).itemsize * math.prod(shape) for _, dt, shape in schema)


def max_points(schema: Schema) -> int:
    """The largest grid whose full base fits under the file cap: the journal grows to the
    snapshot's size (or :data:`JOURNAL_MIN_BYTES`) before it is compacted."""
    return (MAX_FILE_BYTES - JOURNAL_MIN_BYTES - 64 * 1024) // (2 * row_bytes(schema))


# -- reading ---------------------------------------------------------------------------
@dataclass
class FileState:
    """What a base file held when this process last read or wrote it."""

    version: int
    ident: tuple[int, int, int, int]  # device, inode, size, mtime (ns)
    header: dict = field(default_factory=dict)
    seq: int = 0  # sequence number of the last committed record
    end: int = 0  # where the last committed record ends
    chain: bytes = b""
    snapshot_bytes: int = 0
    journal_bytes: int = 0
    ignored_bytes: int = 0  # after the last commit: a save that was interrupted
    fell_back: bool = False  # a commit slot was damaged (a torn write): the other one was read

    @property
    def appendable(self) -> bool:
        return self.version == VERSION and not self.ignored_bytes and not self.fell_back

    def describe(self) -> str:
        if self.version == VERSION_1:
            return f"format version 1 (JSON), {self.ident[2] / 1024:.0f} KiB; the next save writes version {VERSION}"
        text = (f"format version {self.version}, {self.ident[2] / 1024:.0f} KiB: snapshot {self.snapshot_bytes / 1024:.0f} KiB"
                f" + {self.seq} journal records ({self.journal_bytes / 1024:.0f} KiB)")
        if self.ignored_bytes:
            text += f"; {self.ignored_bytes} bytes of an interrupted save ignored"
        if self.fell_back:
            text += "; one commit slot was damaged, the previous commit was read"
        return text


@dataclass
class Contents:
    """A file's base: the grid and counters (``meta``), the arrays, and the file's state."""

    meta: dict
    arrays: dict[str, np.ndarray]
    state: FileState


#: Checks a file's grid parameters and returns its number of support points (ValueError if invalid).
GridCheck = Callable[[float, tuple[int, int]], int]


def read_file(path: str | Path, schema: Schema, grid_points: GridCheck) -> Contents:
    """The base in ``path`` (version 1 or 2); :class:`KnowledgeBaseFileError` for anything else."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            st = os.fstat(fh.fileno())
            if st.st_size > MAX_FILE_BYTES:
                raise KnowledgeBaseFileError(f"{path} holds {st.st_size} bytes, over the cap of {MAX_FILE_BYTES} for a "
                                             "knowledge base: not read (a base of the paper's grid is about 2 MB)")
            raw = fh.read(MAX_FILE_BYTES + 1)  # to the end: a save may have appended since the fstat
    except OSError as exc:
        raise KnowledgeBaseFileError(f"cannot read knowledge base {path}: {exc}") from exc
    if len(raw) > MAX_FILE_BYTES:
        raise KnowledgeBaseFileError(f"{path} grew over the cap of {MAX_FILE_BYTES} bytes while it was read: not read")
    ident = (st.st_dev, st.st_ino, len(raw), st.st_mtime_ns)  # the size read, not the size at the fstat
    if raw.startswith(MAGIC[:4]):
        meta, arrays, state = _Reader(str(path), raw, schema, grid_points).read()
        state.ident = ident
        return Contents(meta, arrays, state)
    if raw[:64].lstrip()[:1] == b"{":
        containers = raw.count(b"{") + raw.count(b"[")  # counted in the bytes: no object is built
        if containers > v1_max_containers(schema):
            raise KnowledgeBaseFileError(
                f"{path} is not a knowledge-base file: its JSON holds {containers} objects and lists, a version 1 "
                f"base at most {v1_max_containers(schema)} (its arrays are base64 strings): not parsed")
        try:
            doc = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise KnowledgeBaseFileError(f"{path} is not a knowledge-base file (truncated or foreign): {exc}") from exc
        meta, arrays = decode_v1(doc, str(path), schema, grid_points)
        return Contents(meta, arrays, FileState(VERSION_1, ident))
    raise KnowledgeBaseFileError(f"{path} is not a knowledge-base file (it starts with {raw[:8]!r})")


def _checked_meta(meta: Mapping, origin: str, keys: tuple[str, ...]) -> dict:
    """Types and ranges of the grid parameters and counters (``image_size`` comes back a tuple)."""
    out: dict = {}
    for key in keys:
        if key not in meta:
            raise KnowledgeBaseFileError(f"{origin} is malformed: no {key!r}")
        v = meta[key]
        if key == "grid_constant":
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0
        elif key == "image_size":
            ok = isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and 0 < x <= 1 << 20 for x in v)
        elif key == "update_rule":
            ok = isinstance(v, str)
        else:  # n_events, n_points
            ok = isinstance(v, int) and not isinstance(v, bool) and v >= 0
        if not ok:
            raise KnowledgeBaseFileError(f"{origin} is malformed: {key} = {v!r}")
        out[key] = tuple(v) if key == "image_size" else v
    return out


def _grid_size(meta: dict, origin: str, schema: Schema, grid_points: GridCheck) -> int:
    try:
        n = int(grid_points(float(meta["grid_constant"]), meta["image_size"]))
    except (ValueError, OverflowError) as exc:
        raise KnowledgeBaseFileError(f"{origin} holds an invalid grid: {exc}") from exc
    if n > max_points(schema):
        raise KnowledgeBaseFileError(f"{origin} holds a grid of {n} support points, over the {max_points(schema)} "
                                     f"a file under the cap of {MAX_FILE_BYTES} bytes can hold")
    return n


def _checked_values(name: str, values: np.ndarray, origin: str, where: str, points: np.ndarray | None = None) -> None:
    """Finite floats, flags 0 or 1, counts >= 0: refused otherwise, whatever the checksum says."""
    if values.dtype.kind == "f":
        bad, what = ~np.isfinite(values), "non-finite values"
    elif values.dtype.itemsize == 1:
        bad, what = values > 1, "flags other than 0 and 1"
    else:
        bad, what = values < 0, "negative counts"
    if bad.any():
        rows = np.flatnonzero(bad.reshape(len(values), -1).any(axis=1))
        at = (rows if points is None else points[rows])[:5].tolist()
        raise KnowledgeBaseFileError(f"{origin} holds {what} in {name!r} ({where}, support points {at}): refused "
                                     "(written by a faulty program?); the file is left as it is")


class _Reader:
    """Parses a version 2 file held in memory (see the module docstring for the layout).

    The records are checked one by one (frame, chain hash, indices) and their rows are
    gathered; the values are then checked and applied field by field, the latest record
    of a support point winning: a long journal costs a few numpy calls, not a few per record.
    """

    def __init__(self, origin: str, raw: bytes, schema: Schema, grid_points: GridCheck) -> None:
        self.origin, self.raw, self.schema, self.grid_points = origin, memoryview(raw), schema, grid_points
        self.row = row_bytes(schema)
        self.points: list[np.ndarray] = []  # indices of each record's support points
        self.blocks: dict[str, list[memoryview]] = {name: [] for name, _, _ in schema}

    def corrupt(self, what: str) -> KnowledgeBaseFileError:
        return KnowledgeBaseFileError(f"{self.origin} {what}: the file is corrupt")

    def read(self) -> tuple[dict, dict[str, np.ndarray], FileState]:
        raw, origin = self.raw, self.origin
        size = len(raw)
        if size < _HEADER_OFFSET:
            raise KnowledgeBaseFileError(f"{origin} is truncated: {size} bytes, shorter than the header")
        magic, version, hlen, hsha = _PRELUDE.unpack_from(raw, 0)
        if magic != MAGIC:
            raise KnowledgeBaseFileError(f"{origin} is not a knowledge-base file (magic {bytes(magic)!r})")
        if version != VERSION:
            raise KnowledgeBaseFileError(f"{origin} has version {version}; this program reads versions {READ_VERSIONS}")
        if hlen > _MAX_HEADER_BYTES or any(raw[_PRELUDE.size:_SLOT_OFFSETS[0]]):  # padding is zero: every byte counts
            raise self.corrupt("has a damaged prelude")
        if _HEADER_OFFSET + hlen > size:
            raise KnowledgeBaseFileError(f"{origin} is truncated: {size} bytes, shorter than its header")
        header_bytes = raw[_HEADER_OFFSET:_HEADER_OFFSET + hlen]
        if hashlib.sha256(header_bytes).digest() != hsha:
            raise self.corrupt("fails its header checksum")
        header = self.header(bytes(header_bytes))
        n = header["n_points"]
        slots = [s for s in (self.slot(off) for off in _SLOT_OFFSETS) if s is not None]
        if not slots:
            raise self.corrupt("has no intact commit slot")
        seq, end, chain = max(slots)
        fell_back = len(slots) < 2
        if fell_back:
            log.warning("%s: a commit slot is damaged (a save interrupted while writing it?): reading commit %d", origin, seq)
        if end > size:
            raise KnowledgeBaseFileError(f"{origin} is truncated: it holds {size} bytes, its last save ended at byte {end}")
        start = _HEADER_OFFSET + hlen
        counters: object = None
        prev, pos, k, snapshot = hsha, start, 0, 0
        while pos < end:
            if pos + _FRAME.size > end:
                raise self.corrupt(f"has a damaged record at byte {pos}")
            fmagic, blen = _FRAME.unpack_from(raw, pos)
            stop = pos + _FRAME.size + blen
            if fmagic != _FRAME_MAGIC or stop + _HASH > end:
                raise self.corrupt(f"has a damaged record at byte {pos}")
            body = raw[pos + _FRAME.size:stop]
            h = hashlib.sha256(prev)
            h.update(body)
            prev = h.digest()
            if prev != raw[stop:stop + _HASH]:
                raise self.corrupt(f"fails the checksum of record {k} (byte {pos})")
            counters = self.record(body, k, n)
            pos, k = stop + _HASH, k + 1
            if k == 1:
                snapshot = pos - start
        if k != seq + 1 or prev != chain or pos != end:
            raise self.corrupt(f"does not match its commit slot (records {k}, commit {seq})")
        if size > end:
            log.info("%s: %d bytes after the last commit (an interrupted save) ignored", origin, size - end)
        if not isinstance(counters, dict):
            raise self.corrupt("has unreadable counters")
        meta = {**header, **_checked_meta(counters, origin, ("n_events", "update_rule"))}
        state = FileState(VERSION, (0, 0, size, 0), header, seq, end, prev, snapshot, end - start - snapshot,
                          size - end, fell_back)
        return meta, self.apply(n), state

    def header(self, text: bytes) -> dict:
        try:
            doc = json.loads(text)
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise self.corrupt(f"has an unreadable header ({exc})") from exc
        if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") != VERSION:
            raise self.corrupt("has a header of another format")
        fields = doc.get("fields")
        expect = [[name, dt, list(shape)] for name, dt, shape in self.schema]
        if fields != expect:
            raise KnowledgeBaseFileError(f"{self.origin} holds the arrays {fields!r}; this program expects {expect!r} "
                                         "(name, dtype, shape per support point)")
        meta = _checked_meta(doc, self.origin, ("grid_constant", "image_size", "n_points"))
        n = _grid_size(meta, self.origin, self.schema, self.grid_points)
        if meta["n_points"] != n:
            raise KnowledgeBaseFileError(f"{self.origin} says {meta['n_points']} support points, its grid has {n}")
        return meta

    def slot(self, off: int) -> tuple[int, int, bytes] | None:
        body = self.raw[off:off + _SLOT.size]
        if hashlib.sha256(body).digest() != self.raw[off + _SLOT.size:off + _SLOT.size + _HASH] \
                or any(self.raw[off + _SLOT.size + _HASH:off + _SECTOR]):
            return None
        magic, _, seq, end, chain = _SLOT.unpack(body)
        return (seq, end, bytes(chain)) if magic == _SLOT_MAGIC else None

    def record(self, body: memoryview, k: int, n: int) -> object:
        """Check record ``k`` and gather its rows; its counters."""
        if len(body) < _BODY.size:
            raise self.corrupt(f"has a short record {k}")
        seq, mlen, count = _BODY.unpack_from(body, 0)
        off = _BODY.size + mlen
        if seq != k or count > n or off + count * self.row != len(body):
            raise self.corrupt(f"has a malformed record {k}")
        try:
            counters = json.loads(bytes(body[_BODY.size:off]))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise self.corrupt(f"has unreadable counters in record {k}") from exc
        idx = np.frombuffer(body, "<u4", count, off)
        off += 4 * count
        if count and (idx[-1] >= n or (count > 1 and np.any(idx[1:] <= idx[:-1]))):
            raise self.corrupt(f"has support-point indices out of order or off the grid in record {k}")
        self.points.append(idx)
        for name, dt, shape in self.schema:
            nbytes = count * np.dtype(dt).itemsize * math.prod(shape)
            self.blocks[name].append(body[off:off + nbytes])
            off += nbytes
        return counters

    def apply(self, n: int) -> dict[str, np.ndarray]:
        """The arrays: every record's rows in order (values checked first)."""
        points = np.concatenate(self.points) if self.points else np.zeros(0, dtype="<u4")
        last, first_from_end = np.unique(points[::-1], return_index=True)
        take = len(points) - 1 - first_from_end  # each support point's latest row
        arrays = {}
        for name, dt, shape in self.schema:
            values = np.frombuffer(b"".join(self.blocks[name]), dtype=dt).reshape((len(points), *shape))
            _checked_values(name, values, self.origin, "records", points)
            arrays[name] = np.zeros((n, *shape), dtype=dt)
            arrays[name][last] = values[take]
        return arrays


def v1_max_containers(schema: Schema) -> int:
    """The most JSON objects and lists a version 1 document may hold: the document, its
    payload, ``image_size``, ``arrays`` and each array's spec and shape, with room for
    braces in its strings. A file of millions of ``{}`` (63 MiB took 1.75 GB to parse
    and refuse) is refused from this count, before ``json.loads`` builds anything."""
    return 4 + 2 * len(schema) + V1_CONTAINER_SLACK


def decode_v1(doc: object, origin: str, schema: Schema, grid_points: GridCheck) -> tuple[dict, dict[str, np.ndarray]]:
    """The grid, counters and arrays of a version 1 document (``KnowledgeBase.to_dict``)."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise KnowledgeBaseFileError(f"{origin} is not a knowledge-base file (format {doc.get('format') if isinstance(doc, dict) else None!r})")
    if doc.get("version") != VERSION_1:
        raise KnowledgeBaseFileError(f"{origin} has version {doc.get('version')!r}; this program reads versions {READ_VERSIONS}"
                                     " (version 2 is not JSON)")
    payload = doc.get("payload")
    if not isinstance(payload, dict) or doc.get("sha256") != v1_digest(payload):
        raise KnowledgeBaseFileError(f"{origin} fails its checksum: the file is corrupt")
    meta = _checked_meta(payload, origin, ("grid_constant", "image_size", "update_rule", "n_events"))
    n = _grid_size(meta, origin, schema, grid_points)
    arrays = {}
    specs = payload.get("arrays")
    for name, dt, shape in schema:
        spec = specs.get(name) if isinstance(specs, dict) else None
        if not isinstance(spec, dict):
            raise KnowledgeBaseFileError(f"{origin} is malformed: no array {name!r}")
        want = [n, *shape]
        if spec.get("dtype") != dt or spec.get("shape") != want:
            raise KnowledgeBaseFileError(f"{origin}: array {name!r} is {spec.get('dtype')!r} of shape {spec.get('shape')!r}, "
                                         f"expected {dt!r} of shape {want}")
        try:
            data = base64.b64decode(spec.get("data"), validate=True)
            values = np.frombuffer(data, dtype=dt).reshape(want)
        except (TypeError, ValueError, binascii.Error) as exc:
            raise KnowledgeBaseFileError(f"{origin} is malformed: array {name!r}: {exc}") from exc
        _checked_values(name, values, origin, "version 1")
        arrays[name] = values
    meta["n_points"] = n
    return meta, arrays


def encode_v1(meta: Mapping, arrays: Mapping[str, np.ndarray], schema: Schema) -> dict:
    """A version 1 document (JSON-able, base64 little-endian arrays, sha256)."""
    payload = {
        "grid_constant": meta["grid_constant"],
        "image_size": list(meta["image_size"]),
        "update_rule": meta["update_rule"],
        "n_events": meta["n_events"],
        "arrays": {},
    }
    for name, dt, _ in schema:
        v = np.ascontiguousarray(arrays[name], dtype=dt)
        payload["arrays"][name] = {"dtype": v.dtype.str, "shape": list(v.shape), "data": base64.b64encode(v.tobytes()).decode("ascii")}
    return {"format": FORMAT, "version": VERSION_1, "sha256": v1_digest(payload), "payload": payload}


def v1_digest(payload: dict) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode("utf-8")).hexdigest()


# -- writing ---------------------------------------------------------------------------
def _changed_rows(arrays: Mapping[str, np.ndarray], old: Mapping[str, np.ndarray] | None, n: int) -> np.ndarray:
    """Indices of the support points whose entries differ bitwise (-0.0 and NaN count) from
    ``old``, or from zero (None). Against ``old`` only a few rows differ: the flat indices of
    the differing elements are cheaper than a reduction along each row (0.2 against 0.7 ms)."""
    rows, mask = [], np.zeros(n, dtype=bool)
    for name, cur in arrays.items():
        a = cur.reshape(n, -1)
        a = a.view(np.int64) if a.dtype.kind == "f" else a
        if old is None:
            mask |= (a != 0).any(axis=1)
        else:
            b = old[name].reshape(n, -1)
            rows.append(np.flatnonzero(a != (b.view(np.int64) if b.dtype.kind == "f" else b)) // a.shape[1])
    return np.flatnonzero(mask) if old is None else np.unique(np.concatenate(rows))


def _record(seq: int, prev: bytes, meta: Mapping, arrays: Mapping[str, np.ndarray], idx: np.ndarray, schema: Schema,
            origin: str) -> tuple[bytes, bytes]:
    """(the framed record, its chain hash) of the rows ``idx``; non-finite values are refused."""
    counters = json.dumps({"n_events": meta["n_events"], "update_rule": meta["update_rule"]}, separators=(",", ":")).encode()
    parts = [_BODY.pack(seq, len(counters), idx.size), counters, idx.astype("<u4").tobytes()]
    for name, dt, _ in schema:
        block = np.ascontiguousarray(arrays[name][idx], dtype=dt)
        if block.dtype.kind == "f" and not np.isfinite(block).all():
            bad = idx[~np.isfinite(block.reshape(idx.size, -1)).all(axis=1)][:5].tolist()
            raise ValueError(f"not saved to {origin}: {name!r} holds non-finite values at support points {bad}")
        parts.append(block.tobytes())
    body = b"".join(parts)
    h = hashlib.sha256(prev)
    h.update(body)
    digest = h.digest()
    return b"".join((_FRAME.pack(_FRAME_MAGIC, len(body)), body, digest)), digest


def _slot(seq: int, end: int, chain: bytes) -> bytes:
    body = _SLOT.pack(_SLOT_MAGIC, 0, seq, end, chain)
    return body + hashlib.sha256(body).digest()


def _pwrite_all(fd: int, data: bytes, offset: int) -> None:
    view = memoryview(data)
    while view:
        done = os.pwrite(fd, view, offset)
        view, offset = view[done:], offset + done


def _sync(fd: int) -> None:
    (getattr(os, "fdatasync", None) or os.fsync)(fd)


class BaseFile:
    """A base's file as this process knows it, and its writer.

    ``state`` is what the file held when last read or written here (None: there was no
    file); ``known`` is False for a path this process has not read, which a save
    replaces only if it holds a base. ``shadow`` is a copy of the arrays as on disk: a
    save appends the support points that differ from it. ``lock`` (a held
    :class:`WriterLock`) makes this process the base's writer until :meth:`close`.
    """

    def __init__(self, path: str | Path, schema: Schema, grid_points: GridCheck, state: FileState | None = None, *,
                 known: bool = True, shadow: Mapping[str, np.ndarray] | None = None) -> None:
        self.path = Path(path)
        self.schema, self.grid_points = schema, grid_points
        self.state = state
        self.known = known
        self.shadow = {k: np.array(v) for k, v in shadow.items()} if shadow is not None else None
        self.lock: WriterLock | None = None
        self._fd: int | None = None
        self._broken = False  # a failed append: the next save compacts
        self.last_write = ""  # "append" or "compact", for benchmarks and tests

    def same_path(self, path: str | Path) -> bool:
        return os.path.abspath(path) == os.path.abspath(self.path)

    def close(self) -> None:
        """Sync the last commit, release the lock and the open file; what this process
        knows of the file stays."""
        if self._fd is not None:
            try:
                _sync(self._fd)
            except OSError as exc:
                log.warning("%s: the last save may not be on disk: %s", self.path, exc)
            os.close(self._fd)
            self._fd = None
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    def write(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        """Save ``arrays`` and ``meta``: one appended record, or a compaction (see the module docstring)."""
        if self.lock is not None and self.lock.inherited:
            raise KnowledgeBaseLockedError(f"{self.path}: this process was forked from its writer; only the writer saves it")
        n = meta["n_points"]
        if n > max_points(self.schema):
            raise ValueError(f"a base of {n} support points would not fit under the file cap of {MAX_FILE_BYTES} bytes")
        held = self.lock is not None and self.lock.held
        lock = self.lock if held else WriterLock(self.path).acquire()
        try:
            self._check_unchanged()
            st = self.state
            if st is not None and st.appendable and self.shadow is not None and not self._broken \
                    and all(st.header.get(k) == meta[k] for k in ("grid_constant", "image_size", "n_points")):
                idx = _changed_rows(arrays, self.shadow, n)
                frame, chain = _record(st.seq + 1, st.chain, meta, arrays, idx, self.schema, str(self.path))
                if st.journal_bytes + len(frame) <= max(JOURNAL_MIN_BYTES, st.snapshot_bytes):
                    self._append(frame, chain, held)
                    for name, shadow in self.shadow.items():
                        shadow[idx] = arrays[name][idx]
                    return
            self._compact(meta, arrays, held)
        finally:
            if not held:
                lock.release()  # type: ignore[union-attr]

    def _check_unchanged(self) -> None:
        """The file is still what this process last read or wrote; else another writer has been at it."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            st = None
        if not self.known:
            if st is not None:  # replace a base, never anything else
                try:
                    read_file(self.path, self.schema, self.grid_points)
                except KnowledgeBaseFileError as exc:
                    raise KnowledgeBaseFileError(f"{exc}; not overwritten (move it away to start a new base there)") from exc
            return
        ident = None if st is None else _ident(st)
        if ident != (self.state.ident if self.state is not None else None):
            raise KnowledgeBaseLockedError(f"{self.path} was changed by another writer since this process read it "
                                           "(or it was removed): not overwritten; open it again to go on learning")

    def _append(self, frame: bytes, chain: bytes, held: bool) -> None:
        st = self.state
        assert st is not None
        fd = self._fd if self._fd is not None else os.open(self.path, os.O_RDWR | os.O_CLOEXEC)
        try:
            if _ident(os.fstat(fd))[:2] != st.ident[:2]:
                raise KnowledgeBaseLockedError(f"{self.path} was replaced by another writer: not written")
            _pwrite_all(fd, frame, st.end)
            _sync(fd)  # the record (and the previous slot) on disk before a slot names it
            _pwrite_all(fd, _slot(st.seq + 1, st.end + len(frame), chain), _SLOT_OFFSETS[(st.seq + 1) % 2])
            ident = _ident(os.fstat(fd))
        except BaseException:
            self._broken = True
            if fd != self._fd:
                os.close(fd)
            raise
        st.seq, st.end, st.chain, st.ident = st.seq + 1, st.end + len(frame), chain, ident
        st.journal_bytes += len(frame)
        self.last_write = "append"
        if held:
            self._fd = fd
        elif fd != self._fd:
            os.close(fd)

    def _compact(self, meta: Mapping, arrays: Mapping[str, np.ndarray], held: bool) -> None:
        grid = {"grid_constant": meta["grid_constant"], "image_size": tuple(meta["image_size"]), "n_points": meta["n_points"]}
        header = {"format": FORMAT, "version": VERSION, **grid, "image_size": list(grid["image_size"]),
                  "fields": [[name, dt, list(shape)] for name, dt, shape in self.schema]}
        hbytes = json.dumps(header, separators=(",", ":")).encode()
        hsha = hashlib.sha256(hbytes).digest()
        idx = _changed_rows(arrays, None, meta["n_points"])
        frame, chain = _record(0, hsha, meta, arrays, idx, self.schema, str(self.path))
        end = _HEADER_OFFSET + len(hbytes) + len(frame)
        if end > MAX_FILE_BYTES:
            raise ValueError(f"not saved to {self.path}: {end} bytes would exceed the cap of {MAX_FILE_BYTES}")
        head = bytearray(_HEADER_OFFSET)
        _PRELUDE.pack_into(head, 0, MAGIC, VERSION, len(hbytes), hsha)
        for off in _SLOT_OFFSETS:
            head[off:off + _SLOT.size + _HASH] = _slot(0, end, chain)
        fd = self._write_new(b"".join((head, hbytes, frame)))
        if self._fd is not None:
            os.close(self._fd)
        self._fd = fd if held else None
        ident = _ident(os.fstat(fd))
        if not held:
            os.close(fd)
        self.state = FileState(VERSION, ident, grid, 0, end, chain, len(frame), 0)
        self.known, self._broken = True, False
        self.shadow = {name: np.array(arrays[name]) for name, _, _ in self.schema}
        self.last_write = "compact"

    def _write_new(self, data: bytes) -> int:
        """Write ``data`` as the new file atomically; the open descriptor of the new file."""
        remove_stale_temporaries(self.path)
        fd = -1
        try:
            with atomic_path(self.path) as tmp:  # the folder exists: the lock file is in it
                fd = os.open(tmp, os.O_RDWR)
                _pwrite_all(fd, data, 0)
        except BaseException:
            if fd >= 0:
                os.close(fd)
            raise
        return fd


def _ident(st: os.stat_result) -> tuple[int, int, int, int]:
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


