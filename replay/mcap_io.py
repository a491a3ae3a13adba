"""MCAP session files: a crash-tolerant writer, a reader of whole files and a salvage reader of cut ones.

Each channel is a Zenoh key expression (`rdv/@v1/plant/imu`) with the protobuf schema of its
message type, so Foxglove and the `mcap` tools open sessions without this code. Messages are
stored as bare protobuf bytes (the bus envelope stripped); `log_time` is the recorder's receive
time (wall clock, ns since the Unix epoch) and `publish_time` the sender's sim time `t_pub_ns`.
"""

from __future__ import annotations

import json
import struct
import sys
from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.opcode import Opcode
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


class _FlatIndex(MessageIndex):
    """A chunk's MessageIndex kept as one flat [log_time, offset, ...] list, written in one call."""

    def __init__(self, channel_id: int):
        super().__init__(channel_id=channel_id, records=[])
        self.flat: list[int] = []

    def write(self, stream) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.flat) * 8)
        packed = array("Q", self.flat)
        if sys.byteorder != "little":
            packed.byteswap()
        stream.write(packed.tobytes())
        stream.finish_record()


class _OnePackWriter(Writer):
    """The mcap library's Writer, with the Message records of a chunk gathered in Python lists.

    The library writes the six fields of a Message record separately, updates its statistics and
    writes each chunk's message index entry by entry; at tens of thousands of messages per second
    that was most of the recorder's time. Here each record is packed in one call and appended to
    a list; the list is handed to the library's chunk builder (records joined, index entries and
    statistics added) before anything else touches the chunk: a schema or channel registered, the
    chunk full, a flush or the finish. This mirrors `Writer` and `ChunkBuilder` of mcap 1.x
    (pinned < 2); a test checks the output is byte-identical to the library's.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._pending: list[bytes] = []
        self._pending_len = 0
        self._pending_base = 0            # chunk offset of the first pending record
        self._pending_index: dict[int, list[int]] = {}
        self._pending_t_min = 0
        self._pending_t_max = 0

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0):
        pending = self._pending
        if not pending:
            chunk = self._Writer__chunk_builder
            if chunk is None:
                return super().add_message(channel_id, log_time, data, publish_time, sequence)
            self._pending_base = chunk.count
            self._pending_t_min = self._pending_t_max = log_time
        elif log_time < self._pending_t_min:
            self._pending_t_min = log_time
        elif log_time > self._pending_t_max:
            self._pending_t_max = log_time
        index = self._pending_index.get(channel_id)
        if index is None:
            index = self._pending_index[channel_id] = []
        index.append(log_time)
        index.append(self._pending_base + self._pending_len)
        record = _MESSAGE_RECORD.pack(_OPCODE_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        pending.append(record)
        pending.append(data)
        self._pending_len += 31 + len(data)
        if self._pending_base + self._pending_len > self._Writer__chunk_size:
            self._hand_over()
            self._Writer__maybe_finalize_chunk()

    def _hand_over(self) -> None:
        """Move the pending records into the library's chunk builder and statistics."""
        if not self._pending:
            return
        chunk, stats = self._Writer__chunk_builder, self._Writer__statistics
        t_min, t_max = self._pending_t_min, self._pending_t_max
        n = 0
        for channel_id, flat in self._pending_index.items():
            index = chunk.message_indices.get(channel_id)
            if index is None:
                index = chunk.message_indices[channel_id] = _FlatIndex(channel_id)
            index.flat.extend(flat)
            stats.channel_message_counts[channel_id] += len(flat) // 2
            n += len(flat) // 2
        chunk.record_writer.write(b"".join(self._pending))
        chunk.message_start_time = t_min if chunk.num_messages == 0 else min(chunk.message_start_time, t_min)
        chunk.message_end_time = max(chunk.message_end_time, t_max)
        chunk.num_messages += n
        stats.message_start_time = t_min if stats.message_count == 0 else min(stats.message_start_time, t_min)
        stats.message_end_time = max(stats.message_end_time, t_max)
        stats.message_count += n
        self._pending.clear()
        self._pending_index.clear()
        self._pending_len = 0

    def register_schema(self, *args, **kwargs) -> int:
        self._hand_over()
        return super().register_schema(*args, **kwargs)

    def register_channel(self, *args, **kwargs) -> int:
        self._hand_over()
        return super().register_channel(*args, **kwargs)

    def _Writer__finalize_chunk(self) -> None:  # the library's private hook (flush, finish, chunk full)
        self._hand_over()
        Writer._Writer__finalize_chunk(self)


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
        self._by_key: dict[str, tuple[bytes, int]] = {}  # key -> (envelope last seen on it, channel id)
        self._header = msgs.Header()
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
        known = self._by_key.get(key)
        if known is not None and payload.startswith(known[0]):
            cid = known[1]
        else:  # a new key, or an envelope that differs from the last one seen on it
            try:
                spec, _maj, _min = msgs.peek(payload)
            except msgs.DecodeError:
                self.rejected += 1
                return False
            cid = self._channel(key, spec)
            self._by_key[key] = (bytes(payload[: msgs.ENVELOPE_SIZE]), cid)
        pb = payload[msgs.ENVELOPE_SIZE :]
        seq, t_pub_ns = self._header_fields(pb)
        self._w.add_message(cid, log_time=int(log_time_ns), data=pb, publish_time=t_pub_ns, sequence=seq)
        self.messages += 1
        return True

    def _header_fields(self, pb: bytes) -> tuple[int, int]:
        """(seq mod 2^32, t_pub_ns >= 0) of a message's Header, parsed into one reused Header."""
        h = self._header
        if len(pb) > 2 and pb[0] == 0x0A and pb[1] < 0x80:  # field 1 of a one-byte length: every real header
            try:
                h.ParseFromString(memoryview(pb)[2 : 2 + pb[1]])
            except Exception:
                h.Clear()
        else:
            h = header_of(pb)
        return h.seq & 0xFFFFFFFF, max(0, h.t_pub_ns)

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
