"""`rdv record` as its own OS process, recording a publisher over loopback Zenoh."""

import os
import signal
import subprocess
import sys
import time

import pytest

from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from replay.mcap_io import read_metadata, read_session

pytestmark = pytest.mark.integration


def start_recorder(repo_root, endpoint: str, out, *extra: str) -> subprocess.Popen:
    scenario = str(repo_root / "scenarios" / "case_study.yaml")
    cmd = [sys.executable, "-m", "interfaces.cli", "record", "--scenario", scenario, "--connect", endpoint,
           "--out", str(out), *extra]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_recorder_process_writes_every_message_with_metadata(tmp_path, repo_root):
    ep = free_local_endpoint()
    out = tmp_path / "session.mcap"
    bus = open_bus(BusConfig(listen=[ep]), "plant")
    rec = start_recorder(repo_root, ep, out, "--set", "seed=11")
    try:
        assert bus.wait_for_peer("recorder", 20.0)
        time.sleep(0.5)
        pub = bus.publisher("plant/imu")
        ev = bus.publisher("plant/events")
        for i in range(1, 501):
            m = msgs.ImuSample(valid=True)
            m.a_C.z = float(i)
            pub.put(m, t_pub_ns=i * 16_000_000)
        ev.put(msgs.Event(code="DONE", reason="test"), t_pub_ns=1)
        time.sleep(1.0)
        rec.send_signal(signal.SIGINT)
        text, _ = rec.communicate(timeout=20)
        assert rec.returncode == 0, text
    finally:
        if rec.poll() is None:
            rec.kill()
        bus.close()
    imu = [r for r in read_session(out) if r.topic == "rdv/@v1/plant/imu"]
    assert [r.decode().a_C.z for r in imu] == [float(i) for i in range(1, 501)]
    assert [r.sequence for r in imu] == list(range(1, 501))
    meta = read_metadata(out)["rdv.session"]
    assert meta["seed"] == "11" and meta["schema_digest"] == msgs.SCHEMA_DIGEST
    assert "llp_slowdown" in meta["config"]
    assert os.path.getsize(out) > 0


def test_recorder_writes_the_ground_artifact_hashes_flight_announced_into_the_metadata(tmp_path, repo_root):
    ep = free_local_endpoint()
    out = tmp_path / "session.mcap"
    bus = open_bus(BusConfig(listen=[ep]), "flight")
    rec = start_recorder(repo_root, ep, out)
    lut, tube, ucb = "a" * 64, "b" * 64, "c" * 64
    try:
        assert bus.wait_for_peer("recorder", 20.0)
        time.sleep(0.5)
        pub = bus.publisher("flight/status")
        for k, hashes in enumerate((f"lut={lut}", f"lut={lut};tube={tube};ucbound={ucb}", "")):
            pub.put(msgs.MissionStatus(content_hashes=hashes), t_pub_ns=k + 1)
        time.sleep(1.0)
        rec.send_signal(signal.SIGINT)
        text, _ = rec.communicate(timeout=20)
        assert rec.returncode == 0, text
    finally:
        if rec.poll() is None:
            rec.kill()
        bus.close()
    assert read_metadata(out)["ground_artifacts"] == {"lut": lut, "tube": tube, "ucbound": ucb}
    assert len([r for r in read_session(out) if r.topic == "rdv/@v1/flight/status"]) == 3
