"""One fast pass over the chunks of a complete MCAP session: counts per topic, the latest publish
time, and the raw records of only the channels asked for, in the mcap reader's log-time order.

The mcap library's reader builds a Python record object for every message of every chunk it opens
and merges them through a heap; a session's chunks hold every topic, so reading three topics
cost as much as reading all of them (seconds for a 100 MB case study). Here each chunk is
decompressed once and its records walked with `struct`: only the messages of the channels asked
for are copied out. `scan_session` returns None for a file without a summary or chunk index (a
cut file, or one written unchunked): the caller then falls back to the library's readers.
"""

from __future__ import annotations

import struct
import sys
from array import array
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk

_RECORD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_INDEX = struct.Struct("<HI")  # channel id, byte length of the (log time, offset) pairs
_OPCODE_MESSAGE = 0x05
_OPCODE_MESSAGE_INDEX = 0x07


@dataclass
class ScannedMessage:
    topic: str
    schema_name: str       # "" for a channel without a schema
    log_time_ns: int       # the recorder's receive time (wall clock)
    publish_time_ns: int   # the sender's sim time
    sequence: int
    data: bytes            # bare protobuf


@dataclass
class SessionScan:
    counts: dict[str, int] = field(default_factory=dict)   # messages per topic, every channel
    publish_time_max_ns: int = 0                            # over every message (0 if not asked)
    messages: list[ScannedMessage] = field(default_factory=list)  # the chosen channels, log-time order
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return chunk.data
    raise ValueError(f"chunk compression {chunk.compression!r} not supported")


def scan_session(path: str | Path, topics: Collection[str] = (), schemas: Collection[str] = (),
                 metadata: bool = False, publish_times: bool = True) -> SessionScan | None:  # fmt: skip
    """Counts of every topic; the records of channels whose topic is in `topics` or whose schema name
    is in `schemas`, ordered as `iter_messages(log_time_order=True)` orders them (log time, then
    position in the file); with `publish_times` the latest publish time of any message, which needs
    every record read: without it the chunks' message indexes give the counts and the records'
    offsets. None if the file has no readable summary or no chunk index; an error in a chunk raises."""
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
        except Exception:  # noqa: BLE001 - a cut file fails in several ways
            return None
        if summary is None or not summary.chunk_indexes:
            return None
        out = SessionScan()
        if metadata:
            out.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        topics, schemas = set(topics), set(schemas)
        info: dict[int, tuple[str, str]] = {}
        for cid, ch in summary.channels.items():
            sc = summary.schemas.get(ch.schema_id) if ch.schema_id else None
            info[cid] = (ch.topic, sc.name if sc is not None else "")
        keep = {cid for cid, (t, s) in info.items() if t in topics or s in schemas}
        per_channel: dict[int, int] = {}
        kept: list[tuple[int, int, int, int, bytes]] = []
        t_pub_max = 0
        unpack_record, unpack_message = _RECORD.unpack_from, _MESSAGE.unpack_from
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if not publish_times and ci.message_index_length:
                _from_index(f, ci, keep, per_channel, kept)
                continue
            f.seek(ci.chunk_start_offset + _RECORD.size)
            data = _decompress(Chunk.read(ReadDataStream(f)))
            pos, end = 0, len(data)
            while pos + _RECORD.size <= end:
                op, length = unpack_record(data, pos)
                body = pos + _RECORD.size
                pos = body + length
                if op != _OPCODE_MESSAGE:
                    continue  # a schema or channel record (the summary has them all)
                cid, seq, t_log, t_pub = unpack_message(data, body)
                per_channel[cid] = per_channel.get(cid, 0) + 1
                if t_pub > t_pub_max:
                    t_pub_max = t_pub
                if cid in keep:
                    kept.append((t_log, cid, seq, t_pub, data[body + _MESSAGE.size : pos]))
    kept.sort(key=lambda r: r[0])  # stable: equal log times keep their order in the file
    for cid, n in per_channel.items():
        topic = info[cid][0] if cid in info else ""
        out.counts[topic] = out.counts.get(topic, 0) + n
    out.publish_time_max_ns = t_pub_max
    out.messages = [ScannedMessage(info[cid][0], info[cid][1], t_log, t_pub, seq, pb)
                    for t_log, cid, seq, t_pub, pb in kept]  # fmt: skip
    return out


def _from_index(f, ci, keep: set[int], per_channel: dict[int, int], kept: list) -> None:
    """One chunk through its message index: counts per channel, and the kept channels' records
    (in file order) from the chunk, decompressed only if it holds any."""
    f.seek(ci.chunk_start_offset + ci.chunk_length)
    block = f.read(ci.message_index_length)
    wanted: list[tuple[int, int, int]] = []  # (offset in the chunk, log time, channel id)
    pos = 0
    while pos + _RECORD.size <= len(block):
        op, length = _RECORD.unpack_from(block, pos)
        body = pos + _RECORD.size
        pos = body + length
        if op != _OPCODE_MESSAGE_INDEX:
            continue
        cid, nbytes = _INDEX.unpack_from(block, body)
        per_channel[cid] = per_channel.get(cid, 0) + nbytes // 16
        if cid in keep and nbytes:
            pairs = array("Q")
            pairs.frombytes(block[body + _INDEX.size : body + _INDEX.size + nbytes])
            if sys.byteorder != "little":
                pairs.byteswap()
            wanted.extend(zip(pairs[1::2], pairs[0::2], [cid] * (nbytes // 16), strict=True))
    if not wanted:
        return
    f.seek(ci.chunk_start_offset + _RECORD.size)
    data = _decompress(Chunk.read(ReadDataStream(f)))
    wanted.sort()
    for off, _t_index, cid in wanted:
        _op, length = _RECORD.unpack_from(data, off)
        _cid, seq, t_log, t_pub = _MESSAGE.unpack_from(data, off + _RECORD.size)
        kept.append((t_log, cid, seq, t_pub, data[off + _RECORD.size + _MESSAGE.size : off + _RECORD.size + length]))
