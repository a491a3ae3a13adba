"""Per-run Zenoh credentials and the access-control policy of each process, derived from the topology.

`generate_run_credentials(run_dir, processes)` makes `<run_dir>/secrets/` (mode 0700) holding one
random password per process (`<name>.password`, 0600), the user/password dictionary every
process checks connecting peers against (`dictionary.txt`, 0600) and each process's Zenoh
`access_control` policy (`<name>.acl.json`). `ProcessCredentials.overrides()` gives the
`--set bus.*=` arguments that point a process at its files: paths only, never a password.

The policy is computed from `interfaces/topics.py`, so a topic added there is covered:
- a put (or delete) on a topic's key is accepted only from the topic's publisher (and from
  `replay`, which re-publishes recordings, as `Bus.publisher` allows);
- a reply or queryable on a query topic only from its server; liveliness tokens and schema
  replies only from the process they name; the recorder may not query services;
- truth (`plant/truth`) never reaches flight: flight's own session drops it on ingress, and
  the plant refuses flight's subscription to it and does not send it to flight;
- every process refuses to send puts on keys it does not own (a guard against its own code);
- PMC commands are also authenticated end to end: flight tags each `flight/pmc_cmd` payload
  with an HMAC-SHA256 under a per-run command key (`command.key`; only flight and the plant
  need it), carried in the Zenoh attachment, and the plant refuses an untagged, wrongly tagged
  or replayed command and counts it (`CommandAuthenticator`). This covers what the ACL cannot
  see: links the plant dialled (usrpwd names only the dialling side, and in `rdv run` the plant
  dials every other process) and a process that authenticates as another user. A put the ACL
  denies is dropped inside Zenoh, silently (only its trace log shows it).

Zenoh identifies the remote user only on connections it accepted (the usrpwd handshake
authenticates the connecting side to the listening side, not the reverse), so the policy is a
deny list per authenticated user with `default_permission: allow`, and authenticated
processes dial only their configured endpoints (gossip off, `zenoh_config`). With `tls=True`
a per-run CA and mutual-TLS certificates are made too, and the policy names peers by
certificate common name, which both ends of every link know. docs/security.md discusses what
this does and does not protect against, and how to run across machines.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import os
import secrets
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from interfaces import msgs
from interfaces.topics import PROCESSES, TOPICS, Topic, key_of

SECRETS_DIR = "secrets"
DICTIONARY = "dictionary.txt"
REPUBLISHER = "replay"   # may put any pubsub topic (offline re-publication of a recording)
SUBSCRIBE_ONLY = ("recorder",)

# Who may ask each query service; a query topic not listed may be asked by every process
# except the subscribe-only ones.
QUERY_CLIENTS: dict[str, tuple[str, ...]] = {"ground/ucbound": ("flight",)}
# Streams a process must never receive (evaluation-only data).
WITHHELD: dict[str, tuple[str, ...]] = {"plant/truth": ("flight",)}
COMMAND_KEY = "command.key"  # per-run PMC command key (hex), in the secrets directory
TAG_BYTES = 32  # HMAC-SHA256


# -- who may do what (the topology as rules) ----------------------------------------------------
def may_put(process: str, t: Topic) -> bool:
    return t.kind == "pubsub" and (t.publisher == process or process == REPUBLISHER)


def may_serve(process: str, t: Topic) -> bool:
    return t.kind == "query" and t.publisher == process


def may_query(process: str, t: Topic) -> bool:
    if t.kind != "query":
        return False
    clients = QUERY_CLIENTS.get(t.subject)
    return process in clients if clients is not None else process not in SUBSCRIBE_ONLY


def may_receive(process: str, t: Topic) -> bool:
    return process not in WITHHELD.get(t.subject, ())


def _rule(rule_id: str, messages: list[str], flows: list[str], keys: list[str]) -> dict:
    return {"id": rule_id, "messages": messages, "flows": flows, "permission": "deny", "key_exprs": sorted(set(keys))}


def acl_policy(process: str, topics: dict[str, Topic] | None = None,
               users: tuple[str, ...] = PROCESSES, identity: str = "usernames") -> dict:
    """The Zenoh `access_control` section of `process`'s session (JSON-ready dict).

    Rules are applied by this session to messages it exchanges with each remote process,
    named by its usrpwd user (`identity="usernames"`, known only on links the remote opened)
    or by its TLS certificate's common name (`"cert_common_names"`, known on both ends).
    """
    if identity not in ("usernames", "cert_common_names"):
        raise ValueError(f"identity must be usernames or cert_common_names, not {identity!r}")
    topics = TOPICS if topics is None else topics
    tlist = list(topics.values())
    # Zenoh 1.10 takes the first subject that allows a message, so with `default_permission:
    # allow` a deny holds only if the link matches no other subject: one subject per user, no
    # wildcard subject, and this process's own restraints repeated in every user's policy.
    subjects = [{"id": f"user:{u}", identity: [u]} for u in users]
    own = []
    keys = [t.key for t in tlist if not may_receive(process, t)]
    if keys:
        own.append(_rule("self:withheld-in", ["put"], ["ingress"], keys))
    keys = [t.key for t in tlist if not may_put(process, t)]
    if keys:
        own.append(_rule("self:foreign-puts-out", ["put", "delete"], ["egress"], keys))
    rules: list[dict] = list(own)
    policies: list[dict] = []

    for u in users:
        mine: list[dict] = []
        keys = [t.key for t in tlist if not may_put(u, t)]   # nobody puts on a query topic's key
        if keys:
            mine.append(_rule(f"{u}:foreign-puts", ["put", "delete"], ["ingress"], keys))
        keys = [t.key for t in tlist if t.kind == "query" and not may_serve(u, t)]
        keys += [key_of(f"{p}/schema") for p in users if p != u]
        mine.append(_rule(f"{u}:foreign-services", ["declare_queryable", "reply"], ["ingress"], keys))
        mine.append(_rule(f"{u}:foreign-tokens", ["liveliness_token"], ["ingress"],
                          [key_of(f"{p}/alive") for p in users if p != u]))
        keys = [t.key for t in tlist if t.kind == "query" and not may_query(u, t)]
        if keys:
            mine.append(_rule(f"{u}:queries", ["query"], ["ingress"], keys))
        # What this user must never receive: refuse its subscription and do not send it.
        keys = [t.key for t in tlist if not may_receive(u, t)]
        if keys and u != process:
            mine.append(_rule(f"{u}:withheld-out", ["put"], ["egress"], keys))
            mine.append(_rule(f"{u}:withheld-sub", ["declare_subscriber"], ["ingress"], keys))
        rules += mine
        policies.append({"id": f"deny:{u}", "rules": [r["id"] for r in own + mine], "subjects": [f"user:{u}"]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
            "policies": policies}


# -- files --------------------------------------------------------------------------------------
def write_private(path: Path, text: str) -> None:
    """Create `path` with mode 0600 from the start (no window where it is world-readable)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
    finally:
        os.close(fd)


@dataclass(frozen=True)
class ProcessCredentials:
    user: str
    password_file: Path
    dictionary_file: Path
    acl_file: Path
    tls: tuple[Path, Path, Path] | None = None   # (CA certificate, certificate, private key)

    def bus_fields(self) -> dict:
        """BusConfig keyword arguments pointing at these files (paths, never a secret)."""
        out = {"user": self.user, "password_file": str(self.password_file),
               "auth_dictionary_file": str(self.dictionary_file), "acl_file": str(self.acl_file)}
        if self.tls:
            out.update(tls_root_ca=str(self.tls[0]), tls_certificate=str(self.tls[1]),
                       tls_private_key=str(self.tls[2]))
        return out

    def overrides(self) -> list[str]:
        """The same as `--set bus.<field>=<path>` values for a process's command line."""
        return [f"bus.{k}={v}" for k, v in self.bus_fields().items()]


@dataclass(frozen=True)
class RunCredentials:
    directory: Path
    processes: dict[str, ProcessCredentials]

    def __getitem__(self, name: str) -> ProcessCredentials:
        return self.processes[name]

    def remove_secrets(self) -> None:
        """Delete the passwords, the dictionary, the command key and private keys once the run is over."""
        (self.directory / COMMAND_KEY).unlink(missing_ok=True)
        for c in self.processes.values():
            c.password_file.unlink(missing_ok=True)
            c.dictionary_file.unlink(missing_ok=True)
            if c.tls:
                c.tls[2].unlink(missing_ok=True)
        (self.directory / "ca.key").unlink(missing_ok=True)


def _openssl(*args: str) -> None:
    # umask 077: private keys are never readable by others, not even for an instant
    subprocess.run(["openssl", *args], check=True, capture_output=True, preexec_fn=lambda: os.umask(0o077))


def make_tls_material(d: Path, processes, hosts=("127.0.0.1", "localhost")) -> dict[str, tuple[Path, Path, Path]]:
    """A per-run CA and one certificate per process (CN = process name, SANs = `hosts`), via openssl.

    For several machines, `hosts` must list every address or name the peers dial.
    """
    if shutil.which("openssl") is None:
        raise RuntimeError("TLS material needs the openssl command")
    ca_key, ca = d / "ca.key", d / "ca.pem"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-days", "2",
             "-keyout", str(ca_key), "-out", str(ca), "-subj", "/CN=rdv-run-ca")
    san = ",".join(f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}" for h in hosts)
    out = {}
    for p in processes:
        key, csr, cert, ext = d / f"{p}.key", d / f"{p}.csr", d / f"{p}.pem", d / f"{p}.ext"
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout", str(key),
                 "-out", str(csr), "-subj", f"/CN={p}")
        write_private(ext, f"subjectAltName={san}\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n"
                           "extendedKeyUsage=serverAuth,clientAuth\n")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key), "-set_serial",
                 str(secrets.randbits(63)), "-days", "2", "-out", str(cert), "-extfile", str(ext))
        csr.unlink()
        ext.unlink()
        out[p] = (ca, cert, key)
    return out


def generate_run_credentials(run_dir: str | Path, processes=PROCESSES,
                             topics: dict[str, Topic] | None = None, tls: bool = False,
                             hosts=("127.0.0.1", "localhost")) -> RunCredentials:
    """Fresh random passwords and policies for `processes` under `<run_dir>/secrets` (0700).

    `tls`: also a per-run CA and mutual-TLS certificates, and policies that name peers by
    certificate common name (then both ends of every link know who the other is).
    """
    unknown = sorted(set(processes) - set(PROCESSES))
    if unknown:
        raise ValueError(f"unknown process {unknown}; known: {list(PROCESSES)}")
    d = Path(run_dir) / SECRETS_DIR
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    passwords = {p: secrets.token_urlsafe(32) for p in processes}
    dictionary = d / DICTIONARY
    write_private(dictionary, "".join(f"{p}:{pw}\n" for p, pw in passwords.items()))
    certs = make_tls_material(d, processes, hosts) if tls else {}
    # Across machines, copy command.key only to flight's and the plant's (docs/security.md).
    write_private(d / COMMAND_KEY, secrets.token_hex(32) + "\n")
    out = {}
    for p, pw in passwords.items():
        pw_file = d / f"{p}.password"
        write_private(pw_file, pw + "\n")
        acl_file = d / f"{p}.acl.json"
        policy = acl_policy(p, topics, identity="cert_common_names" if tls else "usernames")
        write_private(acl_file, json.dumps(policy, indent=1))
        out[p] = ProcessCredentials(p, pw_file, dictionary, acl_file, certs.get(p))
    return RunCredentials(d, out)


# -- PMC command authentication -------------------------------------------------------------------
def command_key_path(bus_cfg) -> Path | None:
    """The run's command key next to this process's password file (authenticated runs only)."""
    if not getattr(bus_cfg, "user", "") or not getattr(bus_cfg, "password_file", ""):
        return None
    return Path(bus_cfg.password_file).parent / COMMAND_KEY


def load_command_key(path: Path) -> bytes:
    """The key bytes; the file must be private (0600), like the passwords."""
    from interfaces.bus import BusConfig

    BusConfig._check_private_file(f"command key {path.name}", str(path))
    key = bytes.fromhex(path.read_text().strip())
    if len(key) < 16:
        raise ValueError(f"{path}: command key shorter than 128 bits")
    return key


class CommandAuthenticator:
    """HMAC-SHA256 tags of command payloads, and the receiver's check.

    Inputs: the encoded payload (bus envelope + protobuf, so the tag covers source, seq and
    times) and the Zenoh attachment. `check` refuses a payload without a tag or with a wrong
    one; `accept_seq` refuses a correctly tagged command that is not newer than the last one
    accepted from its source (a replay). Refusals are counted per reason (thread safe)."""

    def __init__(self, key: bytes):
        self._key = bytes(key)
        self._lock = threading.Lock()
        self._last_seq: dict[str, int] = {}
        self.refused: dict[str, int] = {"untagged": 0, "bad_tag": 0, "replayed": 0}
        self.accepted = 0

    @classmethod
    def for_bus(cls, bus_cfg) -> CommandAuthenticator | None:
        """From the run's command key (None when the run is not authenticated or has no key)."""
        path = command_key_path(bus_cfg)
        if path is None or not path.exists():
            return None
        return cls(load_command_key(path))

    def tag(self, payload: bytes) -> bytes:
        return hmac.new(self._key, payload, hashlib.sha256).digest()

    def check(self, payload: bytes, attachment: bytes | None) -> str:
        """"" if the tag is right, else the refusal reason (counted)."""
        if not attachment:
            return self._refuse("untagged", "command without an authentication tag")
        if len(attachment) != TAG_BYTES or not hmac.compare_digest(attachment, self.tag(payload)):
            return self._refuse("bad_tag", "command with a wrong authentication tag")
        return ""

    def accept_seq(self, source: str, seq: int) -> str:
        """"" and remembered if `seq` is newer than the last accepted from `source`, else refused."""
        with self._lock:
            last = self._last_seq.get(source, 0)
            if seq <= last:
                self.refused["replayed"] += 1
                return f"replayed command (seq {seq} <= {last} already accepted)"
            self._last_seq[source] = seq
            self.accepted += 1
            return ""

    def refused_total(self) -> int:
        with self._lock:
            return sum(self.refused.values())

    def _refuse(self, kind: str, why: str) -> str:
        with self._lock:
            self.refused[kind] += 1
        return why


# -- latency with and without authentication + ACL ----------------------------------------------
def _role_sender(ep: str, n: int, rate_hz: float, fields: str) -> None:
    from interfaces.bus import BusConfig, open_bus

    bus = open_bus(BusConfig(connect=[ep], **json.loads(fields)), "flight")
    pub = bus.publisher("flight/tick_ack")
    time.sleep(1.0)
    period = 1.0 / rate_hz
    next_t = time.monotonic()
    for i in range(1, n + 1):
        next_t += period
        while time.monotonic() < next_t:
            pass
        pub.put(msgs.TickAck(tick=i, t_ns=time.monotonic_ns()), t_pub_ns=i)
    time.sleep(0.5)
    bus.close()


MODES = ("insecure", "usrpwd_acl", "tls_usrpwd_acl")


def measure_latency(mode: str, n: int = 2000, rate_hz: float = 500.0) -> dict:
    """One-way `flight/tick_ack` latency between two OS processes (shared CLOCK_MONOTONIC)."""
    import tempfile

    import numpy as np

    from interfaces.bus import BusConfig, free_local_endpoint, open_bus

    with tempfile.TemporaryDirectory() as tmp:
        creds = generate_run_credentials(tmp, ("flight", "ground"), tls=mode.startswith("tls")) \
            if mode != "insecure" else None
        ep = free_local_endpoint()
        if mode.startswith("tls"):
            ep = ep.replace("tcp/", "tls/")
        bus = open_bus(BusConfig(listen=[ep], **(creds["ground"].bus_fields() if creds else {})), "ground")
        lat: list[int] = []
        bus.subscribe("flight/tick_ack", lambda m: lat.append(time.monotonic_ns() - m.t_ns))
        fields = json.dumps(creds["flight"].bus_fields() if creds else {})
        proc = subprocess.Popen([sys.executable, "-m", "interfaces.security", "--role-sender", ep,
                                 str(n), str(rate_hz), fields])
        try:
            proc.wait(timeout=n / rate_hz + 30)
        finally:
            if proc.poll() is None:
                proc.kill()
            bus.close()
    us = np.array(lat) / 1e3
    return {"mode": mode, "received": len(lat), "sent": n,
            "latency_us_median": float(np.median(us)) if len(us) else None,
            "latency_us_p99": float(np.percentile(us, 99)) if len(us) else None}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m interfaces.security", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", metavar="PROCESS", help="print the ACL policy of a process")
    parser.add_argument("--bench", action="store_true", help="control latency: insecure, usrpwd+ACL, mTLS+usrpwd+ACL")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--generate", metavar="DIR", help="write credentials for --processes under DIR/secrets")
    parser.add_argument("--processes", default="recorder,ground,flight,plant", help="comma-separated")
    parser.add_argument("--tls", action="store_true", help="with --generate: also a CA and mTLS certificates")
    parser.add_argument("--hosts", default="127.0.0.1,localhost",
                        help="with --tls: addresses/names peers dial, put in every certificate")
    parser.add_argument("--role-sender", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role_sender:
        ep, n, rate, fields = args.role_sender
        _role_sender(ep, int(n), float(rate), fields)
        return 0
    if args.generate:
        names = tuple(n.strip() for n in args.processes.split(",") if n.strip())
        creds = generate_run_credentials(args.generate, names, tls=args.tls,
                                         hosts=tuple(h.strip() for h in args.hosts.split(",") if h.strip()))
        for name, c in creds.processes.items():
            print(name + ": " + " ".join(f"--set {o}" for o in c.overrides()))
        return 0
    if args.policy:
        print(json.dumps(acl_policy(args.policy), indent=1))
        return 0
    if args.bench:
        n = 1000 if args.quick else 5000
        rows = [measure_latency(mode, n) for _ in range(2) for mode in MODES]  # interleaved against load drift
        for r in rows:
            print(json.dumps(r))
        out: dict = {"control_msgs": n, "rate_hz": 500.0}
        for mode in MODES:
            mine = [r for r in rows if r["mode"] == mode]
            out[f"{mode}_latency_us_median"] = min(r["latency_us_median"] or float("inf") for r in mine)
            out[f"{mode}_latency_us_p99"] = min(r["latency_us_p99"] or float("inf") for r in mine)
            out[f"{mode}_drops"] = sum(r["sent"] - r["received"] for r in mine)
        print(json.dumps(out))
        return 0
    parser.print_help()
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
