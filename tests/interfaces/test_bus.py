"""Two real OS processes over loopback Zenoh: delivery, sequence accounting, rejection of bad payloads."""

import subprocess
import sys
import textwrap
import time

import pytest
import zenoh

from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from interfaces.topics import key_of

pytestmark = pytest.mark.integration

PUBLISHER = textwrap.dedent(
    """
    import sys, time
    import zenoh
    from interfaces import msgs
    from interfaces.bus import BusConfig, open_bus
    from interfaces.topics import key_of
    bus = open_bus(BusConfig(listen=[sys.argv[1]]), "plant")
    assert bus.wait_for_peer("flight", 10.0)
    time.sleep(0.3)
    pub = bus.publisher("plant/imu")
    raw = bus.session.declare_publisher(key_of("plant/imu"))
    for i in range(1, 101):
        m = msgs.ImuSample(valid=True)
        m.a_C.x = float(i)
        m.header.t_sample_ns = i
        if i == 50:
            pub._seq += 3                      # three messages lost on the way
        pub.put(m, t_pub_ns=i)
        if i == 10:
            raw.put(b"not a message")          # garbage on a valid key
        if i == 20:
            raw.put(msgs.envelope(msgs.spec_of(msgs.TickAck)) + b"")   # wrong type on the key
    time.sleep(0.5)
    bus.close()
    """
)


def test_two_processes_exchange_messages_over_loopback():
    ep = free_local_endpoint()
    proc = subprocess.Popen([sys.executable, "-c", PUBLISHER, ep])
    try:
        bus = None
        deadline = time.monotonic() + 10
        while bus is None:
            try:
                bus = open_bus(BusConfig(connect=[ep]), "flight")
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        q = bus.queue("plant/imu")
        assert proc.wait(timeout=30) == 0
        got = q.drain()
        assert [m.a_C.x for m in got] == [float(i) for i in range(1, 101)]
        assert all(m.header.source == "plant" for m in got)
        assert bus.stats.received["plant/imu"] == 100
        assert bus.stats.rejected["plant/imu"] == 2
        assert bus.stats.gaps["plant/imu"] == 3
        assert {k for (_, k) in bus.stats.first_errors} == {"decode"}
        bus.close()
    finally:
        proc.kill()


def test_a_process_may_only_publish_its_own_topics():
    bus = open_bus(BusConfig(), "flight")
    try:
        with pytest.raises(PermissionError, match="flight may not publish plant/imu"):
            bus.publisher("plant/imu")
    finally:
        bus.close()


def test_query_round_trip_and_schema_digest_exchange():
    ep = free_local_endpoint()
    ground = open_bus(BusConfig(listen=[ep]), "ground")
    flight = open_bus(BusConfig(connect=[ep]), "flight")
    try:
        ground.serve("ground/ucbound", lambda req: msgs.UcBoundReply(request_id=req.request_id, ok=True,
                                                                      w_max=[1, 2, 3, 4, 5, 6]))
        assert flight.wait_for_peer("ground", 5.0)
        reply = flight.query("ground/ucbound", msgs.UcBoundRequest(request_id=42), timeout_s=5.0)
        assert reply is not None and reply.request_id == 42 and list(reply.w_max) == [1, 2, 3, 4, 5, 6]
        assert flight.check_peers(["ground"]) == []
        assert "no schema digest reply" in flight.check_peers(["plant"], timeout_s=0.3)[0]
    finally:
        flight.close()
        ground.close()


def test_key_expressions_carry_the_major_version():
    assert key_of("plant/imu") == "rdv/@v1/plant/imu"
