"""Safety monitor: every SAFE_HOLD trigger trips with a reason, clears, and the watchdog."""

from __future__ import annotations

import numpy as np
import pytest

from flight.config import SafetyConfig
from flight.executive.coordinator import Coordinator, Ev, State
from flight.executive.safety import TRIP_KINDS, SafetyInputs, SafetyMonitor, Watchdog
from interfaces.config import ConfigError, build

S_NS = 1_000_000_000  # [ns per s]


def healthy_inputs(t_ns: int) -> SafetyInputs:
    return SafetyInputs(
        nav_t_ns=t_ns,
        p_WC=np.array([0.0, -1.5, 0.0]),
        v_WC=np.zeros(3),
        q_WC=np.array([0.0, 0.0, 0.70710678, 0.70710678]),
        pos_sigma_m=0.01,
        nav_aided_t_ns=t_ns,
        target_t_ns=t_ns,
        p_WT=np.zeros(3),
        plant_hb_t_ns=t_ns,
        plant_hb_wall_ns=t_ns,
        ctl_output_t_ns=t_ns,
    )


def test_healthy_inputs_do_not_trip():
    m = SafetyMonitor()
    for k in range(100):
        t = k * 16_000_000
        assert m.step(t, t, healthy_inputs(t))
    assert m.healthy and m.drain_trips() == []


@pytest.mark.parametrize(
    "kind, change",
    [
        ("nav_invalid", dict(p_WC=np.array([np.nan, 0.0, 0.0]))),
        ("nav_invalid", dict(q_WC=np.array([0.0, 0.0, 0.0, 0.5]))),
        ("nav_invalid", dict(pos_sigma_m=0.5)),
        ("nav_stale", dict(nav_t_ns=0)),
        ("nav_unaided", dict(nav_aided_t_ns=0)),
        ("target_stale", dict(target_t_ns=0, need_target=True)),
        ("plant_lost", dict(plant_hb_t_ns=0)),
        ("plant_lost", dict(plant_hb_wall_ns=0)),
        ("keepout", dict(p_WC=np.array([0.0, -0.9, 0.0]))),
        ("keepout", dict(v_WC=np.array([0.0, 0.3, 0.0]))),  # 1.5 m closing at 0.3 m/s: inside 1 m in 3 s
        ("keepout", dict(p_WC=np.array([0.0, -0.40, 0.0]), approach=True)),
        ("loop_stall", dict(ctl_output_t_ns=0)),
    ],
)
def test_each_trigger_trips_with_a_reason_and_clears(kind, change):
    m = SafetyMonitor()
    t = 20 * S_NS  # past every limit (nav_unaided_s 10 s the longest)
    m.step(0, 0, healthy_inputs(0))
    x = healthy_inputs(t)
    for k, v in change.items():
        setattr(x, k, v)
    assert not m.step(t, t, x)
    assert set(m.active) == {kind}
    trips = [tr for tr in m.drain_trips() if tr.severity == "fatal"]
    assert len(trips) == 1 and trips[0].kind == kind and trips[0].reason
    assert m.trip_counts[kind] == 1
    # the same condition next step does not trip again
    m.step(t + 16_000_000, t + 16_000_000, x)
    assert [tr for tr in m.drain_trips() if tr.severity == "fatal"] == []
    # cleared once the condition goes away
    t2 = t + 32_000_000
    assert m.step(t2, t2, healthy_inputs(t2))
    cleared = m.drain_trips()
    assert len(cleared) == 1 and cleared[0].cleared and cleared[0].kind == kind


def test_keepout_inside_approach_radius_is_allowed_during_approach():
    m = SafetyMonitor()
    x = healthy_inputs(0)
    x.p_WC = np.array([0.0, -0.6, 0.0])
    assert not m.step(0, 0, x)  # outside approach: 1.0 m keep-out
    x.approach = True
    assert m.step(16_000_000, 16_000_000, x)  # 0.6 m is outside the 0.45 m approach keep-out


def test_target_staleness_matters_only_when_needed():
    m = SafetyMonitor()
    x = healthy_inputs(10 * S_NS)
    x.target_t_ns = None
    assert m.step(10 * S_NS, 10 * S_NS, x)


@pytest.mark.parametrize(
    "age_s, sigma0_m, rate_m_s, trips",
    [
        (2.9, None, None, False),  # within target_stale_s
        (3.1, None, None, True),  # no motion model: the age alone
        (3.1, 0.002, 0.0005, False),  # predicted 0.36 cm at the MP: still fit to steer on
        (9.5, 0.002, 0.0005, False),  # 0.68 cm
        (10.5, 0.002, 0.0005, True),  # beyond target_stale_max_s whatever the sigma
        (5.0, 0.002, 0.002, True),  # predicted 1.2 cm > 1 cm
    ],
)
def test_an_old_target_estimate_trips_on_its_predicted_error(age_s, sigma0_m, rate_m_s, trips):
    m = SafetyMonitor()
    t = 20 * S_NS
    m.step(0, 0, healthy_inputs(0))
    x = healthy_inputs(t)
    x.need_target = True
    x.target_t_ns = t - int(age_s * S_NS)
    x.target_mp_sigma0_m, x.target_mp_sigma_rate_m_s = sigma0_m, rate_m_s
    assert m.step(t, t, x) is not trips
    assert ("target_stale" in m.active) is trips
    if trips:
        assert [tr.reason for tr in m.drain_trips() if tr.kind == "target_stale"][0]


def test_loop_stall_warns_before_it_trips():
    cfg = SafetyConfig(stall_warn_s=0.1, stall_fatal_s=0.4)
    m = SafetyMonitor(cfg)
    kinds = []
    last_ctl = 0
    for k in range(40):
        t = k * 16_000_000
        x = healthy_inputs(t)
        x.ctl_output_t_ns = last_ctl  # the control output stops at t = 0
        m.step(t, t, x)
        kinds += [(tr.severity, tr.t_ns) for tr in m.drain_trips()]
    assert kinds[0][0] == "warn" and 0.1 * S_NS < kinds[0][1] <= 0.116 * S_NS
    assert kinds[1][0] == "fatal" and 0.4 * S_NS < kinds[1][1] <= 0.416 * S_NS
    assert len(kinds) == 2


def test_loop_check_at_tick_rate_sees_a_300ms_stall_warn_then_fatal_then_clear():
    """Default thresholds, checked every 16 ms tick: a 300 ms stall of the control output warns,
    trips and clears (the 10 Hz step alone could sample past the warning window)."""
    m = SafetyMonitor()
    tick = 16_000_000
    seen = []
    last_ctl = 0
    for k in range(200):
        t = k * tick
        if t <= 2 * S_NS or t >= 2 * S_NS + 320_000_000:  # the last output before the stall at 2.0 s
            last_ctl = t
        m.check_loop(t, last_ctl)
        seen += [(tr.severity, tr.t_ns - 2 * S_NS) for tr in m.drain_trips()]
    assert [s for s, _ in seen] == ["warn", "fatal", "cleared"], seen
    assert 0.1 * S_NS < seen[0][1] <= 0.1 * S_NS + tick
    assert 0.25 * S_NS < seen[1][1] <= 0.25 * S_NS + tick
    assert seen[2][1] == 320_000_000
    assert m.healthy and m.trip_counts["loop_stall"] == 1


def test_loop_check_and_step_agree_on_one_trip():
    m = SafetyMonitor()
    x = healthy_inputs(S_NS)
    x.ctl_output_t_ns = 0
    m.check_loop(S_NS, 0)
    m.step(S_NS, S_NS, x)
    trips = m.drain_trips()
    assert [t.severity for t in trips if t.kind == "loop_stall"] == ["fatal"]  # not twice
    x.ctl_output_t_ns = 2 * S_NS
    m.step(2 * S_NS, 2 * S_NS, healthy_inputs(2 * S_NS))
    assert [t.severity for t in m.drain_trips()] == ["cleared"] and m.healthy


def test_never_received_inputs_age_from_the_first_step():
    m = SafetyMonitor()
    assert m.step(0, None, SafetyInputs())  # (no host clock: the sim-time checks alone)
    m.step(int(0.6 * S_NS), None, SafetyInputs())
    assert {"nav_stale", "loop_stall"} <= set(m.active)
    assert "plant_lost" not in m.active  # 0.6 s < 1 s heartbeat timeout
    m.step(int(1.5 * S_NS), None, SafetyInputs())
    assert "plant_lost" in m.active
    # with the host clock, never a heartbeat nor a tick: lost after the wall timeout (0.4 s)
    w = SafetyMonitor()
    assert w.step(0, 0, SafetyInputs(plant_hb_t_ns=0))
    assert w.step(0, int(0.35 * S_NS), SafetyInputs(plant_hb_t_ns=0))
    assert not w.step(0, int(0.45 * S_NS), SafetyInputs(plant_hb_t_ns=0)) and "plant_lost" in w.active


def test_default_wall_timeout_meets_the_half_second_stale_budget():
    """Issue 9, scenario 2: a frozen plant is seen within 0.5 s. Flight polls the monitor every
    50 ms when no tick comes (flight/process.py), so the timeout must leave that margin."""
    assert SafetyConfig().heartbeat_wall_timeout_s + 0.05 <= 0.5


def test_wall_clock_heartbeat_loss_trips_without_sim_time_advancing():
    # Lockstep: if the plant dies, sim time stops; only the host clock shows the loss.
    m = SafetyMonitor()
    t = 5 * S_NS
    x = healthy_inputs(t)
    x.plant_hb_wall_ns = 100 * S_NS
    assert m.step(t, 100 * S_NS, x)
    assert not m.step(t, 104 * S_NS, x)
    assert "wall time" in m.active["plant_lost"].reason


def test_trip_drives_the_coordinator_to_safe_hold():
    m = SafetyMonitor()
    c = Coordinator()
    c.command(0, "start")
    x = healthy_inputs(S_NS)
    x.p_WC = np.array([0.0, -0.8, 0.0])
    m.step(S_NS, S_NS, x)
    for tr in m.drain_trips():
        c.handle(S_NS, Ev.FAULT, f"{tr.kind}: {tr.reason}", m.healthy)
    assert c.state == State.SAFE_HOLD and c.fault.startswith("keepout")
    assert not c.command(2 * S_NS, "resume", healthy=m.healthy)


def test_slam_pose_ages_do_not_trip_nav_unaided_but_an_outage_does():
    """SLAM's poses: 1 Hz, each sampled ~1 s before it takes effect, so the last update's age runs 1-2 s.
    No trip then; when they stop, the trip comes at the declared nav_unaided_s, and clears on the next."""
    cfg = SafetyConfig()
    m = SafetyMonitor(cfg)
    trips = []
    for k in range(0, 400):  # 40 s at the coordinator's 10 Hz
        t = k * S_NS // 10
        last = ((t - S_NS) // S_NS) * S_NS - S_NS // 5  # the newest pose in effect: sampled 1.2-2.2 s ago
        if 20 * S_NS <= t < 30 * S_NS:
            last = 19 * S_NS - S_NS // 5  # outage: nothing new after the pose sampled at 18.8 s
        x = healthy_inputs(t)
        x.nav_aided_t_ns = max(last, 0)
        m.step(t, t, x)
        trips += [(tr.t_ns, tr.kind, tr.severity) for tr in m.drain_trips()]
    assert [(k, s) for _, k, s in trips] == [("nav_unaided", "fatal"), ("nav_unaided", "cleared")], trips
    age_s = (trips[0][0] - (19 * S_NS - S_NS // 5)) / S_NS
    assert cfg.nav_unaided_s < age_s <= cfg.nav_unaided_s + 0.1, age_s
    assert trips[1][0] == 30 * S_NS


def test_every_trip_kind_is_covered():
    assert set(TRIP_KINDS) == {
        "nav_invalid",
        "nav_stale",
        "nav_unaided",
        "target_stale",
        "plant_lost",
        "keepout",
        "loop_stall",
    }


def test_watchdog_expires_unless_kicked():
    w = Watchdog(timeout_ns=500_000_000)
    assert not w.check(0)
    for k in range(1, 30):
        w.kick(k * 16_000_000)
        assert not w.check(k * 16_000_000)
    t = 29 * 16_000_000
    assert not w.check(t + 500_000_000)
    assert w.check(t + 516_000_000)
    w.kick(t + 600_000_000)
    assert not w.check(t + 600_000_000)


def test_bad_safety_config_names_the_field():
    with pytest.raises(ConfigError, match="stall_warn_s"):
        build(SafetyConfig, {"stall_warn_s": 0.5, "stall_fatal_s": 0.4}, "flight.safety")
    with pytest.raises(ConfigError, match="flight.safety.nav_stale_s"):
        build(SafetyConfig, {"nav_stale_s": -1.0}, "flight.safety")


def test_check_plant_between_ticks_touches_only_plant_lost():
    """Host-timed checks must not move the sim-time trips (deterministic runs stay identical)."""
    m = SafetyMonitor()
    x = healthy_inputs(S_NS)
    x.ctl_output_t_ns = None  # would be a loop stall for `step`
    x.nav_t_ns = None  # ... and stale navigation
    assert m.check_plant(S_NS, S_NS, x)
    assert not m.check_plant(S_NS, 2 * S_NS, x) and set(m.active) == {"plant_lost"}
    x.plant_hb_wall_ns = 2 * S_NS  # a heartbeat (or a tick) arrived
    assert m.check_plant(S_NS, 2 * S_NS, x)
    assert [t.severity for t in m.drain_trips()] == ["fatal", "cleared"]
