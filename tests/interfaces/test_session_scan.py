"""`scan_session`: the same counts and the same records, in the same order, as the mcap library's reader."""

from __future__ import annotations

from collections import Counter

import pytest
from mcap.reader import make_reader

from interfaces import msgs
from interfaces.session_scan import scan_session
from interfaces.topics import topic
from replay.mcap_io import SessionWriter

IMU, EVENTS, STATUS = topic("plant/imu").key, topic("flight/events").key, topic("flight/status").key


def _write(path, compression: str) -> None:
    """Three topics over several chunks; log times out of order and repeated, also across chunks."""
    w = SessionWriter(path, {"seed": "1"}, chunk_size=2048, compression=compression)
    n = 0
    for c in range(6):
        for i in range(40):
            n += 1
            t_log = 1000 * c + (i * 7) % 13  # not monotonic; equal values within and between chunks
            imu = msgs.ImuSample(valid=True)
            imu.header.seq, imu.header.t_pub_ns = n, 5_000 * n
            imu.a_C.x = float(n)
            w.write_message(IMU, imu, log_time_ns=t_log)
            if i % 5 == 0:
                ev = msgs.Event(code="E", reason=f"{c}/{i}")
                ev.header.seq, ev.header.t_pub_ns = n, 5_000 * n + 1
                w.write_message(EVENTS, ev, log_time_ns=t_log)
            if i % 9 == 0:
                st = msgs.MissionStatus(state=msgs.MISSION_OBSERVE, reason=f"{c}/{i}")
                st.header.t_pub_ns = 10**12 if (c, i) == (2, 9) else 5_000 * n  # the latest is not the last
                w.write_message(STATUS, st, log_time_ns=t_log)
        if c % 2:
            w.flush()
    w.close()


def _library(path, keep):
    counts, t_pub_max, kept = Counter(), 0, []
    with open(path, "rb") as f:
        for schema, channel, m in make_reader(f).iter_messages(log_time_order=True):
            counts[channel.topic] += 1
            t_pub_max = max(t_pub_max, m.publish_time)
            if keep(channel.topic, schema.name):
                kept.append((channel.topic, schema.name, m.log_time, m.publish_time, m.sequence, m.data))
    return dict(counts), t_pub_max, kept


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("publish_times", [True, False])  # every record walked / the message indexes
def test_scan_matches_the_library_reader_in_counts_publish_time_and_order(tmp_path, compression, publish_times):
    p = tmp_path / "s.mcap"
    _write(p, compression)
    with open(p, "rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) > 4
    scan = scan_session(p, topics=[EVENTS], schemas=["rdv.v1.MissionStatus"], metadata=True,
                        publish_times=publish_times)  # fmt: skip
    counts, t_pub_max, kept = _library(p, lambda t, s: t == EVENTS or s == "rdv.v1.MissionStatus")
    assert scan.counts == counts and sum(counts.values()) > 240
    assert scan.publish_time_max_ns == (t_pub_max if publish_times else 0) and t_pub_max == 10**12
    got = [(m.topic, m.schema_name, m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in scan.messages]
    assert got == kept
    with open(p, "rb") as f:  # the file order is not the log-time order: the scan sorted
        in_file = [m.log_time for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)
                   if ch.topic in (EVENTS, STATUS)]  # fmt: skip
    assert in_file != [m[2] for m in got] and sorted(in_file) == [m[2] for m in got]
    assert scan.metadata["rdv.session"]["seed"] == "1"


def test_nothing_asked_for_still_counts_every_topic(tmp_path):
    p = tmp_path / "s.mcap"
    _write(p, "zstd")
    scan = scan_session(p)
    assert scan.messages == [] and scan.counts == _library(p, lambda t, s: False)[0]


def test_a_cut_file_has_no_summary_and_gives_none(tmp_path):
    p = tmp_path / "s.mcap"
    _write(p, "zstd")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    assert scan_session(cut) is None
    with pytest.raises(FileNotFoundError):
        scan_session(tmp_path / "absent.mcap")
