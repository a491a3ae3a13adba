"""Session files: readable by the mcap library with a schema per channel; salvage of cut files."""

import random

import pytest
from mcap.reader import make_reader

from interfaces import msgs
from interfaces.topics import topic
from replay.mcap_io import SessionWriter, header_of, read_metadata, read_session, salvage

PER_CHUNK = 50


def _write(path, chunks=8):
    w = SessionWriter(path, {"seed": "3", "config": "{}"}, compression="zstd")
    n = 0
    for c in range(chunks):
        for i in range(PER_CHUNK):
            n += 1
            imu = msgs.ImuSample(valid=True)
            imu.header.seq = n
            imu.header.t_pub_ns = 16_000_000 * n
            imu.a_C.x = float(n)
            w.write_message(topic("plant/imu").key, imu, log_time_ns=n)
            if i % 10 == 0:
                ev = msgs.Event(code="TEST", reason=f"{c}/{i}")
                ev.header.seq = n
                w.write_message(topic("flight/events").key, ev, log_time_ns=n)
        w.flush()
    w.close()
    return n


def test_session_opens_with_the_mcap_reader_and_every_channel_has_its_schema(tmp_path):
    p = tmp_path / "s.mcap"
    _write(p)
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    assert {c.topic for c in summary.channels.values()} == {"rdv/@v1/plant/imu", "rdv/@v1/flight/events"}
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "protobuf" and ch.message_encoding == "protobuf"
        assert schema.name in ("rdv.v1.ImuSample", "rdv.v1.Event") and len(schema.data) > 0
    recs = list(read_session(p, topics=["rdv/@v1/plant/imu"]))
    assert len(recs) == 8 * PER_CHUNK
    assert recs[-1].decode().a_C.x == float(8 * PER_CHUNK)
    assert recs[10].publish_time_ns == 16_000_000 * recs[10].decode().header.seq
    meta = read_metadata(p)["rdv.session"]
    assert meta["seed"] == "3" and meta["schema_digest"] == msgs.SCHEMA_DIGEST


def test_payload_of_a_recorded_message_is_the_bus_payload(tmp_path):
    p = tmp_path / "s.mcap"
    _write(p, chunks=1)
    rec = next(read_session(p))
    assert msgs.decode(rec.payload()) == rec.decode()


def test_header_is_read_without_decoding_the_body():
    m = msgs.HazCamFrame(width=224, height=171, xyz_H=b"\x00" * 1000)
    m.header.seq, m.header.t_pub_ns = 9, 123
    h = header_of(m.SerializeToString())
    assert (h.seq, h.t_pub_ns) == (9, 123)


@pytest.mark.parametrize("seed", range(12))
def test_file_cut_at_a_random_byte_is_salvaged_up_to_its_last_complete_chunk(tmp_path, seed):
    p = tmp_path / "s.mcap"
    _write(p)
    data = p.read_bytes()
    with open(p, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
        chunk_ends = sorted(ci.chunk_start_offset + ci.chunk_length for ci in chunks)
    cut = random.Random(seed).randrange(len(data))
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(data[:cut])
    res = salvage(cut_path)
    complete_chunks = sum(1 for end in chunk_ends if end <= cut)
    assert res.chunks == complete_chunks
    imu = [m for m in res.messages if m.schema_name == "rdv.v1.ImuSample"]
    assert len(imu) == PER_CHUNK * complete_chunks
    assert [m.decode().a_C.x for m in imu] == [float(x) for x in range(1, len(imu) + 1)]


def test_complete_file_salvages_everything(tmp_path):
    p = tmp_path / "s.mcap"
    n = _write(p)
    res = salvage(p)
    assert res.complete and res.error == ""
    assert sum(m.schema_name == "rdv.v1.ImuSample" for m in res.messages) == n


def test_recorder_rejects_bad_envelopes(tmp_path):
    w = SessionWriter(tmp_path / "s.mcap")
    assert not w.write_payload("rdv/@v1/plant/imu", b"junk", 1)
    assert w.rejected == 1 and w.messages == 0
    w.close()


def test_one_pack_writer_output_is_byte_identical_to_the_library_writer(tmp_path):
    import io

    from mcap.writer import Writer

    from replay.mcap_io import _OnePackWriter

    def write(cls):
        buf = io.BytesIO()
        w = cls(buf, chunk_size=4096)
        w.start(profile="rdv", library="test")
        sid = w.register_schema("s", "protobuf", b"x")
        cids = [w.register_channel(f"t{i}", "protobuf", sid) for i in range(3)]
        for i in range(2000):
            if i == 700:  # a schema and a channel first seen in the middle of a chunk
                cids.append(w.register_channel("late", "protobuf", w.register_schema("s2", "protobuf", b"y")))
            if i == 1000:
                w.add_metadata("m", {"k": "v"})
            if i % 450 == 449:
                w.flush()  # the recorder closes a chunk every flush period
            w.add_message(cids[i % len(cids)], log_time=10_000 - i if i % 7 == 0 else i,
                          data=bytes([i % 256]) * (i % 50), publish_time=2 * i, sequence=i)
        w.finish()
        return buf.getvalue()

    assert write(_OnePackWriter) == write(Writer)
