"""Scripted inspection path: geometry, pointing, derivative consistency, stays in the JEM."""

import math

import numpy as np

from sim_plant.config import load_plant_config
from sim_plant.plant import Plant
from sim_plant.rotations import quat_conj, quat_log, quat_mul, quat_to_matrix
from sim_plant.scripted import ScriptedMotion, Segment

P_WT = np.array([0.0, -0.75, 0.0])
P_WC0 = np.array([0.0, 0.75, 0.0])


def _path():
    segs = [
        Segment("hold", 2.0, 0.0),
        Segment("lateral_arc", 10.0, 0.5),
        Segment("vertical_arc", 10.0, 0.3),
        Segment("radial", 8.0, -0.4),
    ]
    return ScriptedMotion(segs, P_WC0, P_WT)


def test_path_shape_per_segment():
    m = _path()
    p, v, q, w, f = m.pose(0.0, P_WT)
    np.testing.assert_allclose(p, P_WC0, atol=1e-12)
    np.testing.assert_allclose(v, 0, atol=1e-9)
    # middle of the lateral arc: azimuth +0.5 rad about W z, same range and height
    p, *_ = m.pose(2.0 + 5.0, P_WT)
    d = p - P_WT
    assert math.isclose(np.linalg.norm(d), 1.5, abs_tol=1e-12) and abs(d[2]) < 1e-12
    assert math.isclose(math.atan2(d[1], d[0]), math.pi / 2 + 0.5, abs_tol=1e-12)
    # middle of the vertical arc: elevation 0.3 rad
    p, *_ = m.pose(12.0 + 5.0, P_WT)
    assert math.isclose(math.asin((p - P_WT)[2] / 1.5), 0.3, abs_tol=1e-12)
    # middle of the radial segment: 0.4 m closer
    p, *_ = m.pose(22.0 + 4.0, P_WT)
    assert math.isclose(np.linalg.norm(p - P_WT), 1.1, abs_tol=1e-12)
    # after the script: back at the start, at rest
    p, v, *_ = m.pose(40.0, P_WT)
    np.testing.assert_allclose(p, P_WC0, atol=1e-12)
    np.testing.assert_allclose(v, 0, atol=1e-12)


def test_derivatives_consistent_with_the_path():
    m = _path()
    h = 1e-4
    for t in (3.0, 7.5, 14.0, 25.0):
        p, v, q, w, f = m.pose(t, P_WT)
        pp, vp, qp, *_ = m.pose(t + h, P_WT)
        pm, vm, qm, *_ = m.pose(t - h, P_WT)
        np.testing.assert_allclose(v, (pp - pm) / (2 * h), atol=1e-7)
        a_W = (vp - vm) / (2 * h)
        np.testing.assert_allclose(f, quat_to_matrix(q).T @ a_W, atol=1e-6)
        np.testing.assert_allclose(w, quat_log(quat_mul(quat_conj(qm), qp)) / (2 * h), atol=1e-7)
        # +x on the Target, y horizontal
        R = quat_to_matrix(q)
        np.testing.assert_allclose(R[:, 0], (P_WT - p) / np.linalg.norm(P_WT - p), atol=1e-12)
        assert abs(R[2, 1]) < 1e-12


def test_default_inspection_keeps_target_in_view_and_clear_of_walls():
    cfg = load_plant_config(
        {
            "scripted_motion": {"enabled": True},
            "localization": {"enabled": False},
            "imu": {"enabled": False},
            "hazcam": {"rate_hz": 1.0},  # one frame a second is enough to check the view
        }
    )
    p = Plant(cfg)
    total = sum(s.duration_s for s in cfg.scripted_motion.segments)
    n = int(round(total / 0.016))
    min_wall, min_target, frames = np.inf, np.inf, 0
    for _ in range(n):
        o = p.step(p.t_ns, None)
        min_wall = min(min_wall, o.truth.clearance.wall_clearance_m)
        min_target = min(min_target, o.truth.clearance.target_clearance_m)
        if o.hazcam is not None:
            frames += 1
            assert o.hazcam.n_valid > 300, o.t_ns
        assert not [e for e in o.events if "collision" in e.kind or "wall" in e.kind]
    assert frames == math.ceil(n / 62.5)
    assert min_wall > 0.02 and min_target > 0.1
