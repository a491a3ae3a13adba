"""Backing off from the Target (ABORT, or SAFE_HOLD inside the keep-out radius) stays inside the JEM walls."""

import numpy as np

from flight.config import FlightConfig
from flight.estimation.chaser_nav import NavEstimate
from flight.executive.coordinator import Mode
from flight.executive.executive import FlightExecutive


def _nav(p_WC):
    z = np.zeros(3)
    return NavEstimate(0, np.asarray(p_WC, float), z, np.array([0.0, 0.0, 0.0, 1.0]), z, z + 0.01, z + 0.001,
                       z + 0.01, True)  # fmt: skip


def test_a_retreat_below_the_target_is_clipped_inside_the_walls():
    """The case-study fault: the Chaser 0.57 m below and beside the Target; 1.5 m further along that line is
    0.47 m through the floor. The retreat point is inside the box the Chaser's centre may occupy, less
    the margin, and still farther from the Target than the Chaser was."""
    ex = FlightExecutive(FlightConfig())
    p_WT = ex.p_WT_prior
    p_WC = np.array([-0.274, -0.52, -0.318])
    for mode in (Mode.RETREAT, Mode.HOLD_HERE):
        ex._mode_seen = None
        ref = ex._reference(mode, _nav(p_WC))
        half = np.asarray(ex.cfg.mpc.tube.p_max_W_m) - ex.cfg.coordinator.wall_margin_m
        assert np.all(np.abs(ref) <= half + 1e-12), ref
        assert np.linalg.norm(ref - p_WT) > np.linalg.norm(p_WC - p_WT) + 0.3
    unclipped = p_WT + (p_WC - p_WT) / np.linalg.norm(p_WC - p_WT) * ex.cfg.coordinator.abort_retreat_m
    assert unclipped[2] < -0.7  # what the retreat was before: outside the floor


def test_the_retreat_point_is_outside_the_targets_swept_sphere_wherever_the_chaser_is():
    """Held-out case 15: the retreat clipped into the box held 0.78 m from the CoM of a Target whose panel
    reaches ~1 m, and the panel struck it. From 200 places around the Target (0.5-1.5 m out), the retreat
    point is inside the box and at least the swept radius (Target bounding sphere + Chaser) plus the margin
    from the Target."""
    ex = FlightExecutive(FlightConfig())
    half = np.asarray(ex.cfg.mpc.tube.p_max_W_m) - ex.cfg.coordinator.wall_margin_m
    need = ex._swept_radius_m + ex.cfg.coordinator.wall_margin_m
    assert need > 1.2  # the Envisat-like Target: panel tip ~0.95 m from the CoM
    rng = np.random.default_rng(15)
    p_WT = np.array([0.01, -0.78, 0.02])
    for _ in range(200):
        u = rng.standard_normal(3)
        p_WC = np.clip(p_WT + u / np.linalg.norm(u) * rng.uniform(0.5, 1.5), -half, half)
        ref = ex._retreat_point(p_WC, p_WT)
        assert np.all(np.abs(ref) <= half + 1e-9), ref
        assert np.linalg.norm(ref - p_WT) >= need - 1e-9, (p_WC, ref)
