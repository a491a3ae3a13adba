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


def test_full_size_clouds_arrive_whole_through_the_recorders_small_link_batches(tmp_path, repo_root):
    """The recorder's links use 8 kB batches (docs/bus.md): a 224x171 cloud crosses in ~57 fragments."""
    import numpy as np

    from interfaces.convert import pack_f32

    out = tmp_path / "session.mcap"
    xyz = [pack_f32(np.random.default_rng(k).normal(size=(171, 224, 3))) for k in range(5)]
    with recording(repo_root, out, "plant") as bus:
        pub = bus.publisher("plant/hazcam")
        for k, cloud in enumerate(xyz):
            pub.put(msgs.HazCamFrame(width=224, height=171, xyz_H=cloud, frame_id=k + 1), t_pub_ns=k + 1)
            time.sleep(0.2)  # 5 Hz, as the HazCam
    clouds = [r.decode() for r in read_session(out, topics=["rdv/@v1/plant/hazcam"])]
    assert [c.frame_id for c in clouds] == [1, 2, 3, 4, 5]
    assert all(c.xyz_H == x for c, x in zip(clouds, xyz, strict=True))


def test_the_recorders_bus_takes_its_link_settings(monkeypatch):
    """`rdv record` opens its session with recorder.link_batch_bytes / link_rx_pool_bytes."""
    from interfaces import bus as bus_mod
    from replay import record

    seen = {}

    def fake_open_bus(cfg, process):
        seen["cfg"] = cfg
        raise SystemExit(0)  # stop before any Zenoh session opens

    monkeypatch.setattr(record, "open_bus", fake_open_bus)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with pytest.raises(SystemExit):
            record.main(["--set", "recorder.link_batch_bytes=4096", "--out", os.devnull])
    finally:  # main installs its stop handlers in this (pytest's) process
        for sig, h in handlers.items():
            signal.signal(sig, h)
    assert seen["cfg"].batch_bytes == 4096 and seen["cfg"].rx_pool_bytes == 4 << 20
    conf = bus_mod.zenoh_config(seen["cfg"])
    assert conf.get_json("transport/link/tx/batch_size") == "4096"
    assert conf.get_json("transport/link/rx/buffer_size") == str(4 << 20)
