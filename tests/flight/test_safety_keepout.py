"""The approach keep-out against the Target's surface (flight/executive/safety.py `_closest_clearance`)."""

import numpy as np

from flight.config import SafetyConfig
from flight.executive.safety import SafetyInputs, SafetyMonitor
from flight.target_model import load_target_model

GEOM = load_target_model().geometry
W_T = np.radians([0.0, 3.53, 3.53])  # [rad/s] the case study's tumble
P_WT = np.array([0.0, -0.75, 0.0])  # [m]


def _inputs(p_WC, v_WC):
    return SafetyInputs(nav_t_ns=0, p_WC=np.asarray(p_WC, float), v_WC=np.asarray(v_WC, float),
                        q_WC=np.array([0.0, 0.0, 0.0, 1.0]), pos_sigma_m=0.01, target_t_ns=0, p_WT=P_WT,
                        q_WT=np.array([0.0, 0.0, 0.0, 1.0]), w_T=W_T, need_target=True, approach=True)  # fmt: skip


def test_a_chaser_riding_the_turning_mating_point_is_not_tripped():
    """On the MP (0.15 m from the bus face), moving with it (w x r, 5.2 cm/s): no trip."""
    mon = SafetyMonitor(SafetyConfig(), geometry=GEOM)
    r = GEOM.p_T_MP
    assert mon.step(0, None, _inputs(P_WT + r, np.cross(W_T, r)))
    assert "keepout" not in mon.active


def test_a_chaser_heading_into_the_face_is_tripped_before_contact():
    """Same place, closing on the bus face at 6 cm/s: contact in 2.5 s, inside the 3 s horizon."""
    mon = SafetyMonitor(SafetyConfig(), geometry=GEOM)
    r = GEOM.p_T_MP
    assert not mon.step(0, None, _inputs(P_WT + r, np.cross(W_T, r) + [-0.06, 0.0, 0.0]))
    assert "keepout" in mon.active and "surface" in mon.active["keepout"].reason


def test_without_the_target_in_t_the_sphere_keepout_stands():
    mon = SafetyMonitor(SafetyConfig(), geometry=GEOM)
    x = _inputs(P_WT + [0.0, 0.4, 0.0], [0.0, 0.0, 0.0])
    x.q_WT = x.w_T = None
    assert not mon.step(0, None, x) and "Target centre" in mon.active["keepout"].reason


def test_near_the_target_a_navigation_sigma_of_a_few_centimetres_already_trips():
    """4 cm of position sigma is tolerable at the standoff, not in APPROACH 0.15 m from the bus face."""
    cfg = SafetyConfig()
    for approach, healthy in ((False, True), (True, False)):
        x = _inputs(P_WT + [0.0, 1.5, 0.0], [0.0, 0.0, 0.0])
        x.pos_sigma_m, x.approach = 0.04, approach
        mon = SafetyMonitor(cfg, geometry=GEOM)
        assert mon.step(0, None, x) == healthy, mon.active
        assert ("nav_invalid" in mon.active) != healthy
