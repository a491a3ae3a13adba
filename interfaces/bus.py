"""Zenoh session factory and the typed bus every process talks through.

`open_bus(cfg, "flight")` opens a Zenoh peer session (loopback by default, multicast scouting
off), declares the process's liveliness token `rdv/@v1/<process>/alive` and a schema-digest
queryable `rdv/@v1/<process>/schema`. Publishers stamp sequence numbers and the source on
every message; subscriptions decode, reject bad payloads (counted, the first of each kind kept
for reporting), and count sequence gaps per source, so drops are counted rather than silent.
This is I/O plumbing: the one place besides the executive's accounting that may read a wall clock.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import ctypes
import json
import os
import stat
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from google.protobuf.message import Message

from interfaces import msgs
from interfaces.config import ConfigError, nonneg, pos, within
from interfaces.topics import QUERY_REPLIES, Qos, Topic, key_of, topic

SOFTWARE_VERSION = "0.1.0"

# Zenoh's acceptor and network runtimes hand their tasks over to the receive runtime, so the
# thread that polls a link's socket is the one that reads it: one thread wake less per received
# message (docs/bus.md). Zenoh reads this when its first session opens; a ZENOH_RUNTIME already
# in the environment wins.
ZENOH_RUNTIME_DEFAULT = "(acc: (handover: rx), net: (handover: rx))"
os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME_DEFAULT)

_QOS = {
    Qos.CONTROL: dict(priority=zenoh.Priority.REAL_TIME, express=True,
                      reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK),
    Qos.HEARTBEAT: dict(priority=zenoh.Priority.REAL_TIME, express=True,
                        reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK),
    Qos.SENSOR: dict(priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                     reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK),
    Qos.TELEMETRY: dict(priority=zenoh.Priority.DATA, express=False,
                        reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK),
    Qos.BULK: dict(priority=zenoh.Priority.DATA_LOW, express=False,
                   reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.DROP),
}


@dataclass
class BusConfig:
    """Where this process listens and whom it connects to (Zenoh endpoint strings)."""

    listen: list[str] = field(default_factory=list)       # e.g. ["tcp/127.0.0.1:7447"]
    connect: list[str] = field(default_factory=list)
    zenoh_config_file: str = ""                            # optional JSON5 file, applied first
    multicast_scouting: bool = False                       # off: no discovery traffic off this host
    heartbeat_period_s: float = field(default=0.1, metadata=pos("s"))
    query_timeout_s: float = field(default=5.0, metadata=pos("s"))
    # processes start in parallel and their imports are heavy
    connect_timeout_s: float = field(default=60.0, metadata=nonneg("s"))
    # Authentication and access control (interfaces/security.py writes these files; docs/security.md).
    user: str = ""                      # Zenoh usrpwd user name; "" = no authentication
    password_file: str = ""             # file holding this user's password (mode 0600); never the password itself
    auth_dictionary_file: str = ""      # "user:password" lines of the peers allowed to connect to us (0600)
    acl_file: str = ""                  # JSON access_control policy of this process's session
    acl_trace_log: bool = False         # log every ACL decision (Zenoh TRACE, on stdout): diagnosis only, costly
    tls_root_ca: str = ""               # CA certificate (PEM) that signed every peer's certificate; "" = no TLS
    tls_certificate: str = ""           # this process's certificate (CN = process name), used to listen and connect
    tls_private_key: str = ""           # its private key (mode 0600)
    # Real-time scheduling of Zenoh's threads (receive, transmit, and the direct callbacks run on
    # them), set when the process's first session opens: they inherit it, the caller keeps its own.
    rt_priority: int = field(default=0, metadata=within(0, 99))  # SCHED_FIFO priority; 0 = ordinary
    rt_cpus: list[int] = field(default_factory=list)             # CPUs they may run on; [] = unchanged
    # Zenoh link buffers (0 = Zenoh's defaults: 64 kB batches, a receive pool of one batch). Each
    # received batch stays allocated while any of its samples is queued, and a batch the pool
    # cannot supply is allocated and zeroed whole: a 36-byte express message then costs 64 kB of
    # memset. The recorder, which queues samples, takes small batches and a deep pool (docs/bus.md).
    batch_bytes: int = field(default=0, metadata=within(0, 65535, "B"))  # links negotiate the smaller side's
    rx_pool_bytes: int = field(default=0, metadata=within(0, 1 << 30, "B"))  # receive buffers per link

    @property
    def authenticated(self) -> bool:
        return bool(self.user)

    def validate(self) -> None:
        for name in ("listen", "connect"):
            for i, ep in enumerate(getattr(self, name)):
                if "/" not in ep:
                    raise ConfigError(f"bus.{name}[{i}]", f"endpoint {ep!r} must look like tcp/127.0.0.1:7447")
        if self.user:
            for name in ("password_file", "auth_dictionary_file"):
                self._check_private_file(f"bus.{name}", getattr(self, name))
            if self.multicast_scouting:
                # A peer found by scouting is one we would connect to, and Zenoh cannot tell
                # who is on the other end of a connection we opened (see docs/security.md).
                raise ConfigError("bus.multicast_scouting", "must be false when bus.user is set")
        elif self.password_file or self.auth_dictionary_file:
            raise ConfigError("bus.user", "is empty but a password or dictionary file is given")
        if self.tls_root_ca:
            for name in ("tls_certificate", "tls_root_ca"):
                if not Path(getattr(self, name)).is_file():
                    raise ConfigError(f"bus.{name}", f"{getattr(self, name)!r} is not a file")
            self._check_private_file("bus.tls_private_key", self.tls_private_key)
            for name in ("listen", "connect"):
                for i, ep in enumerate(getattr(self, name)):
                    if not ep.startswith(("tls/", "quic/")):
                        raise ConfigError(f"bus.{name}[{i}]", f"endpoint {ep!r} must be tls/... with bus.tls_root_ca")
        if self.acl_file and not Path(self.acl_file).is_file():
            raise ConfigError("bus.acl_file", f"{self.acl_file!r} is not a file")
        if not 0 <= self.rt_priority <= 99:
            raise ConfigError("bus.rt_priority", f"{self.rt_priority} is outside 0..99")
        for i, cpu in enumerate(self.rt_cpus):
            if not 0 <= cpu < (os.cpu_count() or 1):
                raise ConfigError(f"bus.rt_cpus[{i}]", f"no CPU {cpu} on this machine")

    @staticmethod
    def _check_private_file(name: str, path: str) -> None:
        """A secret file must exist and be readable by its owner only (like ssh's key check)."""
        if not path:
            raise ConfigError(name, "is required when bus.user is set")
        try:
            mode = os.stat(path).st_mode
        except OSError as exc:
            raise ConfigError(name, f"cannot read {path!r}: {exc.strerror}") from None
        if mode & 0o077:
            raise ConfigError(name, f"{path!r} has mode {stat.S_IMODE(mode):04o}; "
                                    "must not be readable by group or others")


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    conf = zenoh.Config.from_file(cfg.zenoh_config_file) if cfg.zenoh_config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("scouting/gossip/enabled", "true")
    # Every peer listens (on an ephemeral loopback port unless told otherwise) so that gossip
    # lets peers that only know a common neighbour connect to each other directly.
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen) or ["tcp/127.0.0.1:0"]))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.batch_bytes:
        conf.insert_json5("transport/link/tx/batch_size", json.dumps(cfg.batch_bytes))
    if cfg.rx_pool_bytes:
        conf.insert_json5("transport/link/rx/buffer_size", json.dumps(cfg.rx_pool_bytes))
    if cfg.user:
        cfg.validate()
        password = Path(cfg.password_file).read_text().strip()
        if not password:
            raise ConfigError("bus.password_file", f"{cfg.password_file!r} is empty")
        conf.insert_json5("transport/auth/usrpwd", json.dumps(
            {"user": cfg.user, "password": password, "dictionary_file": cfg.auth_dictionary_file}))
        # Zenoh knows who is on the other end only of connections it accepted; connecting to
        # peers that gossip advertises would open links to unidentified peers, so only the
        # configured endpoints are dialled (`rdv run` gives every process all of them).
        conf.insert_json5("scouting/gossip/enabled", "false")
    if cfg.tls_root_ca:
        cfg.validate()
        # Mutual TLS: each side checks the other's certificate against the run's CA, and the
        # ACL can name the peer by its certificate's common name on both ends of a link.
        conf.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": cfg.tls_root_ca, "enable_mtls": True, "verify_name_on_connect": True,
            "listen_certificate": cfg.tls_certificate, "listen_private_key": cfg.tls_private_key,
            "connect_certificate": cfg.tls_certificate, "connect_private_key": cfg.tls_private_key}))
        if not cfg.listen:
            conf.insert_json5("listen/endpoints", json.dumps(["tls/127.0.0.1:0"]))
    if cfg.acl_file:
        try:
            policy = json.loads(Path(cfg.acl_file).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError("bus.acl_file", f"cannot load {cfg.acl_file!r}: {exc}") from None
        conf.insert_json5("access_control", json.dumps(policy))
        if cfg.acl_trace_log:
            zenoh.init_log_from_env_or("error,zenoh::net::routing::interceptor::access_control=trace")
    return conf


@dataclass
class BusStats:
    """Counters of what the bus rejected or lost, per topic subject."""

    received: collections.Counter = field(default_factory=collections.Counter)
    rejected: collections.Counter = field(default_factory=collections.Counter)
    version_refused: collections.Counter = field(default_factory=collections.Counter)
    gaps: collections.Counter = field(default_factory=collections.Counter)        # missing seq numbers
    out_of_order: collections.Counter = field(default_factory=collections.Counter)  # seq <= last seen
    handler_errors: collections.Counter = field(default_factory=collections.Counter)
    first_errors: dict = field(default_factory=dict)   # (subject, kind) -> message, reported once
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def note_error(self, subject: str, kind: str, text: str) -> bool:
        """Record an error; True the first time this (subject, kind) is seen (report it once)."""
        with self.lock:
            key = (subject, kind)
            if key in self.first_errors:
                return False
            self.first_errors[key] = text
            return True


class Publisher:
    """Typed publisher of one topic: stamps seq, source and publish time, then encodes."""

    def __init__(self, bus: Bus, t: Topic):
        self._bus = bus
        self.topic = t
        self._seq = 0
        self._lock = threading.Lock()
        self._pub = bus.session.declare_publisher(t.key, **_QOS[t.qos])
        self.signer: Callable[[bytes], bytes] | None = None  # payload -> Zenoh attachment (security.py)
        self._envelope = msgs.envelope(msgs.spec_of(t.msg))  # the topic's one type: `msgs.encode` without the look-ups

    def put(self, msg: Message, t_pub_ns: int | None = None) -> int:
        """Publish `msg` (its header is filled in place); returns the sequence number used."""
        if not isinstance(msg, self.topic.msg):
            raise TypeError(f"{self.topic.subject} carries {self.topic.msg.__name__}, not {type(msg).__name__}")
        with self._lock:
            self._seq += 1
            seq = self._seq
        h = msg.header
        h.seq = seq
        h.source = self._bus.process
        h.t_pub_ns = self._bus.sim_time_ns() if t_pub_ns is None else int(t_pub_ns)
        payload = self._envelope + msg.SerializeToString()
        self._pub.put(payload, attachment=None if self.signer is None else self.signer(payload))
        return seq

    def undeclare(self) -> None:
        self._pub.undeclare()


class Subscription:
    def __init__(self, sub):
        self._sub = sub

    def undeclare(self) -> None:
        self._sub.undeclare()


class MessageQueue:
    """Thread-safe FIFO of decoded messages for a component that drains once per step."""

    def __init__(self, maxlen: int | None = None):
        self._dq: collections.deque = collections.deque(maxlen=maxlen)
        self._cv = threading.Condition()
        self.overflowed = 0

    def push(self, msg: Message) -> None:
        with self._cv:
            if self._dq.maxlen is not None and len(self._dq) == self._dq.maxlen:
                self.overflowed += 1
            self._dq.append(msg)
            self._cv.notify_all()

    def drain(self) -> list[Message]:
        with self._cv:
            out = list(self._dq)
            self._dq.clear()
            return out

    def wait(self, timeout_s: float) -> bool:
        """Block until at least one message is queued or the timeout passes (wall clock)."""
        with self._cv:
            return self._cv.wait_for(lambda: len(self._dq) > 0, timeout=timeout_s)

    def __len__(self) -> int:
        with self._cv:
            return len(self._dq)


class Bus:
    """A process's connection to the rendezvous bus."""

    def __init__(self, cfg: BusConfig, process: str, sim_time_ns: Callable[[], int] | None = None):
        self.cfg = cfg
        self.process = process
        self.sim_time_ns = sim_time_ns or (lambda: -1)
        self.stats = BusStats()
        self.last_query_error = ""
        conf = zenoh_config(cfg)
        with thread_scheduling(cfg.rt_priority, cfg.rt_cpus):
            self.session = zenoh.open(conf)
        self._closed = False
        self._last_seq: dict[tuple[str, str], int] = {}
        self._seq_lock = threading.Lock()
        self._entities: list = []
        self._hb_thread: threading.Thread | None = None
        self._hb_stop = threading.Event()
        self.state_fn: Callable[[], int] = lambda: msgs.ProcessState.PROCESS_OK
        self._token = self.session.liveliness().declare_token(key_of(f"{process}/alive"))
        self._schema_q = self.session.declare_queryable(key_of(f"{process}/schema"), self._on_schema_query)
        # An open Zenoh session keeps the interpreter from exiting: close it however we leave.
        atexit.register(self.close)

    # -- publish / subscribe -------------------------------------------------------------
    def publisher(self, subject: str) -> Publisher:
        t = topic(subject)
        if t.publisher != self.process and self.process != "replay":
            raise PermissionError(f"{self.process} may not publish {subject} (its publisher is {t.publisher})")
        p = Publisher(self, t)
        self._entities.append(p)
        return p

    def raw_publisher(self, key_expr: str):
        """A Zenoh publisher of already-encoded payloads on a key, with its topic's QoS (replay, load tests)."""
        from interfaces.topics import topic_for_key

        t = topic_for_key(key_expr)
        pub = self.session.declare_publisher(key_expr, **(_QOS[t.qos] if t else {}))
        self._entities.append(Subscription(pub))
        return pub

    def subscribe(self, subject: str, callback: Callable[[Message], None],
                  verify: Callable[[bytes, bytes | None], str] | None = None,
                  direct: bool | None = None) -> Subscription:
        """Call `callback(msg)` on a Zenoh thread for each valid message; bad ones are counted.

        `verify(payload, attachment)` (security.py) returns a refusal reason ("" = accept); a
        refused sample is counted as rejected and never decoded.
        `direct` (default: every QoS class but BULK) runs the callback on Zenoh's receive thread
        instead of handing each sample to a Python thread of the subscription's own (one thread
        wake less per message, docs/bus.md). Such a callback must be short and must never wait on
        the bus (no query): the link's next sample waits for it. Point clouds keep the hand-off.
        """
        t = topic(subject)
        if direct is None:
            direct = t.qos is not Qos.BULK

        def on_sample(sample: zenoh.Sample) -> None:
            if direct:
                _keep_thread_state()
            payload = sample.payload.to_bytes()
            if verify is not None:
                att = sample.attachment
                why = verify(payload, None if att is None else att.to_bytes())
                if why:
                    self.stats.rejected[t.subject] += 1
                    self.stats.note_error(t.subject, "auth", why)
                    return
            self._deliver(t, payload, callback)

        handler = zenoh.handlers.Callback(on_sample, indirect=not direct)
        sub = Subscription(self.session.declare_subscriber(t.key, handler))
        self._entities.append(sub)
        return sub

    def queue(self, subject: str, maxlen: int | None = None) -> MessageQueue:
        q = MessageQueue(maxlen)
        self.subscribe(subject, q.push)
        return q

    def subscribe_raw(self, key_expr: str, callback: Callable[[str, bytes], None]) -> Subscription:
        """Undecoded samples of any key (the recorder): callback(key, payload bytes)."""

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # never raise into Zenoh's thread
                self.stats.handler_errors[key_expr] += 1

        sub = Subscription(self.session.declare_subscriber(key_expr, on_sample))
        self._entities.append(sub)
        return sub

    def subscribe_raw_channel(self, key_expr: str, capacity: int = 100_000):
        """Undecoded samples of any key, queued inside Zenoh; pull with `.try_recv()` (the recorder).

        A full channel back-pressures the transport instead of dropping (reliable streams slow
        their publishers down), and no Python callback runs per sample.
        """
        sub = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))
        self._entities.append(Subscription(sub))
        return sub

    def _deliver(self, t: Topic, payload: bytes, callback) -> None:
        try:
            msg = msgs.decode(payload, t.msg)
        except msgs.VersionError as exc:
            self.stats.version_refused[t.subject] += 1
            self.stats.rejected[t.subject] += 1
            self.stats.note_error(t.subject, "version", str(exc))
            return
        except msgs.DecodeError as exc:
            self.stats.rejected[t.subject] += 1
            self.stats.note_error(t.subject, "decode", str(exc))
            return
        self.stats.received[t.subject] += 1
        self._track_seq(t.subject, msg.header)
        try:
            callback(msg)
        except Exception as exc:
            self.stats.handler_errors[t.subject] += 1
            self.stats.note_error(t.subject, "handler", repr(exc))

    def _track_seq(self, subject: str, header) -> None:
        key = (subject, header.source)
        with self._seq_lock:
            last = self._last_seq.get(key)
            if last is not None:
                if header.seq <= last:
                    self.stats.out_of_order[subject] += 1
                    return
                if header.seq > last + 1:
                    self.stats.gaps[subject] += header.seq - last - 1
            self._last_seq[key] = header.seq

    # -- queries ---------------------------------------------------------------------------
    def serve(self, subject: str, handler: Callable[[Message], Message]) -> None:
        """Serve a query topic: handler(request) -> reply, both bus messages."""
        t = topic(subject)
        reply_cls = QUERY_REPLIES[subject]
        pub_seq = [0]

        def on_query(query: zenoh.Query) -> None:
            try:
                req = msgs.decode(query.payload.to_bytes() if query.payload is not None else b"", t.msg)
            except msgs.DecodeError as exc:
                self.stats.rejected[subject] += 1
                self.stats.note_error(subject, "decode", str(exc))
                query.reply_err(str(exc).encode())
                return
            try:
                reply = handler(req)
                if not isinstance(reply, reply_cls):
                    raise TypeError(f"handler returned {type(reply).__name__}, expected {reply_cls.__name__}")
                pub_seq[0] += 1
                reply.header.seq = pub_seq[0]
                reply.header.source = self.process
                reply.header.t_pub_ns = self.sim_time_ns()
                query.reply(t.key, msgs.encode(reply))
            except Exception as exc:
                self.stats.handler_errors[subject] += 1
                self.stats.note_error(subject, "handler", repr(exc))
                query.reply_err(repr(exc).encode())

        self._entities.append(Subscription(self.session.declare_queryable(t.key, on_query)))

    def query(self, subject: str, request: Message, timeout_s: float | None = None) -> Message | None:
        """Ask a query topic; the first valid reply, or None on timeout / error reply."""
        t = topic(subject)
        reply_cls = QUERY_REPLIES[subject]
        request.header.source = self.process
        request.header.t_pub_ns = self.sim_time_ns()
        timeout = self.cfg.query_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout
        payload = msgs.encode(request)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            answered = False
            for reply in self.session.get(t.key, payload=payload, timeout=remaining):
                answered = True
                if reply.ok is None:
                    self.last_query_error = reply.err.payload.to_bytes().decode(errors="replace")
                    continue
                try:
                    return msgs.decode(reply.ok.payload.to_bytes(), reply_cls)
                except msgs.DecodeError as exc:
                    self.stats.rejected[subject] += 1
                    self.stats.note_error(subject, "decode", str(exc))
            if answered:
                return None
            time.sleep(0.05)  # no server reachable yet (discovery still propagating): ask again

    # -- health ------------------------------------------------------------------------------
    def _on_schema_query(self, query: zenoh.Query) -> None:
        hb = self._heartbeat_msg(0)
        query.reply(key_of(f"{self.process}/schema"), msgs.encode(hb))

    def _heartbeat_msg(self, count: int) -> msgs.Heartbeat:
        hb = msgs.Heartbeat(process=self.process, count=count, state=self.state_fn(),
                            schema_digest=msgs.SCHEMA_DIGEST, software_version=SOFTWARE_VERSION,
                            rejected_messages=self.stats.total_rejected())
        hb.header.t_sample_ns = self.sim_time_ns()
        return hb

    def start_heartbeat(self, period_s: float | None = None) -> None:
        """Publish `<process>/heartbeat` from a background thread at a wall-clock period."""
        period = self.cfg.heartbeat_period_s if period_s is None else period_s
        pub = self.publisher(f"{self.process}/heartbeat")

        def loop() -> None:
            # Fixed rate (beat k due at start + k period), so the time a beat takes to build and put
            # does not stretch every period after it.
            count, start = 0, time.monotonic()
            while not self._hb_stop.wait(max(0.0, start + (count + 1) * period - time.monotonic())):
                count += 1
                try:
                    pub.put(self._heartbeat_msg(count))
                except Exception:
                    if self._closed:
                        return

        self._hb_thread = threading.Thread(target=loop, name=f"{self.process}-heartbeat", daemon=True)
        self._hb_thread.start()

    def peer_digest(self, process: str, timeout_s: float = 10.0) -> str | None:
        """The schema digest a peer process reports, or None when it does not answer in time.

        Asks again until the deadline: a peer whose session is up may not answer at once (its
        queryable is still propagating, or its interpreter is busy importing).
        """
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            for reply in self.session.get(key_of(f"{process}/schema"), timeout=min(remaining, 2.0)):
                if reply.ok is None:
                    continue
                try:
                    return msgs.decode(reply.ok.payload.to_bytes(), msgs.Heartbeat).schema_digest
                except msgs.DecodeError:
                    return None
            time.sleep(0.05)

    def check_peers(self, processes: list[str], timeout_s: float = 10.0) -> list[str]:
        """Problems that refuse arming: peers that do not answer or have another schema digest."""
        problems = []
        for p in processes:
            d = self.peer_digest(p, timeout_s)
            if d is None:
                problems.append(f"{p}: no schema digest reply within {timeout_s} s")
            elif d != msgs.SCHEMA_DIGEST:
                problems.append(f"{p}: schema digest {d} differs from ours {msgs.SCHEMA_DIGEST}")
        return problems

    def wait_for_peer(self, process: str, timeout_s: float) -> bool:
        """Wait (wall clock) until a peer's liveliness token is visible."""
        deadline = time.monotonic() + timeout_s
        key = key_of(f"{process}/alive")
        while time.monotonic() < deadline:
            if any(r.ok is not None for r in self.session.liveliness().get(key, timeout=0.5)):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=1.0)
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:
                pass
        try:
            self._token.undeclare()
            self._schema_q.undeclare()
        except Exception:
            pass
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextlib.contextmanager
def thread_scheduling(priority: int, cpus: list[int] | None = None):
    """Run the block with the calling thread at SCHED_FIFO `priority` on `cpus`, then restore it.

    Threads started inside the block (Zenoh's runtimes at the first session) keep the setting;
    `priority` 0 and no `cpus` change nothing. Raises ConfigError when the OS refuses (no
    CAP_SYS_NICE / RLIMIT_RTPRIO), rather than running quietly without it.
    """
    if priority <= 0 and not cpus:
        yield
        return
    old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    old_cpus = os.sched_getaffinity(0)
    try:
        if cpus:
            os.sched_setaffinity(0, set(cpus))
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError) as exc:
        os.sched_setaffinity(0, old_cpus)
        raise ConfigError("bus.rt_priority", f"cannot run at SCHED_FIFO {priority} on CPUs {cpus}: {exc}") from None
    try:
        yield
    finally:
        os.sched_setscheduler(0, old_policy, old_param)
        os.sched_setaffinity(0, old_cpus)


_threads_with_state: set[int] = set()


def _keep_thread_state() -> None:
    """Give the calling Zenoh thread a Python thread state that outlives the callback.

    Zenoh's threads are not Python's: each callback would otherwise create and destroy a thread
    state (and its frame stack, an mmap/munmap pair) around every message. One extra
    PyGILState_Ensure, never released, keeps it for the thread's life (a few threads per process).
    """
    tid = threading.get_ident()
    if tid not in _threads_with_state:
        ctypes.pythonapi.PyGILState_Ensure()
        _threads_with_state.add(tid)


def open_bus(cfg: BusConfig, process: str, sim_time_ns: Callable[[], int] | None = None) -> Bus:
    return Bus(cfg, process, sim_time_ns)


def free_local_endpoint(host: str = "127.0.0.1") -> str:
    """A TCP endpoint on a currently free loopback port (for tests and `rdv run`)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"
