"""Approach task: the start offset is faded out smoothly (closed form), as a reference with its feed-forward."""

from __future__ import annotations

import numpy as np

from flight.config import J_ENVISAT_T, FlightConfig
from flight.pipeline.approach_task import ApproachTask


class _Plan:
    t_start_ns = 100_000_000_000
    dt_s = 0.2


def _task(fade_s=20.0):
    cfg = FlightConfig()
    a = ApproachTask(cfg.mpc, np.reshape(J_ENVISAT_T, (3, 3)), 9.58, 1.0, fade_s)
    a.plan = _Plan()
    return a


def test_the_start_offset_is_faded_out_with_a_consistent_velocity_and_feed_forward():
    a = _task()
    N = 10
    x_ref = np.zeros((N + 1, 6))
    x_ref[:, 0] = np.linspace(0.0, 0.01, N + 1)  # some reference motion
    x_ref[:, 3] = 0.01 / (N * 0.2)
    x = np.r_[0.03, -0.04, 0.0, 0.0, 0.0, 0.0]  # the Chaser, 5 cm off the reference's first point
    t0 = _Plan.t_start_ns
    xr, ur = a._faded(t0, x, x_ref)
    np.testing.assert_allclose(xr[0, :3], x[:3], atol=1e-12)  # starts on the Chaser
    np.testing.assert_allclose(xr[0, 3:], x_ref[0, 3:], atol=1e-12)  # ds/dt = 0 at the start
    np.testing.assert_allclose(ur, 9.58 * np.diff(xr[:, 3:], axis=0) / 0.2, atol=1e-12)
    # half way: s = 1/2 and ds/dt = -1.5 / fade_s (smoothstep); after the fade: the reference itself
    tau = 0.5
    xr, _ = a._faded(t0 + int(10e9), x, x_ref)
    d0 = x[:3] - x_ref[0, :3]
    np.testing.assert_allclose(xr[0, :3] - x_ref[0, :3], 0.5 * d0, atol=1e-12)
    np.testing.assert_allclose(xr[0, 3:] - x_ref[0, 3:], (-6 * tau + 6 * tau**2) / 20.0 * d0, atol=1e-12)
    xr, _ = a._faded(t0 + int(20e9), x, x_ref)
    np.testing.assert_allclose(xr, x_ref, atol=1e-15)


def test_no_fade_configured_leaves_the_reference():
    a = _task(0.0)
    assert a.start_fade_s == 0.0 and a._anchor is None
