"""Authentication and access control over real Zenoh between OS processes on loopback.

Each party is a `sys.executable -c ROLE` process that opens a Bus with the credentials and
policy `interfaces.security` generated, subscribes and publishes for a fixed wall time and
prints what it received as JSON. A listening party prints READY first, so the others never
dial a port that is not open yet.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from interfaces.bus import BusConfig, free_local_endpoint
from interfaces.config import ConfigError
from interfaces.security import (
    COMMAND_KEY,
    DICTIONARY,
    SECRETS_DIR,
    acl_policy,
    generate_run_credentials,
    may_put,
    may_receive,
    write_private,
)
from interfaces.topics import PROCESSES, TOPICS, Qos, Topic

REPO = Path(__file__).resolve().parents[2]

ROLE = r'''
import json, sys, time, collections
from interfaces import msgs
from interfaces.bus import BusConfig, open_bus
from interfaces.topics import topic

a = json.loads(sys.argv[1])
bus = open_bus(BusConfig(**a["bus"]), a["process"])
got = collections.Counter()
by_source = collections.Counter()

def on(subject):
    def cb(m):
        got[subject] += 1
        by_source[f"{subject}:{m.header.source}"] += 1
    return cb

for s in a.get("subscribe", []):
    bus.subscribe(s, on(s))
auth = None
if a.get("verify") or a.get("sign"):
    from interfaces.security import CommandAuthenticator
    auth = CommandAuthenticator.for_bus(bus.cfg)
    assert auth is not None, "no command key"
for s in a.get("verify", []):   # as the plant does: the tag first, then no replays
    def verified(cb):
        return lambda m: None if auth.accept_seq(m.header.source, m.header.seq) else cb(m)
    bus.subscribe(s, verified(on(s)), verify=auth.check)
for k in a.get("raw_subscribe", []):
    bus.subscribe_raw(k, lambda key, payload: got.update([f"raw:{key}"]))
captured, replays = [], {}
for s in a.get("replay", []):   # capture tagged samples as they are (payload + attachment), put them again later
    k = topic(s).key
    bus.session.declare_subscriber(k, lambda smp: captured.append(
        (smp.payload.to_bytes(), None if smp.attachment is None else smp.attachment.to_bytes())))
    replays[s] = bus.session.declare_publisher(k)
pubs = {s: bus.publisher(s) for s in a.get("publish", [])}
if a.get("sign"):
    for p in pubs.values():
        p.signer = auth.tag
raws = {s: bus.raw_publisher(topic(s).key) for s in a.get("raw_publish", [])}
print("READY", flush=True)

def npeers():
    return len(list(bus.session.info.peers_zid()))

deadline = time.monotonic() + 20.0
while npeers() < a.get("wait_peers", 0) and time.monotonic() < deadline:   # everyone expected is connected
    time.sleep(0.02)
time.sleep(a.get("start_delay_s", 0.3))   # declarations propagate
peers = npeers()
sent = collections.Counter()
t_end = time.monotonic() + a.get("duration_s", 1.0)
i = 0
while time.monotonic() < t_end and (pubs or raws or replays):
    i += 1
    for s, p in replays.items():
        if len(captured) > 10:   # an old one, long since applied
            payload, att = captured.pop(0)
            p.put(payload, attachment=att)
            sent[s] += 1
    for s, p in pubs.items():
        p.put(topic(s).msg())
        sent[s] += 1
    for s, p in raws.items():
        m = topic(s).msg()
        m.header.seq, m.header.source = i, a["process"] + "-raw"
        p.put(msgs.encode(m))
        sent[s] += 1
    time.sleep(0.02)
if a.get("until_alone"):   # a listener: stay until the publishers have gone (duration_s bounds it)
    while time.monotonic() < t_end and npeers() > 0:
        time.sleep(0.02)
elif not (pubs or raws or replays):
    time.sleep(max(0.0, t_end - time.monotonic()))
time.sleep(a.get("tail_s", 0.3))
print("RESULT " + json.dumps({"got": got, "by_source": by_source, "sent": sent, "peers": peers,
                              "rejected": bus.stats.total_rejected(),
                              "refused": auth.refused if auth else {}}), flush=True)
bus.close()
'''


class Party:
    """One role process; `result()` waits for its JSON line."""

    def __init__(self, process: str, bus: dict, env: dict | None = None, **role):
        args = json.dumps({"process": process, "bus": bus, **role})
        self.name = process
        self.p = subprocess.Popen([sys.executable, "-c", ROLE, args], cwd=str(REPO), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=dict(os.environ, **(env or {})))
        self.stderr = self.stdout = ""

    def wait_ready(self, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            line = self.p.stdout.readline()
            if line.startswith("READY"):
                return
            if not line and self.p.poll() is not None:
                break
        raise AssertionError(f"{self.name} not ready: {self.p.stderr.read()[-2000:]}")

    def result(self, timeout_s: float = 30.0) -> dict:
        out, self.stderr = self.p.communicate(timeout=timeout_s)
        self.stdout = out
        for line in out.splitlines():
            if line.startswith("RESULT "):
                return json.loads(line[len("RESULT "):])
        raise AssertionError(f"{self.name} gave no result (rc {self.p.returncode}): {self.stderr[-2000:]}")

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(timeout=5)


def _bus(creds, name: str, listen: str | None = None, connect: list[str] | None = None, **extra) -> dict:
    d = dict(listen=[listen] if listen else [], connect=list(connect or []))
    if creds is not None:
        d.update(creds[name].bus_fields())
    d.update(extra)
    return d


def _run(parties_first: list[Party], start_others) -> list[dict]:
    """Start listeners (wait READY), then the others; gather every result; kill all in any case."""
    everyone = list(parties_first)
    try:
        for p in parties_first:
            p.wait_ready()
        everyone += start_others()
        return [p.result() for p in everyone]
    finally:
        for p in everyone:
            p.kill()


@pytest.fixture()
def creds(tmp_path):
    return generate_run_credentials(tmp_path, ("plant", "flight", "ground", "recorder"))


# -- files and policy (no processes) --------------------------------------------------------
def test_generated_files_are_private_and_passwords_random(tmp_path):
    a = generate_run_credentials(tmp_path / "a", ("plant", "flight"))
    b = generate_run_credentials(tmp_path / "b", ("plant", "flight"))
    d = tmp_path / "a" / SECRETS_DIR
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    files = sorted(d.iterdir())
    assert {f.name for f in files} == {DICTIONARY, "plant.password", "flight.password", "plant.acl.json",
                                       "flight.acl.json", COMMAND_KEY}
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    pw = {p: a[p].password_file.read_text().strip() for p in ("plant", "flight")}
    assert len(pw["plant"]) >= 40 and pw["plant"] != pw["flight"]
    assert pw["plant"] != b["plant"].password_file.read_text().strip()
    lines = sorted((d / DICTIONARY).read_text().split())
    assert lines == sorted(f"{p}:{w}" for p, w in pw.items())
    # the command-line overrides carry paths, never a password
    for p in ("plant", "flight"):
        assert not any(pw[p] in o for o in a[p].overrides())


def test_private_file_written_0600_even_with_permissive_umask(tmp_path):
    old = os.umask(0)
    try:
        write_private(tmp_path / "x", "secret")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "x").stat().st_mode) == 0o600


def test_bus_config_refuses_readable_secret_and_scouting(creds, tmp_path):
    f = creds["flight"].bus_fields()
    BusConfig(**f).validate()
    loose = tmp_path / "loose.password"
    loose.write_text("pw\n")
    os.chmod(loose, 0o644)
    with pytest.raises(ConfigError, match="bus.password_file"):
        BusConfig(**dict(f, password_file=str(loose))).validate()
    with pytest.raises(ConfigError, match="bus.multicast_scouting"):
        BusConfig(**f, multicast_scouting=True).validate()
    with pytest.raises(ConfigError, match="bus.auth_dictionary_file"):
        BusConfig(**dict(f, auth_dictionary_file=str(tmp_path / "missing"))).validate()


def _denied(policy: dict, user: str, message: str, flow: str, key: str) -> bool:
    """Evaluate a generated policy the way Zenoh does for exact keys (deny beats default allow)."""
    subject_ids = {s["id"] for s in policy["subjects"] if user in s["usernames"]}
    assert len(subject_ids) == 1   # Zenoh lets the first allowing subject win: one subject per link
    rules = {r["id"]: r for r in policy["rules"]}
    for pol in policy["policies"]:
        if not subject_ids & set(pol["subjects"]):
            continue
        for rid in pol["rules"]:
            r = rules[rid]
            if message in r["messages"] and flow in r["flows"] and key in r["key_exprs"]:
                return True
    return policy["default_permission"] == "deny"


def _check_coverage(topics: dict[str, Topic]) -> None:
    for receiver in PROCESSES:
        policy = acl_policy(receiver, topics)
        for t in topics.values():
            for sender in PROCESSES:
                if sender == receiver:
                    continue
                expected = not may_put(sender, t) or not may_receive(receiver, t)
                assert _denied(policy, sender, "put", "ingress", t.key) == expected, (receiver, sender, t)
                if t.kind == "query":
                    assert _denied(policy, sender, "reply", "ingress", t.key) == (sender != t.publisher)
                if receiver == t.publisher and not may_receive(sender, t):
                    assert _denied(policy, sender, "put", "egress", t.key)
                    assert _denied(policy, sender, "declare_subscriber", "ingress", t.key)
            # a process refuses to send what it does not own, and to take in what it must not see
            for peer in PROCESSES:
                assert _denied(policy, peer, "put", "egress", t.key) == (
                    not may_put(receiver, t) or (peer != receiver and not may_receive(peer, t)))
            assert _denied(policy, "plant", "put", "ingress", t.key) == (
                not may_put("plant", t) or not may_receive(receiver, t))
        usernames = [u for s in policy["subjects"] for u in s["usernames"]]
        assert sorted(usernames) == sorted(PROCESSES) and all(len(s["usernames"]) == 1 for s in policy["subjects"])


def test_policy_covers_every_topic():
    _check_coverage(TOPICS)
    pmc = TOPICS["flight/pmc_cmd"].key
    plant = acl_policy("plant")
    assert not _denied(plant, "flight", "put", "ingress", pmc)
    for other in ("ground", "recorder", "plant"):
        assert _denied(plant, other, "put", "ingress", pmc)
    assert _denied(acl_policy("flight"), "plant", "put", "ingress", TOPICS["plant/truth"].key)
    assert not _denied(acl_policy("ground"), "recorder", "put", "ingress", TOPICS["recorder/heartbeat"].key)
    assert _denied(acl_policy("ground"), "recorder", "query", "ingress", TOPICS["ground/ucbound"].key)


def test_a_topic_added_to_the_topology_is_covered():
    from interfaces import msgs

    extra = Topic("ground/new_stream", msgs.Event, Qos.TELEMETRY, "ground", "added later")
    topics = dict(TOPICS, **{extra.subject: extra})
    _check_coverage(topics)
    assert _denied(acl_policy("plant", topics), "flight", "put", "ingress", extra.key)
    assert _denied(acl_policy("flight", topics), "plant", "put", "egress", extra.key)


# -- real processes ---------------------------------------------------------------------------
# Publishers start when the peers they expect are connected (`wait_peers`); listeners stay
# until everyone has left (`until_alone`, bounded by `duration_s`), so no fixed start-up guess.
def listen(peers: int = 1) -> dict:
    return dict(until_alone=True, wait_peers=peers, duration_s=15.0)


def test_wrong_password_sees_nothing_and_reaches_no_one(creds, tmp_path):
    ep = free_local_endpoint()
    wrong = tmp_path / "wrong.password"
    write_private(wrong, "not-the-password\n")
    plant = Party("plant", _bus(creds, "plant", listen=ep), subscribe=["flight/pmc_cmd"], publish=["plant/imu"],
                  wait_peers=1, duration_s=2.0)

    def others():
        return [
            Party("flight", _bus(creds, "flight", connect=[ep], password_file=str(wrong)),
                  subscribe=["plant/imu"], raw_publish=["flight/pmc_cmd"], duration_s=2.0),
            Party("flight", _bus(creds, "flight", connect=[ep]), subscribe=["plant/imu"],
                  publish=["flight/pmc_cmd"], wait_peers=1, duration_s=1.5),
            Party("ground", _bus(None, "ground", connect=[ep]), subscribe=["plant/imu"],   # no credentials
                  raw_publish=["flight/pmc_cmd"], duration_s=2.0),
        ]

    p, bad, good, anon = _run([plant], others)
    assert bad["peers"] == 0 and bad["got"] == {}
    assert anon["peers"] == 0 and anon["got"] == {}
    assert "flight/pmc_cmd:ground-raw" not in p["by_source"]
    assert good["got"].get("plant/imu", 0) > 10           # the same setup with the right password works
    assert p["by_source"].get("flight/pmc_cmd:flight", 0) > 10
    assert "flight/pmc_cmd:flight-raw" not in p["by_source"]


@pytest.mark.parametrize("plant_dials", [False, True], ids=["intruder-dials-plant", "plant-dials-flight"])
def test_valid_user_without_permission_cannot_command_the_chaser(creds, plant_dials):
    """Ground's credentials are valid, but only flight may put PMC commands.

    In `rdv run` the plant dials flight (the plant cannot name the user of a link it opened,
    so flight's commands are let through by default there); the intruder dials the plant.
    """
    ep_plant, ep_flight = free_local_endpoint(), free_local_endpoint()
    flight = Party("flight", _bus(creds, "flight", listen=ep_flight), publish=["flight/pmc_cmd"],
                   wait_peers=2 if plant_dials else 1, duration_s=1.5)
    plant = Party("plant", _bus(creds, "plant", listen=ep_plant, connect=[ep_flight] if plant_dials else []),
                  subscribe=["flight/pmc_cmd"], **listen(2))

    def others():
        # an intruder does not load our policy for itself: only the receivers' sessions stop it
        intruder = Party("ground", _bus(creds, "ground", connect=[ep_plant, ep_flight], acl_file=""),
                         raw_publish=["flight/pmc_cmd"], wait_peers=2, duration_s=1.5)
        if plant_dials:
            return [intruder]
        return [intruder, Party("flight", _bus(creds, "flight", connect=[ep_plant]), publish=["flight/pmc_cmd"],
                                wait_peers=1, duration_s=1.5)]

    results = _run([flight, plant], others)
    p, intruder = results[1], results[2]
    assert intruder["sent"]["flight/pmc_cmd"] > 20 and intruder["peers"] == 2   # it is connected and sending
    assert p["by_source"].get("flight/pmc_cmd:flight", 0) > 20                   # the real commands arrive
    assert "flight/pmc_cmd:ground-raw" not in p["by_source"]                     # the intruder's never do


@pytest.mark.parametrize("flight_dials", [True, False], ids=["flight-dials-plant", "plant-dials-flight"])
def test_flight_never_receives_truth(creds, flight_dials):
    ep_plant, ep_flight = free_local_endpoint(), free_local_endpoint()
    flight_kw = dict(subscribe=["plant/truth", "plant/imu"], raw_subscribe=["rdv/@v1/plant/**"], **listen())
    listeners = []
    if not flight_dials:   # rdv run's direction: the plant dials flight, flight's own session drops truth
        listeners.append(Party("flight", _bus(creds, "flight", listen=ep_flight), **flight_kw))
    listeners.append(Party("plant", _bus(creds, "plant", listen=ep_plant, connect=[] if flight_dials else [ep_flight]),
                           publish=["plant/truth", "plant/imu"], wait_peers=3 if flight_dials else 2, duration_s=1.2))

    def others():
        out = [Party("recorder", _bus(creds, "recorder", connect=[ep_plant]), raw_subscribe=["rdv/@v1/**"], **listen())]
        if flight_dials:
            out.append(Party("flight", _bus(creds, "flight", connect=[ep_plant]), **flight_kw))
            # flight's credentials without flight's own policy: the plant alone must withhold truth
            out.append(Party("flight", _bus(creds, "flight", connect=[ep_plant], acl_file=""), **flight_kw))
        return out

    results = _run(listeners, others)
    if flight_dials:
        rec, flights = results[1], results[2:]
    else:
        rec, flights = results[2], [results[0]]
    assert rec["got"]["raw:" + TOPICS["plant/truth"].key] > 20          # truth is published and recorded
    assert len(flights) == (2 if flight_dials else 1)
    for f in flights:
        assert f["got"]["plant/imu"] > 20                              # flight is connected and gets sensors
        assert f["got"]["raw:" + TOPICS["plant/imu"].key] > 20
        assert "plant/truth" not in f["got"], flights
        assert "raw:" + TOPICS["plant/truth"].key not in f["got"]


def test_denied_attempts_are_visible_only_in_zenoh_trace_log(creds):
    """Zenoh drops a denied put silently; the plant's application never sees it. With
    `bus.acl_trace_log` the session's log (Zenoh writes it to stdout) names each denied message."""
    ep = free_local_endpoint()
    plant = Party("plant", _bus(creds, "plant", listen=ep, acl_trace_log=True), subscribe=["flight/pmc_cmd"],
                  **listen(1))
    p, _ = _run([plant], lambda: [Party("ground", _bus(creds, "ground", connect=[ep], acl_file=""),
                                        raw_publish=["flight/pmc_cmd"], wait_peers=1, duration_s=1.0)])
    assert p["got"] == {}
    denied = [ln for ln in plant.stdout.splitlines()
              if "unauthorized" in ln and "Put (ingress)" in ln and TOPICS["flight/pmc_cmd"].key in ln]
    assert len(denied) > 10, plant.stdout[-3000:]


def test_schema_and_liveliness_still_work_under_acl(creds):
    """The tokens and schema queries every process relies on pass the policy between the right users."""
    ep = free_local_endpoint()
    script = r'''
import json, sys
from interfaces.bus import BusConfig, open_bus
a = json.loads(sys.argv[1])
bus = open_bus(BusConfig(**a["bus"]), "plant")
print(json.dumps({"alive": bus.wait_for_peer("flight", 10.0), "problems": bus.check_peers(["flight"])}), flush=True)
bus.close()
'''
    flight = Party("flight", _bus(creds, "flight", listen=ep), duration_s=6.0)
    try:
        flight.wait_ready()
        out = subprocess.run([sys.executable, "-c", script, json.dumps({"bus": _bus(creds, "plant", connect=[ep])})],
                             cwd=str(REPO), capture_output=True, text=True, timeout=30)
    finally:
        flight.kill()
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r == {"alive": True, "problems": []}


def test_rdv_run_passes_paths_not_passwords(tmp_path):
    from interfaces.launch import _command, secure_extra
    from interfaces.scenario import DEFAULT_SCENARIO, load_scenario

    creds, extra = secure_extra(tmp_path, ("recorder", "flight", "plant"), {"flight": ["--x"]})
    assert set(extra) == {"recorder", "flight", "plant"} and extra["flight"][0] == "--x"
    for name in ("recorder", "flight", "plant"):
        argv = _command(name, str(DEFAULT_SCENARIO), [], "tcp/127.0.0.1:1", [], tmp_path, extra)
        password = creds[name].password_file.read_text().strip()
        assert not any(password in a for a in argv)
        sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
        bus = load_scenario(DEFAULT_SCENARIO, sets).common.bus
        bus.validate()
        assert bus.user == name and Path(bus.acl_file) == creds[name].acl_file
    creds.remove_secrets()
    left = {f.name for f in (tmp_path / SECRETS_DIR).iterdir()}
    assert left == {"recorder.acl.json", "flight.acl.json", "plant.acl.json"}


# -- mutual TLS (certificates from a per-run CA made with openssl) ----------------------------
def _tls_ep() -> str:
    return free_local_endpoint().replace("tcp/", "tls/")


@pytest.fixture()
def tls_creds(tmp_path):
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed")
    return generate_run_credentials(tmp_path / "tls", ("plant", "flight", "ground"), tls=True)


def test_tls_names_the_peer_also_on_links_we_dialled(tls_creds):
    """With certificates the plant knows who is on a link it opened itself, so even an intruder
    the plant dials (valid ground certificate) cannot command the Chaser."""
    ep_flight, ep_ground, ep_plant = _tls_ep(), _tls_ep(), _tls_ep()
    flight = Party("flight", _bus(tls_creds, "flight", listen=ep_flight), publish=["flight/pmc_cmd"],
                   wait_peers=1, duration_s=1.5)
    intruder = Party("ground", _bus(tls_creds, "ground", listen=ep_ground, acl_file=""), raw_publish=["flight/pmc_cmd"],
                     wait_peers=1, duration_s=1.5)
    results = _run([flight, intruder], lambda: [
        Party("plant", _bus(tls_creds, "plant", listen=ep_plant, connect=[ep_flight, ep_ground]),
              subscribe=["flight/pmc_cmd"], **listen(2))])
    p = results[2]
    assert p["peers"] == 2
    assert p["by_source"].get("flight/pmc_cmd:flight", 0) > 20
    assert "flight/pmc_cmd:ground-raw" not in p["by_source"]
    policy = json.loads(tls_creds["plant"].acl_file.read_text())
    assert all(set(s) == {"id", "cert_common_names"} for s in policy["subjects"])


def test_usrpwd_alone_cannot_name_a_peer_we_dialled(creds):
    """The limitation the TLS test above removes, kept as a characterisation of Zenoh 1.10: a
    link the plant opened carries no user name, so the deny rules do not apply to it. This is
    why authenticated sessions dial only their configured endpoints (gossip off)."""
    ep = free_local_endpoint()
    intruder = Party("ground", _bus(creds, "ground", listen=ep, acl_file=""), raw_publish=["flight/pmc_cmd"],
                     wait_peers=1, duration_s=1.5)
    _, p = _run([intruder], lambda: [Party("plant", _bus(creds, "plant", connect=[ep]), subscribe=["flight/pmc_cmd"],
                                           **listen(1))])
    assert p["peers"] == 1 and p["by_source"].get("flight/pmc_cmd:ground-raw", 0) > 20


def test_command_authentication_refuses_and_counts_what_the_acl_lets_through(creds):
    """The hole above, closed by the PMC command tag: on links the plant dialled (as in `rdv run`)
    an intruder with ground's valid credentials reaches the plant's application, which refuses
    every untagged command and counts it; flight's tagged commands are applied."""
    ep_flight, ep_intruder = free_local_endpoint(), free_local_endpoint()
    flight = Party("flight", _bus(creds, "flight", listen=ep_flight), publish=["flight/pmc_cmd"], sign=True,
                   wait_peers=1, duration_s=1.5)
    intruder = Party("ground", _bus(creds, "ground", listen=ep_intruder, acl_file=""),
                     raw_publish=["flight/pmc_cmd"], wait_peers=1, duration_s=1.5)
    f, i, p = _run([flight, intruder], lambda: [
        Party("plant", _bus(creds, "plant", connect=[ep_flight, ep_intruder]), verify=["flight/pmc_cmd"],
              **listen(2))])  # fmt: skip
    assert p["peers"] == 2 and i["sent"]["flight/pmc_cmd"] > 20
    assert p["by_source"].get("flight/pmc_cmd:flight", 0) == f["sent"]["flight/pmc_cmd"]  # every real one
    assert "flight/pmc_cmd:ground-raw" not in p["by_source"]  # never the intruder's
    assert p["refused"]["untagged"] == i["sent"]["flight/pmc_cmd"] and p["refused"]["bad_tag"] == 0
    assert p["rejected"] == i["sent"]["flight/pmc_cmd"]  # and the bus counts them as rejected


def test_captured_tagged_commands_replayed_are_refused_and_counted(creds):
    """An intruder that records flight's tagged commands (ground may subscribe to them) and puts
    them again, tag and all, over a link the plant dialled: each is refused as a replay."""
    ep_flight, ep_intruder = free_local_endpoint(), free_local_endpoint()
    flight = Party("flight", _bus(creds, "flight", listen=ep_flight), publish=["flight/pmc_cmd"], sign=True,
                   wait_peers=2, duration_s=2.5)
    intruder = Party("ground", _bus(creds, "ground", listen=ep_intruder, connect=[ep_flight], acl_file=""),
                     replay=["flight/pmc_cmd"], wait_peers=2, duration_s=2.5)
    f, i, p = _run([flight, intruder], lambda: [
        Party("plant", _bus(creds, "plant", connect=[ep_flight, ep_intruder]), verify=["flight/pmc_cmd"],
              **listen(2))])  # fmt: skip
    n = i["sent"].get("flight/pmc_cmd", 0)
    assert n > 20, i  # it captured and replayed
    assert p["by_source"].get("flight/pmc_cmd:flight", 0) == f["sent"]["flight/pmc_cmd"]  # each once, not n more
    assert p["refused"] == {"untagged": 0, "bad_tag": 0, "replayed": n}


def test_command_tag_unit_checks():
    from interfaces.security import CommandAuthenticator

    a, b = CommandAuthenticator(b"k" * 32), CommandAuthenticator(b"j" * 32)
    payload = b"\x01payload"
    assert a.check(payload, a.tag(payload)) == ""
    assert "without" in a.check(payload, None) and "without" in a.check(payload, b"")
    assert "wrong" in a.check(payload, b.tag(payload))  # another key
    assert "wrong" in a.check(payload + b"x", a.tag(payload))  # another payload
    assert "wrong" in a.check(payload, a.tag(payload)[:16])
    assert a.accept_seq("flight", 5) == "" and "replayed" in a.accept_seq("flight", 5)
    assert "replayed" in a.accept_seq("flight", 4) and a.accept_seq("flight", 6) == ""
    assert a.refused == {"untagged": 2, "bad_tag": 3, "replayed": 2} and a.accepted == 2


def test_command_key_found_next_to_the_password_private_only(creds, tmp_path):
    from interfaces.security import CommandAuthenticator, command_key_path

    cfg = BusConfig(**creds["plant"].bus_fields())
    path = command_key_path(cfg)
    assert path.name == COMMAND_KEY and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert CommandAuthenticator.for_bus(cfg) is not None
    assert CommandAuthenticator.for_bus(BusConfig()) is None  # unauthenticated run: no command auth
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="command key"):
        CommandAuthenticator.for_bus(cfg)


def test_tls_certificate_from_another_ca_is_refused(tls_creds, tmp_path):
    other = generate_run_credentials(tmp_path / "other", ("flight",), tls=True)
    ep = _tls_ep()
    plant = Party("plant", _bus(tls_creds, "plant", listen=ep), publish=["plant/imu"], duration_s=2.5)
    fields = dict(other["flight"].bus_fields(), password_file=str(tls_creds["flight"].password_file),
                  auth_dictionary_file=str(tls_creds["flight"].dictionary_file))   # right password, wrong CA
    _, f = _run([plant], lambda: [Party("flight", dict(fields, connect=[ep], listen=[]), subscribe=["plant/imu"],
                                        duration_s=1.5)])
    assert f["peers"] == 0 and f["got"] == {}
