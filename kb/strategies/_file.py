"""The file of a strategy's memory (every strategy but the paper's base, whose format is
:mod:`kb.storage`): one checksummed, versioned binary file, written whole and atomically.

Why not the paper's format: :mod:`kb.storage` journals the rows of a fixed grid of
support points; these memories are small (a few hundred samples or nodes, at most a
few MB) and change shape (samples are added and merged, nodes move), so a save writes
the whole memory again (well under 10 ms for the largest here). Layout::

    magic (8 bytes) | version (u32) | header length (u32) | header (JSON, utf-8)
    | the arrays, raw little-endian, in the header's order | sha256 of all before (32)

The header names the format, the version, the strategy, the memory's settings and
counters (``meta``, plain JSON) and each array's name, dtype and shape. Nothing is
unpickled. A file is refused with :class:`~kb.storage.KnowledgeBaseFileError` naming
it if it is over :data:`MAX_FILE_BYTES`, truncated, has any byte changed (the sha256),
is of another strategy (a file naming a former name of this one is its own: see
``Memory.former_names``) or a later version, or holds arrays of another dtype, shape or
size than the header says, or non-finite floats; a refused file is never written over.
The file's name plays no part (``kb.memory.MEMORY_SUFFIX``).

A save writes a temporary file beside the target, fsyncs it, renames it over the
target and fsyncs the folder: a crash at any moment leaves the previous file or the
new one, whole. One writer: ``lock=True`` holds :class:`kb.storage.WriterLock` on
``FILE.lock`` (the same lock the paper's base uses) until :meth:`MemoryFile.close`;
a save without it takes it for the save.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..atomicfile import write_atomic
from ..storage import KnowledgeBaseFileError, WriterLock

FORMAT = "rvm2-memory"
VERSION = 1
MAGIC = b"\x89RVM2MEM"
#: The largest memory here is a few MB; this refuses, before reading it, anything else.
MAX_FILE_BYTES = 64 * 1024 * 1024
_MAX_HEADER_BYTES = 1024 * 1024
_PRELUDE = struct.Struct("<8sII")
_HASH = 32
#: The dtypes a memory may hold: floats, counters, flags.
DTYPES = ("<f8", "<i8", "|u1")


def encode(strategy: str, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bytes:
    """The file's bytes for ``arrays`` (each cast to one of :data:`DTYPES`) and ``meta``."""
    fields, blobs = [], []
    for name, a in arrays.items():
        a = np.asarray(a)
        dt = "<f8" if a.dtype.kind == "f" else "|u1" if a.dtype.kind == "b" else "<i8"
        blobs.append(np.ascontiguousarray(a, dtype=dt).tobytes())
        fields.append([name, dt, list(a.shape)])
    header = json.dumps({"format": FORMAT, "version": VERSION, "strategy": strategy, "meta": dict(meta),
                         "arrays": fields}, separators=(",", ":"), allow_nan=False).encode()
    body = _PRELUDE.pack(MAGIC, VERSION, len(header)) + header + b"".join(blobs)
    return body + hashlib.sha256(body).digest()


def decode(raw: bytes, strategy: str, origin: str, former: tuple[str, ...] = ()) -> tuple[dict, dict[str, np.ndarray]]:
    """(meta, arrays) of a file's bytes, of ``strategy`` or one of its ``former`` names;
    :class:`KnowledgeBaseFileError` for anything wrong."""
    def bad(what: str) -> KnowledgeBaseFileError:
        return KnowledgeBaseFileError(f"{origin} is not a valid {strategy!r} memory file: {what}; the file is left as it is")

    if len(raw) < _PRELUDE.size + _HASH or not raw.startswith(MAGIC):
        raise bad(f"it starts with {raw[:8]!r}, not this format's magic" if len(raw) >= 8 else "it is too short")
    _, version, hlen = _PRELUDE.unpack_from(raw)
    if version != VERSION:
        raise bad(f"format version {version}; this program reads version {VERSION}")
    if hashlib.sha256(raw[:-_HASH]).digest() != raw[-_HASH:]:
        raise bad("its checksum does not match (truncated, or changed after it was written)")
    if hlen > _MAX_HEADER_BYTES or _PRELUDE.size + hlen > len(raw) - _HASH:
        raise bad(f"a header of {hlen} bytes")
    try:
        header = json.loads(raw[_PRELUDE.size:_PRELUDE.size + hlen].decode())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise bad(f"its header is not JSON ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT or header.get("version") != VERSION:
        raise bad("its header names another format")
    if header.get("strategy") != strategy and header.get("strategy") not in former:
        raise bad(f"it holds the memory of strategy {header.get('strategy')!r}")
    meta, fields = header.get("meta"), header.get("arrays")
    if not isinstance(meta, dict) or not isinstance(fields, list):
        raise bad("its header lacks meta or arrays")
    arrays: dict[str, np.ndarray] = {}
    off, end = _PRELUDE.size + hlen, len(raw) - _HASH
    for f in fields:
        if not (isinstance(f, list) and len(f) == 3 and isinstance(f[0], str) and f[1] in DTYPES and isinstance(f[2], list)
                and all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= 1 << 24 for x in f[2])):
            raise bad(f"array entry {f!r}")
        name, dt, shape = f
        n = math.prod(shape) * np.dtype(dt).itemsize
        if off + n > end:
            raise bad(f"array {name!r} runs past the end")
        a = np.frombuffer(raw, dtype=dt, count=math.prod(shape), offset=off).reshape(shape).copy()
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise bad(f"non-finite values in {name!r}")
        if dt == "|u1" and np.any(a > 1):
            raise bad(f"flags other than 0 and 1 in {name!r}")
        arrays[name] = a
        off += n
    if off != end:
        raise bad(f"{end - off} bytes after the last array")
    return meta, arrays


def strategy_of(path: str | Path) -> str | None:
    """The strategy named in the header of the memory file at ``path``, or None when the
    file is not in this format (the paper's base, say). Only the header is read; loading
    the memory checks the rest."""
    try:
        with open(path, "rb") as fh:
            prelude = fh.read(_PRELUDE.size)
            if len(prelude) < _PRELUDE.size or not prelude.startswith(MAGIC):
                return None
            _, _, hlen = _PRELUDE.unpack(prelude)
            if hlen > _MAX_HEADER_BYTES:
                return None
            header = json.loads(fh.read(hlen).decode())
    except OSError as exc:
        raise KnowledgeBaseFileError(f"cannot read memory file {path}: {exc}") from exc
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return None
    name = header.get("strategy") if isinstance(header, dict) else None
    return name if isinstance(name, str) else None


def read(path: str | Path, strategy: str, former: tuple[str, ...] = ()) -> tuple[dict, dict[str, np.ndarray]]:
    """(meta, arrays) of the memory file at ``path`` (of ``strategy`` or a ``former`` name of
    it); :class:`KnowledgeBaseFileError` if it is not one."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > MAX_FILE_BYTES:
                raise KnowledgeBaseFileError(f"{path} holds {size} bytes, over the cap of {MAX_FILE_BYTES} for a memory file: not read")
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise KnowledgeBaseFileError(f"cannot read memory file {path}: {exc}") from exc
    return decode(raw, strategy, str(path), former)


class MemoryFile:
    """A memory's file and, with ``lock``, its one writer's lock (until :meth:`close`).
    ``former``: names the strategy had before, whose files are read as its own (a save
    writes the current name)."""

    def __init__(self, path: str | Path, strategy: str, *, lock: bool = False, former: tuple[str, ...] = ()) -> None:
        self.path = Path(path)
        self.strategy = strategy
        self.former = tuple(former)
        self.lock: WriterLock | None = WriterLock(self.path).acquire() if lock else None
        self._known = False  # the file at ``path`` was read or written here: a memory file


    def load(self) -> tuple[dict, dict[str, np.ndarray]] | None:
        """What the file holds, or None if there is no file yet."""
        if not self.path.exists():
            return None
        got = read(self.path, self.strategy, self.former)
        self._known = True
        return got

    def save(self, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray], path: str | Path | None = None,
             check: Callable[[dict, dict[str, np.ndarray]], None] | None = None) -> None:
        """Write the memory to its file (or to ``path``), replacing only a memory file of
        this strategy (that ``check``, if given, accepts: ``KnowledgeBaseFileError`` if
        not); without the held lock, the save takes it for its duration."""
        target = self.path if path is None else Path(path)
        data = encode(self.strategy, meta, arrays)
        if len(data) > MAX_FILE_BYTES:
            raise ValueError(f"not saved to {target}: {len(data)} bytes exceed the cap of {MAX_FILE_BYTES}")
        held = self.lock is not None and self.lock.held and target == self.path
        lock = None if held else WriterLock(target).acquire()
        try:
            if target.exists() and not (self._known and target == self.path):
                try:
                    got = read(target, self.strategy, self.former)
                    if check is not None:
                        check(*got)
                except KnowledgeBaseFileError as exc:
                    raise KnowledgeBaseFileError(f"{exc}; not overwritten (move it away to save a memory there)") from exc
            write_atomic(target, data)
            self._known = self._known or target == self.path
        finally:
            if lock is not None:
                lock.release()

    def close(self) -> None:
        if self.lock is not None:
            self.lock.release()
            self.lock = None
