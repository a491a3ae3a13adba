"""`rdv replay export --rerun`: the .rrd reads back with the expected entities; clouds land in W."""

import numpy as np
import pyarrow as pa
import pytest
import rerun.chunk as rrc
from scipy.spatial.transform import Rotation

from replay import main as replay_main
from replay.export_rerun import _decimate, cloud_in_W, export, main
from replay.session_data import HazCamCloud
from tests.replay.session_fixture import EVENTS, PLAN_N, build_session, cut


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("rrd")
    fx = build_session(d / "s.mcap")
    out = d / "s.rrd"
    counts = export(fx.path, out, hazcam_stride=1)
    return fx, out, counts


def chunks_by_entity(path):
    out = {}
    for ch in rrc.RrdReader(path).store().stream():
        out.setdefault(ch.entity_path, []).append(ch)
    return out


def column(chunks, name):
    vals = []
    for ch in chunks:
        rb = ch.to_record_batch()
        if name in rb.schema.names:
            col = rb.column(rb.schema.names.index(name))
            if pa.types.is_duration(col.type):
                col = col.cast(pa.int64())  # [ns]
            vals += col.to_pylist()
    return vals


def test_recording_reads_back_with_the_scene_and_the_plots(exported):
    fx, out, counts = exported
    assert out.stat().st_size > 50_000 and counts["bytes"] == out.stat().st_size
    ents = chunks_by_entity(out)
    for e in ("/world/target", "/world/chaser", "/world/chaser/body", "/world/chaser_path/truth",
              "/world/chaser_path/nav", "/world/target/mating_point", "/world/hazcam", "/world/plan",
              "/world/mpc/nominal", "/world/mpc/tube", "/world/mpc/x_ref", "/events",
              "/plots/target/w_T/x/est", "/plots/target/w_T/x/truth", "/plots/chaser/p_WC/y/est",
              "/plots/errors/target_attitude_deg", "/plots/truth/clearance_m"):
        assert e in ents, e
    # Target geometry from the YAML: two boxes and two cylinders, static
    bus = column(ents["/world/target/geometry/bus"], "Boxes3D:half_sizes")
    assert bus[0][0] == pytest.approx([0.25, 0.13, 0.13])
    assert column(ents["/world/target/geometry/antenna"], "Cylinders3D:radii")[0][0] == pytest.approx(0.10)
    assert all(ch.is_static for ch in ents["/world/target/geometry/solar_panel"])
    # poses on the sim timeline at every truth sample (10 Hz < the 20 Hz cap)
    sim = column(ents["/world/target"], "sim")
    assert sorted(sim) == [round(t * 1e9) for t in fx.t_s]
    q = np.array(column(ents["/world/target"], "Transform3D:quaternion")).reshape(-1, 4)
    np.testing.assert_allclose(q[np.argsort(sim)], fx.q_WT, atol=1e-6)  # true pose, scalar last
    assert len(column(ents["/world/mpc/tube"], "Boxes3D:centers")) == PLAN_N
    assert len(column(ents["/events"], "TextLog:text")) == len(EVENTS)
    assert counts["hazcam_frames"] == 2 and counts["plans"] == 1
    assert rrc.RrdReader(out).blueprints()  # a default layout travels with the recording


def test_hazcam_clouds_are_placed_in_W_with_the_true_chaser_pose(exported):
    fx, out, _ = exported
    ents = chunks_by_entity(out)
    clouds = column(ents["/world/hazcam"], "Points3D:positions")
    assert len(clouds) == 2
    for got, want in zip(clouds, fx.hazcam_points_W, strict=True):
        np.testing.assert_allclose(np.array(got), want, atol=2e-6)  # float32 storage, NaN pixels dropped


def test_cloud_in_W_composes_camera_mount_and_chaser_pose():
    R_CH = Rotation.from_euler("y", 90, degrees=True)
    cloud = HazCamCloud(0.0, 1, np.array([[0.0, 0.0, 2.0]]), np.array([0.1, 0.0, 0.0]), R_CH.as_quat())
    q_WC = Rotation.from_euler("z", 90, degrees=True).as_quat()
    p = cloud_in_W(cloud, np.array([1.0, 2.0, 3.0]), q_WC)
    # H z -> C x (2.1 m ahead incl. the mount), C x -> W y
    np.testing.assert_allclose(p, [[1.0, 4.1, 3.0]], atol=1e-12)


def test_decimate_caps_the_rate_and_keeps_the_ends():
    t = np.arange(0, 10.0, 0.01)
    idx = _decimate(t, 20.0)
    assert idx[0] == 0 and idx[-1] == len(t) - 1
    assert 199 <= len(idx) <= 202
    assert len(_decimate(t, 0.0)) == len(t)


def test_a_cut_session_and_a_session_without_truth_export(exported, tmp_path):
    fx, _, _ = exported
    c = export(cut(fx.path, tmp_path / "cut.mcap", 0.5), tmp_path / "cut.rrd")  # default stride 5
    assert not c["complete_file"] and c["bytes"] > 10_000 and c["hazcam_frames"] == 1
    assert "/world/target" in chunks_by_entity(tmp_path / "cut.rrd")
    s = build_session(tmp_path / "ev.mcap", parts=("events", "plan"))
    assert main([str(s.path), "--rerun", str(tmp_path / "ev.rrd")]) == 0
    ents = chunks_by_entity(tmp_path / "ev.rrd")
    assert "/world/plan" in ents and "/world/target" not in ents and "/world/target/geometry/bus" in ents
    assert replay_main.main(["export", str(s.path), "--rerun", str(tmp_path / "ev2.rrd")]) == 0
    assert (tmp_path / "ev2.rrd").stat().st_size > 0
