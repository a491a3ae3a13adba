"""`rdv bench bus`: one-way control latency between two OS processes under a point-cloud load, and the recorder's rate.

Control messages are TickAcks on `flight/tick_ack` (real-time priority, express) carrying the
sender's CLOCK_MONOTONIC in `t_ns`, stamped before `Publisher.put`; the receiver reads the same
clock in its `Bus.subscribe` callback after decoding, so receive minus send is the one-way,
application-to-application latency. Meanwhile a third process publishes 224x171 clouds at 5 Hz
on `plant/hazcam` (bulk class). The same two-process exchange over a bare loopback TCP socket,
run just before, is the floor this machine gives at that moment (`floor_us_*`): on shared
cores, compare the bus against it and quote `load_1min`. The recorder's sustained rate is
measured by two processes flooding pre-encoded small messages at a real `rdv record` process,
then reading its MCAP back: messages written over the span of their receive times.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from interfaces.convert import pack_f32
from interfaces.topics import topic
from replay.mcap_io import read_session

HAZCAM_SHAPE = (171, 224, 3)


def _paced(n: int, rate_hz: float, send) -> None:
    """Call send(i) for i = 1..n at rate_hz: sleep most of each period, spin the last 0.3 ms."""
    period = 1.0 / rate_hz
    next_t = time.monotonic()
    for i in range(1, n + 1):
        next_t += period
        ahead = next_t - time.monotonic()
        if ahead > 3e-4:
            time.sleep(ahead - 3e-4)
        while time.monotonic() < next_t:
            pass
        send(i)


def _role_control(ep: str, n: int, rate_hz: float) -> None:
    bus = open_bus(BusConfig(connect=[ep]), "flight")
    pub = bus.publisher("flight/tick_ack")
    time.sleep(1.0)  # let the route establish before the first message
    _paced(n, rate_hz, lambda i: pub.put(msgs.TickAck(tick=i, t_ns=time.monotonic_ns()), t_pub_ns=i))
    time.sleep(0.5)
    bus.close()


_FLOOR_MSG = struct.Struct("<q28x")  # 36 bytes, the size of the bus's TickAck


def _role_floor(port: int, n: int, rate_hz: float) -> None:
    """The control exchange over a bare loopback TCP socket (no Zenoh, no protobuf)."""
    with socket.create_connection(("127.0.0.1", port)) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        _paced(n, rate_hz, lambda i: s.sendall(_FLOOR_MSG.pack(time.monotonic_ns())))


def measure_floor(n: int, rate_hz: float) -> dict:
    """One-way latency of the same paced exchange between two processes over bare loopback TCP."""
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        proc = _spawn("--role", "floor", "--endpoint", str(srv.getsockname()[1]), "--n", str(n),
                      "--rate", str(rate_hz))
        srv.settimeout(60.0)
        lat_ns = []
        try:
            conn, _ = srv.accept()
            with conn:
                buf = b""
                while len(lat_ns) < n:
                    chunk = conn.recv(4096)
                    now = time.monotonic_ns()
                    if not chunk:
                        break
                    buf += chunk
                    while len(buf) >= _FLOOR_MSG.size:
                        lat_ns.append(now - _FLOOR_MSG.unpack_from(buf)[0])
                        buf = buf[_FLOOR_MSG.size:]
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    lat_us = np.array(lat_ns) / 1e3
    return {"floor_us_median": float(np.median(lat_us)) if len(lat_us) else None,
            "floor_us_p99": float(np.percentile(lat_us, 99)) if len(lat_us) else None}


def _role_cloud(ep: str, duration_s: float) -> None:
    bus = open_bus(BusConfig(connect=[ep]), "plant")
    pub = bus.publisher("plant/hazcam")
    cloud = pack_f32(np.random.default_rng(0).normal(size=HAZCAM_SHAPE))
    time.sleep(0.8)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < duration_s:
        k += 1
        pub.put(msgs.HazCamFrame(width=224, height=171, xyz_H=cloud, frame_id=k), t_pub_ns=k)
        time.sleep(max(0.0, t0 + k * 0.2 - time.monotonic()))
    bus.close()


def _role_flood(ep: str, n: int, first_seq: int) -> None:
    """Publish n pre-encoded ImuSamples as fast as Zenoh takes them (the load, not the thing measured)."""
    bus = open_bus(BusConfig(connect=[ep]), "plant")
    raw = bus.raw_publisher(topic("plant/imu").key)
    payloads = []
    for i in range(first_seq, first_seq + n):
        m = msgs.ImuSample(valid=True)
        m.header.seq, m.header.t_pub_ns, m.header.source = i, i, "plant"
        payloads.append(msgs.encode(m))
    assert bus.wait_for_peer("recorder", 20.0)
    time.sleep(1.0)
    for p in payloads:
        raw.put(p)
    # The last puts may still be queued on this side while the recorder catches up: keep the
    # session open until the parent has seen the recorder go idle (it closes our stdin).
    print("sent", flush=True)
    sys.stdin.read()
    bus.close()


def _spawn(*args: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "replay.bench_bus", *args], **popen)


def _wait_idle(pid: int, quiet_s: float = 0.5, timeout_s: float = 120.0) -> float | None:
    """Wait until process `pid` has used (almost) no CPU for `quiet_s`; its CPU seconds then."""
    t_end = time.monotonic() + timeout_s
    last = _cpu_s(pid)
    while last is not None and time.monotonic() < t_end:
        time.sleep(quiet_s)
        now = _cpu_s(pid)
        if now is None or now - last < 0.05 * quiet_s:
            return now
        last = now
    return last


def measure_latency(n: int, rate_hz: float) -> dict:
    ep = free_local_endpoint()
    bus = open_bus(BusConfig(listen=[ep]), "ground")
    lat_ns: list[int] = []
    clouds: list[int] = []
    bus.subscribe("flight/tick_ack", lambda m: lat_ns.append(time.monotonic_ns() - m.t_ns))
    bus.subscribe("plant/hazcam", lambda m: clouds.append(m.frame_id))
    duration = n / rate_hz + 1.0
    ctl = _spawn("--role", "control", "--endpoint", ep, "--n", str(n), "--rate", str(rate_hz))
    cld = _spawn("--role", "cloud", "--endpoint", ep, "--duration", str(duration))
    try:
        ctl.wait(timeout=duration + 60)
        cld.wait(timeout=duration + 60)
    finally:
        for p in (ctl, cld):
            if p.poll() is None:
                p.kill()
    time.sleep(0.3)
    bus.close()
    lat_us = np.array(lat_ns) / 1e3
    expected_clouds = max(clouds) if clouds else 0
    size = len(msgs.encode(msgs.TickAck(tick=n, t_ns=time.monotonic_ns(),
                                        header=msgs.Header(seq=n, t_pub_ns=n, source="flight"))))
    return {
        "latency_us_median": float(np.median(lat_us)) if len(lat_us) else None,
        "latency_us_p99": float(np.percentile(lat_us, 99)) if len(lat_us) else None,
        "control_msgs": n,
        "control_msg_bytes": size,
        "control_drops": n - len(lat_ns),
        "clouds_received": len(clouds),
        "cloud_drops": expected_clouds - len(set(clouds)),
    }


def _cpu_s(pid: int) -> float | None:
    """CPU time (user + system, all threads) a process has used so far; None off Linux."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure_recorder(n: int) -> dict:
    ep = free_local_endpoint()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "flood.mcap"
        host = open_bus(BusConfig(listen=[ep]), "ground")
        rec = subprocess.Popen([sys.executable, "-m", "interfaces.cli", "record", "--connect", ep, "--out", str(out)],
                               stdout=subprocess.DEVNULL)
        floods = [_spawn("--role", "flood", "--endpoint", ep, "--n", str(n // 2), "--first", str(1 + k * (n // 2)),
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
                  for k in range(2)]  # fmt: skip
        try:
            host.wait_for_peer("recorder", 60.0)  # its imports are done; the floods start 1 s after this
            cpu0 = _cpu_s(rec.pid)
            for flood in floods:
                flood.stdout.readline()  # "sent" (or EOF if it died)
            cpu1 = _wait_idle(rec.pid)  # the recorder has taken all that reached it
            for flood in floods:
                flood.stdin.close()
                flood.wait(timeout=60)
            rec.send_signal(signal.SIGINT)
            rec.wait(timeout=60)
        finally:
            for p in (*floods, rec):
                if p.poll() is None:
                    p.kill()
            host.close()
        t = np.array([r.log_time_ns for r in read_session(out, topics=["rdv/@v1/plant/imu"])])
    rate = len(t) / ((t[-1] - t[0]) / 1e9) if len(t) > 1 else 0.0
    # Messages per CPU-second of the recorder while it took the flood: the rate it would sustain
    # on one core of its own, less sensitive than the wall rate to other jobs on shared cores.
    cpu = None if cpu0 is None or cpu1 is None or cpu1 <= cpu0 else cpu1 - cpu0
    return {"recorder_msgs_per_s": float(rate), "recorder_msgs": int(len(t)), "recorder_drops": int(n - len(t)),
            "recorder_msgs_per_cpu_s": None if cpu is None else float(len(t) / cpu)}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="rdv bench bus", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="short run (within 60 s on two cores)")
    parser.add_argument("--json", action="store_true", help="only the JSON line")
    parser.add_argument("--role", choices=["control", "cloud", "flood", "floor"], help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, default=1000.0, help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument("--first", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if args.role == "control":
        _role_control(args.endpoint, args.n, args.rate)
        return 0
    if args.role == "floor":
        _role_floor(int(args.endpoint), args.n, args.rate)
        return 0
    if args.role == "cloud":
        _role_cloud(args.endpoint, args.duration)
        return 0
    if args.role == "flood":
        _role_flood(args.endpoint, args.n, args.first)
        return 0
    n_ctl, rate, n_flood = (3000, 500.0, 100_000) if args.quick else (20_000, 1000.0, 400_000)
    t0 = time.monotonic()
    result = {"mode": "quick" if args.quick else "full", "load_1min": round(os.getloadavg()[0], 2)}
    result.update(measure_floor(n_ctl, rate))
    result.update(measure_latency(n_ctl, rate))
    result.update(measure_recorder(n_flood))
    result["wall_s"] = round(time.monotonic() - t0, 1)
    if not args.json:
        print(f"control latency median {result['latency_us_median']:.0f} us, p99 {result['latency_us_p99']:.0f} us "
              f"over {n_ctl} msgs at {rate:.0f} Hz with 5 Hz clouds (bare TCP floor: median "
              f"{result['floor_us_median']:.0f} us, p99 {result['floor_us_p99']:.0f} us; load {result['load_1min']}); "
              f"recorder {result['recorder_msgs_per_s']:.0f} msg/s")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
