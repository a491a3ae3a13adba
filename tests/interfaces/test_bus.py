"""Two real OS processes over loopback Zenoh: delivery, sequence accounting, rejection of bad payloads."""

import json
import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zenoh

from interfaces import msgs
from interfaces.bus import ZENOH_RUNTIME_DEFAULT, BusConfig, free_local_endpoint, open_bus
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


def _thread_name() -> str:
    with open(f"/proc/self/task/{threading.get_native_id()}/comm") as f:
        return f.read().strip()


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="thread names are read from Linux /proc")
def test_small_message_callbacks_run_on_zenohs_receive_thread_and_clouds_on_their_own():
    """Control callbacks skip the hand-off to a Python thread (one wake less per message);
    point clouds keep it, so a slow cloud consumer does not hold up the link."""
    ep = free_local_endpoint()
    ground = open_bus(BusConfig(listen=[ep]), "ground")
    flight = open_bus(BusConfig(connect=[ep]), "flight")
    plant = open_bus(BusConfig(connect=[ep]), "plant")
    try:
        names: dict[str, list[str]] = {"ack": [], "cloud": []}
        ground.subscribe("flight/tick_ack", lambda m: names["ack"].append(_thread_name()))
        ground.subscribe("plant/hazcam", lambda m: names["cloud"].append(_thread_name()))
        assert flight.wait_for_peer("ground", 10.0) and plant.wait_for_peer("ground", 10.0)
        time.sleep(0.5)
        ack, cloud = flight.publisher("flight/tick_ack"), plant.publisher("plant/hazcam")
        for i in range(1, 6):
            ack.put(msgs.TickAck(tick=i))
            cloud.put(msgs.HazCamFrame(width=1, height=1, xyz_H=b"\0" * 12, frame_id=i))
        deadline = time.monotonic() + 10
        while (len(names["ack"]) < 5 or len(names["cloud"]) < 5) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(names["ack"]) == 5 and len(names["cloud"]) == 5
        assert all(n.startswith("rx-") for n in names["ack"]), names   # Zenoh's receive runtime
        assert not any(n.startswith("rx-") for n in names["cloud"]), names
        assert ground.stats.received["flight/tick_ack"] == 5 and ground.stats.gaps["flight/tick_ack"] == 0
    finally:
        for b in (plant, flight, ground):
            b.close()


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="thread names are read from Linux /proc")
def test_zenoh_runtimes_hand_acceptor_and_network_tasks_to_the_receive_runtime():
    """ZENOH_RUNTIME_DEFAULT is in effect: a link's socket is polled on the receive runtime."""
    if os.environ.get("ZENOH_RUNTIME") != ZENOH_RUNTIME_DEFAULT:
        pytest.skip("ZENOH_RUNTIME set by the environment")
    ep = free_local_endpoint()
    a = open_bus(BusConfig(listen=[ep]), "ground")
    b = open_bus(BusConfig(connect=[ep]), "flight")
    try:
        assert b.wait_for_peer("ground", 10.0)
        names = {Path(f"/proc/self/task/{t}/comm").read_text().strip() for t in os.listdir("/proc/self/task")}
        assert any(n.startswith("rx-") for n in names), names
        assert not any(n.startswith(("acc-", "net-")) for n in names), names
    finally:
        b.close()
        a.close()


def _rt_allowed() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (OSError, AttributeError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


RT_CHILD = textwrap.dedent(
    """
    import json, os, sys, time
    from interfaces.bus import BusConfig, free_local_endpoint, open_bus
    from interfaces import msgs
    cpu = max(os.sched_getaffinity(0))
    before = (os.sched_getscheduler(0), os.sched_getaffinity(0))
    ep = free_local_endpoint()
    a = open_bus(BusConfig(listen=[ep], rt_priority=7, rt_cpus=[cpu]), "ground")
    got = []
    a.subscribe("flight/tick_ack", lambda m: got.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
                                                         sorted(os.sched_getaffinity(0)))))
    b = open_bus(BusConfig(connect=[ep]), "flight")
    assert b.wait_for_peer("ground", 10.0)
    time.sleep(0.3)
    b.publisher("flight/tick_ack").put(msgs.TickAck(tick=1))
    deadline = time.monotonic() + 10
    while not got and time.monotonic() < deadline:
        time.sleep(0.02)
    after = (os.sched_getscheduler(0), os.sched_getaffinity(0))
    b.close(); a.close()
    print(json.dumps({"cb": got, "caller_kept": before == after, "cpu": cpu, "fifo": os.SCHED_FIFO}))
    """
)


@pytest.mark.skipif(not _rt_allowed(), reason="SCHED_FIFO not permitted here (needs CAP_SYS_NICE)")
def test_rt_priority_schedules_zenohs_threads_and_leaves_the_caller_alone():
    """bus.rt_priority / rt_cpus reach the thread that runs a control callback; the opener keeps its own."""
    out = subprocess.run([sys.executable, "-c", RT_CHILD], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["cb"] == [[res["fifo"], 7, [res["cpu"]]]]
    assert res["caller_kept"]


def test_rt_priority_out_of_range_is_a_config_error():
    from interfaces.config import ConfigError, build

    with pytest.raises(ConfigError, match="rt_priority"):
        build(BusConfig, {"rt_priority": 100}, "bus")
    with pytest.raises(ConfigError, match="rt_cpus"):
        build(BusConfig, {"rt_cpus": [10_000]}, "bus")


def test_publisher_payload_is_msgs_encode_of_the_stamped_message():
    """The publisher's cached envelope: the bytes on the wire are `msgs.encode` of the message it stamped."""
    bus = open_bus(BusConfig(listen=[free_local_endpoint()]), "plant")
    try:
        got: list[bytes] = []
        done = threading.Event()

        def on_raw(key: str, payload: bytes) -> None:
            got.append(payload)
            if len(got) == 2:
                done.set()

        bus.subscribe_raw(key_of("plant/**"), on_raw)
        sent = []
        for pub, m in ((bus.publisher("plant/imu"), msgs.ImuSample(valid=True)),
                       (bus.publisher("plant/clock"), msgs.ClockTick(tick=7, t_ns=112, dt_ns=16))):  # fmt: skip
            m.header.t_sample_ns = 5
            pub.put(m, t_pub_ns=9)
            sent.append(msgs.encode(m))
        assert done.wait(5.0)
        assert sorted(got) == sorted(sent)
        assert {type(msgs.decode(p)) for p in got} == {msgs.ImuSample, msgs.ClockTick}
    finally:
        bus.close()
