"""MCAP session files: a crash-tolerant writer, a reader of whole files and a salvage reader of cut ones.

Each channel is a Zenoh key expression (`rdv/@v1/plant/imu`) with the protobuf schema of its
message type, so Foxglove and the `mcap` tools open sessions without this code. Messages are
stored as bare protobuf bytes (the bus envelope stripped); `log_time` is the recorder's receive
time (wall clock, ns since the Unix epoch) and `publish_time` the sender's sim time `t_pub_ns`.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.reader import make_reader
from mcap.records import Channel, Chunk, MessageIndex, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from interfaces import msgs
from interfaces.topics import topic_for_key

PROFILE = "rdv"
METADATA_NAME = "rdv.session"


def header_of(pb: bytes) -> msgs.Header:
    """The Header (field 1) of a serialized bus message, parsed without the rest of the message."""
    h = msgs.Header()
    if len(pb) < 2 or pb[0] != 0x0A:  # field 1, wire type 2
        return h
    length, shift, i = 0, 0, 1
    while i < len(pb):
        b = pb[i]
        length |= (b & 0x7F) << shift
        i += 1
        if not b & 0x80:
            break
        shift += 7
    try:
        h.ParseFromString(pb[i : i + length])
    except Exception:
        pass
    return h


_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time
_OPCODE_MESSAGE = 0x05


class _OnePackWriter(Writer):
    """The mcap library's Writer, with each Message record packed in one call.

    The library writes the six fields of a Message record separately; at tens of thousands of
    messages per second that is most of the recorder's time. The bookkeeping below mirrors
    `Writer.add_message` and `ChunkBuilder.add_message` of mcap 1.x (pinned < 2); a test checks
    the output is byte-identical to the library's.
    """

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0):
        chunk = self._Writer__chunk_builder
        if chunk is None:
            return super().add_message(channel_id, log_time, data, publish_time, sequence)
        stats = self._Writer__statistics
        if stats.message_count == 0:
            stats.message_start_time = log_time
        else:
            stats.message_start_time = min(log_time, stats.message_start_time)
        stats.message_end_time = max(log_time, stats.message_end_time)
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        if chunk.num_messages == 0:
            chunk.message_start_time = log_time
        else:
            chunk.message_start_time = min(chunk.message_start_time, log_time)
        chunk.message_end_time = max(chunk.message_end_time, log_time)
        index = chunk.message_indices.get(channel_id)
        if not index:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        out = chunk.record_writer
        index.records.append((log_time, out.count))
        chunk.num_messages += 1
        out.write(_MESSAGE_RECORD.pack(_OPCODE_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time))
        out.write(data)
        self._Writer__maybe_finalize_chunk()


class SessionWriter:
    """Writes bus payloads to MCAP; `flush()` closes the open chunk so a crash loses only it."""

    def __init__(self, out: str | Path | IO[bytes], metadata: dict[str, str] | None = None,
                 chunk_size: int = 1 << 20, compression: str = "zstd"):
        self._own = not hasattr(out, "write")
        self._stream = open(out, "wb") if self._own else out
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._w = _OnePackWriter(self._stream, chunk_size=chunk_size, compression=comp)
        self._w.start(profile=PROFILE, library=f"rendezvous-pipeline {msgs.SCHEMA_DIGEST}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0
        self.rejected = 0
        meta = {"schema_digest": msgs.SCHEMA_DIGEST}
        meta.update(metadata or {})
        self._w.add_metadata(METADATA_NAME, {k: str(v) for k, v in meta.items()})

    def _channel(self, key: str, spec: msgs.MessageSpec) -> int:
        cid = self._channels.get(key)
        if cid is None:
            sid = self._schemas.get(spec.name)
            if sid is None:
                sid = self._w.register_schema(spec.name, "protobuf", msgs.file_descriptor_set(spec.cls))
                self._schemas[spec.name] = sid
            cid = self._w.register_channel(key, "protobuf", sid, {"major": str(spec.major), "minor": str(spec.minor)})
            self._channels[key] = cid
        return cid

    def write_payload(self, key: str, payload: bytes, log_time_ns: int) -> bool:
        """Record one enveloped bus payload; False (and counted) if its envelope is refused."""
        try:
            spec, _maj, _min = msgs.peek(payload)
        except msgs.DecodeError:
            self.rejected += 1
            return False
        pb = payload[msgs.ENVELOPE_SIZE :]
        h = header_of(pb)
        self._w.add_message(self._channel(key, spec), log_time=int(log_time_ns), data=pb,
                            publish_time=max(0, h.t_pub_ns), sequence=h.seq & 0xFFFFFFFF)
        self.messages += 1
        return True

    def write_message(self, key: str, msg, log_time_ns: int) -> None:
        self.write_payload(key, msgs.encode(msg), log_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, {k: str(v) for k, v in data.items()})

    def flush(self) -> None:
        self._w.flush()

    def close(self) -> None:
        self._w.finish()
        if self._own:
            self._stream.close()


@dataclass
class RecordedMessage:
    topic: str              # key expression
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes             # bare protobuf

    def decode(self):
        spec = msgs.SPECS.get(self.schema_name)
        if spec is None:
            raise msgs.DecodeError(f"unknown schema {self.schema_name}")
        m = spec.cls()
        try:
            m.ParseFromString(self.data)
        except Exception as exc:
            raise msgs.DecodeError(f"{self.schema_name}: {exc}") from None
        return m

    def payload(self) -> bytes:
        """The bus payload (envelope + protobuf) for re-publishing."""
        spec = msgs.SPECS.get(self.schema_name)
        if spec is None:
            raise msgs.DecodeError(f"unknown schema {self.schema_name}")
        return msgs.envelope(spec) + self.data


def read_session(path: str | Path, topics: list[str] | None = None) -> Iterator[RecordedMessage]:
    """All messages of a complete MCAP file in log-time order (optionally only some topics)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            yield RecordedMessage(channel.topic, schema.name if schema else "", message.log_time,
                                  message.publish_time, message.sequence, message.data)


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return {m.name: dict(m.metadata) for m in reader.iter_metadata()}


@dataclass
class SalvageResult:
    messages: list[RecordedMessage] = field(default_factory=list)
    chunks: int = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False        # the file had its footer
    error: str = ""               # why reading stopped early


def salvage(path: str | Path) -> SalvageResult:
    """Read a possibly truncated MCAP file up to its last complete chunk."""
    res = SalvageResult()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Chunk):
                    batch = []
                    for inner in breakup_chunk(record, validate_crc=True):
                        if isinstance(inner, Schema):
                            schemas[inner.id] = inner
                        elif isinstance(inner, Channel):
                            channels[inner.id] = inner
                        elif isinstance(inner, McapMessage):
                            batch.append(inner)
                    res.chunks += 1
                    res.messages.extend(_to_recorded(m, channels, schemas) for m in batch)
                elif isinstance(record, McapMessage):
                    res.messages.append(_to_recorded(record, channels, schemas))
                elif isinstance(record, Metadata):
                    res.metadata[record.name] = dict(record.metadata)
                elif type(record).__name__ == "Footer":
                    res.complete = True
        except Exception as exc:  # truncation shows up as any of several errors
            res.error = f"{type(exc).__name__}: {exc}"
    return res


def _to_recorded(m: McapMessage, channels: dict, schemas: dict) -> RecordedMessage:
    ch = channels.get(m.channel_id)
    sc = schemas.get(ch.schema_id) if ch else None
    return RecordedMessage(ch.topic if ch else "", sc.name if sc else "", m.log_time, m.publish_time,
                           m.sequence, m.data)


def session_metadata_from_config(scenario_raw: dict, seed: int, software_version: str) -> dict[str, str]:
    return {"config": json.dumps(scenario_raw, sort_keys=True), "seed": str(seed),
            "software_version": software_version, "schema_digest": msgs.SCHEMA_DIGEST}


def known_topic(key: str) -> bool:
    return topic_for_key(key) is not None
