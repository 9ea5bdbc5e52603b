"""MCAP files of bus traffic: writing (with protobuf schemas and Foxglove companions) and reading.

Every message is stored with the payload bytes exactly as they crossed the bus, on a channel whose
topic is the Zenoh key (without any test key prefix) and whose metadata keeps the Zenoh encoding
(``zenoh.encoding``: ``application/protobuf;resight.v1.RgbdFrame``). Protobuf payloads get a
``protobuf`` schema (a FileDescriptorSet, as Foxglove and ``mcap-protobuf-support`` expect).
Companion channels in Foxglove schemas carry the metadata ``resight.derived = "true"``; replay skips
them. No I/O beyond the file itself; no Zenoh here.
"""

from __future__ import annotations

import importlib
import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from google.protobuf.message import DecodeError as PbDecodeError
from google.protobuf.message import Message
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from resight import foxglove
from resight.bus import codec

log = logging.getLogger(__name__)

META_ENCODING = "zenoh.encoding"
META_DERIVED = "resight.derived"
META_SOURCE = "resight.source"
PROFILE = "resight"

COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


@dataclass(frozen=True)
class Recorded:
    topic: str
    encoding: str  # the Zenoh encoding text
    data: bytes
    log_time_ns: int
    derived: bool = False


def protobuf_class(schema: str) -> type[Message] | None:
    """The generated class of a resight or Foxglove message name, or None when unknown."""
    try:
        return codec.message_class(schema)
    except codec.DecodeError:
        pass
    if schema.startswith("foxglove."):
        name = schema.split(".", 1)[1]
        try:
            module = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
        except ImportError:
            return None
        cls = getattr(module, name, None)
        return cls if isinstance(cls, type) and issubclass(cls, Message) else None
    return None


class McapRecording:
    """Writes bus samples into an MCAP file. Not thread-safe: one writer thread calls :meth:`write`."""

    def __init__(
        self,
        output: str | Path | IO[Any],
        *,
        compression: str = "lz4",
        foxglove_companions: bool = True,
        chunk_size: int = 4 * 1024 * 1024,
    ) -> None:
        if compression not in COMPRESSION:
            raise ValueError(f"compression: expected one of {', '.join(COMPRESSION)}, got {compression!r}")
        self._file: IO[Any] | None = None
        if isinstance(output, (str, Path)):
            self._file = open(output, "wb")  # noqa: SIM115 - closed in finish()
            sink: IO[Any] = self._file
        else:
            sink = output
        self._writer = Writer(sink, chunk_size=chunk_size, compression=COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library="resight-recorder")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: Counter[int] = Counter()
        self.foxglove_companions = foxglove_companions
        self.messages = 0
        self.derived = 0
        self.bytes = 0
        self.topics: Counter[str] = Counter()
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self._companion_errors: set[str] = set()
        self._finished = False

    def _schema_id(self, schema: str) -> int:
        sid = self._schemas.get(schema)
        if sid is None:
            cls = protobuf_class(schema)
            if cls is None:
                sid = 0  # unknown schema: the payload is stored, but without a schema record
            else:
                fds = build_file_descriptor_set(cls)
                sid = self._writer.register_schema(name=schema, encoding="protobuf", data=fds.SerializeToString())
            self._schemas[schema] = sid
        return sid

    def _channel(self, topic: str, encoding: str, *, derived_from: str | None = None) -> int:
        ch = self._channels.get((topic, encoding))
        if ch is None:
            schema = codec.schema_of(encoding)
            metadata = {META_ENCODING: encoding}
            if derived_from is not None:
                metadata[META_DERIVED] = "true"
                metadata[META_SOURCE] = derived_from
            if schema is not None:
                ch = self._writer.register_channel(topic, "protobuf", self._schema_id(schema), metadata)
            else:
                ch = self._writer.register_channel(topic, encoding or "application/octet-stream", 0, metadata)
            self._channels[(topic, encoding)] = ch
        return ch

    def _add(self, channel: int, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        self._seq[channel] += 1
        self._writer.add_message(channel, log_time_ns, data, publish_time_ns, self._seq[channel])

    def write(self, topic: str, data: bytes, encoding: str, log_time_ns: int, publish_time_ns: int = 0) -> None:
        """Store one sample as it crossed the bus, then its Foxglove companions (if any)."""
        if self._finished:
            raise RuntimeError("recording already finished")
        self._add(self._channel(topic, encoding), data, log_time_ns, publish_time_ns or log_time_ns)
        self.messages += 1
        self.bytes += len(data)
        self.topics[topic] += 1
        self.first_ns = log_time_ns if self.first_ns is None else min(self.first_ns, log_time_ns)
        self.last_ns = log_time_ns if self.last_ns is None else max(self.last_ns, log_time_ns)
        if not self.foxglove_companions:
            return
        schema = codec.schema_of(encoding)
        if schema is None or schema not in foxglove.CONVERTERS:
            return
        try:
            extra = foxglove.companions(schema, data)
        except PbDecodeError as exc:
            if topic not in self._companion_errors:  # stored as is; only the companion is skipped
                self._companion_errors.add(topic)
                log.warning("no Foxglove companion for %s: malformed %s payload (%s)", topic, schema, exc)
            return
        for suffix, msg in extra:
            ctopic = foxglove.derived_topic(topic, suffix)
            cenc = codec.encoding_text(msg)
            self._add(
                self._channel(ctopic, cenc, derived_from=topic),
                msg.SerializeToString(),
                log_time_ns,
                publish_time_ns or log_time_ns,
            )
            self.derived += 1

    def summary(self) -> dict[str, Any]:
        span = (self.last_ns - self.first_ns) / 1e9 if self.first_ns is not None and self.last_ns is not None else 0.0
        return {
            "messages": self.messages,
            "derived_messages": self.derived,
            "bytes": self.bytes,
            "topics": dict(sorted(self.topics.items())),
            "duration_s": round(span, 6),
        }

    def finish(self) -> None:
        """Write the summary, index and footer; the file is complete and seekable afterwards."""
        if self._finished:
            return
        self._finished = True
        self._writer.finish()  # type: ignore[no-untyped-call]
        if self._file is not None:
            self._file.close()

    def __enter__(self) -> McapRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()


def read_recording(path: str | Path, *, include_derived: bool = False) -> Iterator[Recorded]:
    """Messages of a recording in log-time order (derived Foxglove channels skipped by default)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            derived = channel.metadata.get(META_DERIVED) == "true"
            if derived and not include_derived:
                continue
            encoding = channel.metadata.get(META_ENCODING) or _encoding_without_metadata(channel, _schema)
            yield Recorded(channel.topic, encoding, bytes(message.data), message.log_time, derived)


def _encoding_without_metadata(channel: Any, schema: Any) -> str:
    """For MCAP files written by other tools: protobuf channels map to the resight tag."""
    if channel.message_encoding == "protobuf" and schema is not None:
        return f"{codec.PROTOBUF};{schema.name}"
    return str(channel.message_encoding)


def describe(path: str | Path) -> dict[str, Any]:
    """Counts per topic and the time span of a finished recording, from its summary section."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise ValueError(f"{path}: no summary section (the recording was not finished)")
        stats = summary.statistics
        topics: Counter[str] = Counter()
        derived = 0
        for cid, count in stats.channel_message_counts.items():
            ch = summary.channels[cid]
            if ch.metadata.get(META_DERIVED) == "true":
                derived += count
            else:
                topics[ch.topic] += count
        return {
            "messages": sum(topics.values()),
            "derived_messages": derived,
            "topics": dict(sorted(topics.items())),
            "duration_s": round((stats.message_end_time - stats.message_start_time) / 1e9, 6)
            if stats.message_count
            else 0.0,
        }
