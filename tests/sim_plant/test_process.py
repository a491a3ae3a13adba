"""The plant process loop over real (loopback) Zenoh with a scripted stand-in for flight."""

import threading
import time

import numpy as np
import pytest
import zenoh

from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from interfaces.convert import np3, unpack_f32
from sim_plant.config import load_plant_config
from sim_plant.plant import Plant
from sim_plant.process import PlantProcess

pytestmark = pytest.mark.integration


def _connect(ep: str, name: str):
    deadline = time.monotonic() + 10
    while True:
        try:
            return open_bus(BusConfig(connect=[ep]), name)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def _run_plant(ep, duration_s, **kw):
    plant = Plant(load_plant_config({"seed": 1}))
    bus = open_bus(BusConfig(listen=[ep]), "plant", sim_time_ns=lambda: plant.t_ns)
    proc = PlantProcess(plant, bus, duration_s=duration_s, ack_timeout_s=kw.pop("ack_timeout_s", 5.0), **kw)
    result = {}

    def target():
        try:
            result["rc"] = proc.run()
        finally:
            bus.close()

    th = threading.Thread(target=target, daemon=True)
    return plant, proc, th, result


def test_lockstep_with_flight_stand_in_applies_commands():
    ep = free_local_endpoint()
    plant, proc, th, result = _run_plant(ep, 0.5, clock="lockstep")
    flight = _connect(ep, "flight")
    try:
        cmd_pub = flight.publisher("flight/pmc_cmd")
        ack_pub = flight.publisher("flight/tick_ack")
        imu = flight.queue("plant/imu")
        cam = flight.queue("plant/hazcam")
        truth = flight.queue("plant/truth")
        u = [0.0] * 12
        u[1] = u[6] = 1.0  # push along C +x

        def on_tick(tk):
            c = msgs.PmcCommand(impeller_speed_rpm=2500.0, nozzle_open=u)
            c.header.t_sample_ns = tk.t_ns
            cmd_pub.put(c, t_pub_ns=tk.t_ns)
            a = msgs.TickAck(tick=tk.tick, t_ns=tk.t_ns)
            a.header.t_sample_ns = tk.t_ns
            ack_pub.put(a, t_pub_ns=tk.t_ns)

        flight.subscribe("plant/clock", on_tick)
        time.sleep(0.3)  # let the subscriptions reach the plant before its first tick
        th.start()
        th.join(timeout=60)
        assert not th.is_alive() and result["rc"] == 0
        time.sleep(0.3)
        assert proc.ack_timeouts == 0
        assert proc.ticks == round(0.5 / 0.016 + 0.5)  # 0 .. 496 ms, then the end is reached
        imus = imu.drain()
        assert len(imus) == proc.ticks + 1
        assert [m.header.t_sample_ns for m in imus] == [k * 16_000_000 for k in range(proc.ticks + 1)]
        frames = cam.drain()
        assert len(frames) == 3  # 0, 208, 400 ms
        xyz = unpack_f32(frames[0].xyz_H, (frames[0].height, frames[0].width, 3))
        assert xyz.shape == (171, 224, 3) and np.isfinite(xyz).any()
        last = truth.drain()[-1]
        assert np3(last.F_C)[0] > 0.3  # the commanded force is applied
        assert plant.propulsion.telemetry(0).commands_accepted == proc.ticks
    finally:
        flight.close()


def test_lockstep_without_acks_steps_on_and_reports():
    ep = free_local_endpoint()
    plant, proc, th, result = _run_plant(ep, 0.048, clock="lockstep", ack_timeout_s=0.05)
    flight = _connect(ep, "flight")
    try:
        events = flight.queue("plant/events")
        time.sleep(0.3)
        th.start()
        th.join(timeout=60)
        assert result["rc"] == 0
        time.sleep(0.3)
        assert proc.ack_timeouts == 3
        codes = [e.code for e in events.drain()]
        assert codes.count("LOCKSTEP_ACK_TIMEOUT") == 1 and codes[-1] == "RUN_COMPLETE"
    finally:
        flight.close()


def test_rdv_plant_standalone_as_an_os_process():
    import subprocess
    import sys

    ep = free_local_endpoint()
    # the listener subscribes before the plant process exists; the plant connects to it
    flight = open_bus(BusConfig(listen=[ep]), "flight")
    proc = None
    try:
        clock = flight.queue("plant/clock")
        events = flight.queue("plant/events")
        cmd = [sys.executable, "-m", "sim_plant.main", "--standalone", "--clock", "realtime"]
        cmd += ["--duration-s", "1.6", "--connect", ep]
        proc = subprocess.Popen(cmd)
        assert proc.wait(timeout=60) == 0
        time.sleep(0.3)
        ticks = [m.tick for m in clock.drain()]
        # a paced run of 1.6 s: ticks 0..100, the first few may pass before routes are set up
        assert ticks and ticks[-1] == 100 and ticks == list(range(ticks[0], 101)) and ticks[0] < 50
        assert [e.code for e in events.drain()][-1] == "RUN_COMPLETE"
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        flight.close()


def test_a_command_wakes_only_a_waiter_for_it_and_is_never_lost():
    """`_Latest`: a command that arrives while the loop waits for the ack wakes nobody (flight sends
    it just before the ack) and is taken after; one that arrives during take_cmd's grace ends the wait."""
    import threading
    import time

    from interfaces import msgs
    from sim_plant.process import _Latest

    class Counting(threading.Condition):
        notifies = 0

        def notify_all(self):
            Counting.notifies += 1
            super().notify_all()

    lat = _Latest()
    lat._cv = Counting()
    cmd = msgs.PmcCommand(impeller_speed_rpm=2500.0)
    cmd.header.seq, cmd.header.t_sample_ns = 1, 16
    lat.on_cmd(cmd)
    assert Counting.notifies == 0
    ack = msgs.TickAck(tick=1, t_ns=16, pmc_cmd_seq=1)
    lat.on_ack(ack)
    assert Counting.notifies == 1
    assert lat.take_cmd(16, grace_s=5.0) is cmd  # already here: no wait

    late = msgs.PmcCommand(impeller_speed_rpm=2600.0)
    late.header.seq, late.header.t_sample_ns = 2, 32
    lat.on_ack(msgs.TickAck(tick=2, t_ns=32, pmc_cmd_seq=2))
    threading.Timer(0.2, lat.on_cmd, (late,)).start()
    t0 = time.monotonic()
    assert lat.take_cmd(32, grace_s=5.0) is late
    assert time.monotonic() - t0 < 2.0  # woken by the command, not by the grace timeout
