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
from interfaces.bus import BusConfig, free_local_endpoint, open_bus, thread_scheduling
from interfaces.config import ConfigError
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


# Real-time scheduling of the control path (`--sched rt`): both ends on one CPU, so a message's
# wake-ups preempt locally instead of by inter-processor interrupt, and the receiver above the
# sender, so it runs as soon as the message is in its socket (docs/bus.md).
RT_SENDER, RT_RECEIVER = 20, 30


def _rt_cpu() -> int:
    return max(os.sched_getaffinity(0))


def _bus_sched(rt: int, cpu: int) -> dict:
    return {"rt_priority": rt, "rt_cpus": [cpu]} if rt else {}


def _role_control(ep: str, n: int, rate_hz: float, rt: int, cpu: int) -> None:
    bus = open_bus(BusConfig(connect=[ep], **_bus_sched(rt, cpu)), "flight")
    pub = bus.publisher("flight/tick_ack")
    if not bus.wait_for_peer("ground", 60.0):
        raise SystemExit("bench bus: the receiver never came up")
    time.sleep(1.0)  # let its subscriptions' routes reach us before the first message
    with thread_scheduling(rt, [cpu] if rt else None):  # the sending task itself, as a control loop would be
        _paced(n, rate_hz, lambda i: pub.put(msgs.TickAck(tick=i, t_ns=time.monotonic_ns()), t_pub_ns=i))
    time.sleep(0.5)
    bus.close()


_FLOOR_MSG = struct.Struct("<q28x")  # 36 bytes, the size of the bus's TickAck


def _role_floor(port: int, n: int, rate_hz: float, rt: int, cpu: int) -> None:
    """The control exchange over a bare loopback TCP socket (no Zenoh, no protobuf)."""
    with socket.create_connection(("127.0.0.1", port)) as s, thread_scheduling(rt, [cpu] if rt else None):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        _paced(n, rate_hz, lambda i: s.sendall(_FLOOR_MSG.pack(time.monotonic_ns())))


def measure_floor(n: int, rate_hz: float, rt: bool = False) -> dict:
    """One-way latency of the same paced exchange between two processes over bare loopback TCP."""
    cpu = _rt_cpu()
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        proc = _spawn("--role", "floor", "--endpoint", str(srv.getsockname()[1]), "--n", str(n),
                      "--rate", str(rate_hz), *_rt_args(RT_SENDER if rt else 0, cpu))
        srv.settimeout(60.0)
        lat_ns = []
        try:
            conn, _ = srv.accept()
            with conn, thread_scheduling(RT_RECEIVER if rt else 0, [cpu] if rt else None):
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
    bus.wait_for_peer("ground", 60.0)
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


def _role_receiver(ep: str, rt: int, cpu: int) -> None:
    """The control messages' receiver: prints "ready" once subscribed, then one JSON line of its results."""
    bus = open_bus(BusConfig(listen=[ep], **_bus_sched(rt, cpu)), "ground")
    lat_ns: list[int] = []
    clouds: list[int] = []
    bus.subscribe("flight/tick_ack", lambda m: lat_ns.append(time.monotonic_ns() - m.t_ns))
    bus.subscribe("plant/hazcam", lambda m: clouds.append(m.frame_id))
    print("ready", flush=True)
    sys.stdin.read()  # the parent closes it when both senders have finished
    time.sleep(0.3)
    bus.close()
    print(json.dumps({"lat_ns": lat_ns, "clouds": clouds}), flush=True)


def _rt_args(rt: int, cpu: int) -> tuple[str, ...]:
    return ("--rt", str(rt), "--cpu", str(cpu)) if rt else ()


def measure_latency(n: int, rate_hz: float, rt: bool = False) -> dict:
    """Control messages from one process to another while a third publishes clouds to the receiver."""
    ep = free_local_endpoint()
    duration = n / rate_hz + 1.0
    cpu = _rt_cpu()
    rcv = _spawn("--role", "receiver", "--endpoint", ep, *_rt_args(RT_RECEIVER if rt else 0, cpu),
                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    # The three start together (their imports take seconds); the sender waits for the receiver.
    procs = [rcv,
             _spawn("--role", "control", "--endpoint", ep, "--n", str(n), "--rate", str(rate_hz),
                    *_rt_args(RT_SENDER if rt else 0, cpu)),
             _spawn("--role", "cloud", "--endpoint", ep, "--duration", str(duration))]
    try:
        if rcv.stdout.readline().strip() != "ready":
            raise RuntimeError("the receiver process did not start")
        for p in procs[1:]:
            p.wait(timeout=duration + 60)
        out, _ = rcv.communicate(input="", timeout=60)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    res = json.loads(out.strip().splitlines()[-1])
    lat_ns, clouds = res["lat_ns"], res["clouds"]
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


def _rt_permitted() -> bool:
    try:
        with thread_scheduling(1, None):
            return True
    except ConfigError:
        return False


def measure_control(n: int, rate_hz: float, rt: bool) -> dict:
    """The bare-socket floor, then the bus, under one scheduling."""
    return {**measure_floor(n, rate_hz, rt), **measure_latency(n, rate_hz, rt)}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="rdv bench bus", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="short run (within 60 s on two cores)")
    parser.add_argument("--json", action="store_true", help="only the JSON line")
    parser.add_argument("--sched", choices=["both", "rt", "ordinary"], default="both",
                        help="scheduling of the control path: real-time (scored when the OS allows it), "
                             "ordinary (reported as ordinary_*), or both (default)")
    parser.add_argument("--role", choices=["control", "cloud", "flood", "floor", "receiver"], help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, default=1000.0, help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument("--first", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--rt", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--cpu", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if args.role == "control":
        _role_control(args.endpoint, args.n, args.rate, args.rt, args.cpu)
        return 0
    if args.role == "receiver":
        _role_receiver(args.endpoint, args.rt, args.cpu)
        return 0
    if args.role == "floor":
        _role_floor(int(args.endpoint), args.n, args.rate, args.rt, args.cpu)
        return 0
    if args.role == "cloud":
        _role_cloud(args.endpoint, args.duration)
        return 0
    if args.role == "flood":
        _role_flood(args.endpoint, args.n, args.first)
        return 0
    n_ctl, rate, n_flood = (3000, 500.0, 100_000) if args.quick else (20_000, 1000.0, 400_000)
    t0 = time.monotonic()
    rt = args.sched != "ordinary" and _rt_permitted()
    result = {"mode": "quick" if args.quick else "full", "load_1min": round(os.getloadavg()[0], 2),
              "sched": "rt" if rt else "ordinary"}
    if rt and args.sched == "both":
        n_ord = n_ctl // 2 if args.quick else n_ctl  # --quick: half as many, to stay within its 60 s
        result.update({f"ordinary_{k}": v for k, v in measure_control(n_ord, rate, False).items()
                       if k.startswith(("latency", "floor", "control_drops", "control_msgs"))})
    result.update(measure_control(n_ctl, rate, rt))
    result.update(measure_recorder(n_flood))
    result["load_1min_end"] = round(os.getloadavg()[0], 2)
    result["wall_s"] = round(time.monotonic() - t0, 1)
    if not args.json:
        print(f"control latency ({result['sched']} scheduling) median {result['latency_us_median']:.0f} us, "
              f"p99 {result['latency_us_p99']:.0f} us over {n_ctl} msgs at {rate:.0f} Hz with 5 Hz clouds "
              f"(bare TCP floor: median {result['floor_us_median']:.0f} us, p99 {result['floor_us_p99']:.0f} us; "
              f"load {result['load_1min']}); recorder {result['recorder_msgs_per_s']:.0f} msg/s")
        if "ordinary_latency_us_p99" in result:
            print(f"ordinary scheduling: median {result['ordinary_latency_us_median']:.0f} us, p99 "
                  f"{result['ordinary_latency_us_p99']:.0f} us (floor p99 {result['ordinary_floor_us_p99']:.0f} us)")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
