"""Writing :class:`~.messages.Message` values to an MCAP file, and reading one back.

ROS 2 types are written CDR-encoded under the ``ros2`` profile (what ROS 2 bags,
Foxglove and Rerun read); the JSON channels as JSON with a JSON schema. Needs the
``export`` extra (``mcap``, ``mcap-ros2-support``).
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kb.atomicfile import atomic_path

from . import schemas
from .messages import Message

log = logging.getLogger(__name__)

EXTRA_HINT = "pip install -e '.[export]'"
#: Chunk size of the file (the mcap library's default, 1 MiB): a reader decompresses one chunk at a time.
CHUNK_BYTES = 1024 * 1024


class ExportDependencyError(ImportError, RuntimeError):
    """The ``export`` extra is not installed (a ``RuntimeError`` too: the command line
    shows it as one line)."""


def require_mcap() -> Any:
    """The ``mcap`` writer module; :class:`ExportDependencyError` naming the extra if missing."""
    try:
        import mcap.writer
        import mcap_ros2  # noqa: F401
    except ImportError as exc:
        raise ExportDependencyError(f"writing MCAP needs the export extra ({EXTRA_HINT}): {exc}") from exc
    return mcap.writer


@dataclass
class WriteStats:
    """What :func:`write_mcap` wrote: messages per topic, and the file's size."""

    path: Path
    topics: Counter = field(default_factory=Counter)
    bytes: int = 0

    @property
    def messages(self) -> int:
        return sum(self.topics.values())


def _encoder(schema: str) -> Callable[[Any], bytes]:
    # mcap-ros2-support's own writer builds its encoders with this function; its public
    # Writer cannot also write JSON channels into the same file.
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(schema, schemas.ROS2[schema])[schema]


class McapSink:
    """One MCAP file being written: schemas and channels registered at first use."""

    def __init__(self, fh: Any, *, metadata: dict[str, dict[str, str]] | None = None) -> None:
        mw = require_mcap()
        self._w = mw.Writer(fh, chunk_size=CHUNK_BYTES, compression=mw.CompressionType.ZSTD)
        self._w.start(profile="ros2", library="rvm2 tools.export")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._encoders: dict[str, Callable[[Any], bytes]] = {}
        self._sequence: Counter = Counter()
        self.topics: Counter = Counter()
        for name, data in (metadata or {}).items():
            self._w.add_metadata(name, data)

    def _channel(self, msg: Message) -> int:
        got = self._channels.get(msg.topic)
        if got is not None:
            if got[1] != msg.schema:
                raise ValueError(f"topic {msg.topic} carries {got[1]}, not {msg.schema}")
            return got[0]
        if msg.schema not in self._schemas:
            if msg.schema in schemas.ROS2:
                sid = self._w.register_schema(msg.schema, "ros2msg", schemas.ROS2[msg.schema].encode())
            elif msg.schema in schemas.JSON:
                sid = self._w.register_schema(msg.schema, "jsonschema", json.dumps(schemas.json_schema(msg.schema)).encode())
            else:
                raise ValueError(f"unknown message type {msg.schema!r}")
            self._schemas[msg.schema] = sid
        encoding = "cdr" if msg.schema in schemas.ROS2 else "json"
        cid = self._w.register_channel(msg.topic, encoding, self._schemas[msg.schema])
        self._channels[msg.topic] = (cid, msg.schema)
        return cid

    def write(self, msg: Message) -> None:
        cid = self._channel(msg)
        if msg.raw is not None:
            data = msg.raw
        elif msg.schema in schemas.ROS2:
            enc = self._encoders.get(msg.schema)
            if enc is None:
                enc = self._encoders[msg.schema] = _encoder(msg.schema)
            data = enc(msg.data)
        else:
            data = json.dumps(_clean(msg.data), separators=(",", ":"), allow_nan=False, default=_json_default).encode()
        ns = max(0, int(round(msg.t * 1e9)))
        self._w.add_message(channel_id=cid, log_time=ns, publish_time=ns, data=data, sequence=self._sequence[msg.topic])
        self._sequence[msg.topic] += 1
        self.topics[msg.topic] += 1

    def finish(self) -> None:
        self._w.finish()


def _clean(value: Any) -> Any:
    """JSON as every reader takes it: a float that is not finite becomes null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON")


def write_mcap(path: str | Path, messages: Iterable[Message], *, metadata: dict[str, dict[str, str]] | None = None
               ) -> WriteStats:
    """Write ``messages`` (in the order given: :func:`~.messages.sorted_messages`) to the
    MCAP file ``path``, atomically: a failure leaves no half file and an older file whole."""
    target = Path(path)
    require_mcap()
    stats = WriteStats(target)
    with atomic_path(target) as tmp, open(tmp, "wb") as fh:
        sink = McapSink(fh, metadata=metadata)
        for msg in messages:
            sink.write(msg)
        sink.finish()
        stats.topics = sink.topics
    stats.bytes = target.stat().st_size
    log.info("wrote %s: %d messages on %d topics, %.2f MB", target, stats.messages, len(stats.topics), stats.bytes / 1e6)
    return stats


@dataclass(frozen=True)
class ReadMessage:
    """One message read back: topic, type, time (s), the decoded content (a ROS 2
    message object, or the JSON object as a dict) and the bytes as stored."""

    topic: str
    schema: str
    t: float
    value: Any
    raw: bytes


def read_mcap(path: str | Path, *, topics: Iterable[str] | None = None, decode: bool = True) -> Iterator[ReadMessage]:
    """The messages of an MCAP file in time order (optionally of ``topics`` only)."""
    require_mcap()
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(topics=list(topics) if topics is not None else None,
                                                            log_time_order=True):
            value: Any = None
            if decode:
                if channel.message_encoding == "json":
                    value = json.loads(message.data)
                else:
                    dec = decoders.get(schema.id)
                    if dec is None:
                        dec = decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                    value = dec(message.data)
            yield ReadMessage(channel.topic, schema.name if schema else "", message.log_time / 1e9, value, message.data)


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of an MCAP file by name."""
    require_mcap()
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
