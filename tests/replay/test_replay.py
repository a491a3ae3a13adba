"""`rdv replay` re-publishes a recorded session over real Zenoh, filtered and paced."""

import subprocess
import sys
import time

import pytest

from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from interfaces.topics import topic
from replay.mcap_io import SessionWriter

pytestmark = pytest.mark.integration


def _session(path):
    w = SessionWriter(path)
    for i in range(1, 101):
        imu = msgs.ImuSample(valid=True)
        imu.header.seq, imu.header.t_pub_ns = i, i * 16_000_000
        imu.a_C.x = float(i)
        w.write_message(topic("plant/imu").key, imu, log_time_ns=i)
        ev = msgs.Event(code="E", reason=str(i))
        ev.header.seq, ev.header.t_pub_ns = i, i * 16_000_000
        w.write_message(topic("flight/events").key, ev, log_time_ns=i)
    w.close()


def test_replay_republishes_filtered_topics_in_order_faster_than_recorded(tmp_path):
    p = tmp_path / "s.mcap"
    _session(p)
    ep = free_local_endpoint()
    bus = open_bus(BusConfig(listen=[ep]), "flight")
    imu, events = bus.queue("plant/imu"), bus.queue("flight/events")
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "interfaces.cli", "replay", str(p), "--speed", "4",
                          "--topics", "*/plant/*", "--connect", ep], capture_output=True, text=True, timeout=60)
    elapsed = time.monotonic() - t0
    time.sleep(0.3)
    bus.close()
    assert out.returncode == 0, out.stderr
    got = imu.drain()
    assert [m.a_C.x for m in got] == [float(i) for i in range(1, 101)]
    assert [m.header.seq for m in got] == list(range(1, 101))  # recorded sequence numbers kept
    assert len(events) == 0
    assert elapsed >= 99 * 0.016 / 4  # paced by the recorded sim times
