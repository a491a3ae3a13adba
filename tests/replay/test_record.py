"""`rdv record` as its own OS process, recording a publisher over loopback Zenoh."""

import contextlib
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


@contextlib.contextmanager
def recording(repo_root, out, process: str, *extra: str):
    """A real `rdv record` process writing `out`, and a bus session of `process` connected to it;
    on exit the recorder is stopped with SIGINT (its clean stop) and must exit 0."""
    ep = free_local_endpoint()
    bus = open_bus(BusConfig(listen=[ep]), process)
    scenario = str(repo_root / "scenarios" / "case_study.yaml")
    cmd = [sys.executable, "-m", "interfaces.cli", "record", "--scenario", scenario, "--connect", ep,
           "--out", str(out), *extra]  # fmt: skip
    rec = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert bus.wait_for_peer("recorder", 20.0)
        time.sleep(0.5)
        yield bus
        time.sleep(1.0)
        rec.send_signal(signal.SIGINT)
        text, _ = rec.communicate(timeout=20)
        assert rec.returncode == 0, text
    finally:
        if rec.poll() is None:
            rec.kill()
        bus.close()


def test_recorder_process_writes_every_message_with_metadata(tmp_path, repo_root):
    out = tmp_path / "session.mcap"
    with recording(repo_root, out, "plant", "--set", "seed=11") as bus:
        pub = bus.publisher("plant/imu")
        ev = bus.publisher("plant/events")
        for i in range(1, 501):
            m = msgs.ImuSample(valid=True)
            m.a_C.z = float(i)
            pub.put(m, t_pub_ns=i * 16_000_000)
        ev.put(msgs.Event(code="DONE", reason="test"), t_pub_ns=1)
    imu = [r for r in read_session(out) if r.topic == "rdv/@v1/plant/imu"]
    assert [r.decode().a_C.z for r in imu] == [float(i) for i in range(1, 501)]
    assert [r.sequence for r in imu] == list(range(1, 501))
    meta = read_metadata(out)["rdv.session"]
    assert meta["seed"] == "11" and meta["schema_digest"] == msgs.SCHEMA_DIGEST
    assert "llp_slowdown" in meta["config"]
    assert os.path.getsize(out) > 0


def test_recorder_writes_the_ground_artifact_hashes_flight_announced_into_the_metadata(tmp_path, repo_root):
    out = tmp_path / "session.mcap"
    lut, tube, ucb = "a" * 64, "b" * 64, "c" * 64
    with recording(repo_root, out, "flight") as bus:
        pub = bus.publisher("flight/status")
        for k, hashes in enumerate((f"lut={lut}", f"lut={lut};tube={tube};ucbound={ucb}", "")):
            pub.put(msgs.MissionStatus(content_hashes=hashes), t_pub_ns=k + 1)
    assert read_metadata(out)["ground_artifacts"] == {"lut": lut, "tube": tube, "ucbound": ucb}
    assert len([r for r in read_session(out) if r.topic == "rdv/@v1/flight/status"]) == 3
