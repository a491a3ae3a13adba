"""Coordinator state machine: every transition of the table, rejections, guards, timed events."""

from __future__ import annotations

import pytest

from flight.executive.coordinator import (
    MODE_OF,
    NEEDS_HEALTHY,
    TRANSITIONS,
    Coordinator,
    Ev,
    Mode,
    State,
)

S, E = State, Ev

# The nominal path, as events from IDLE.
NOMINAL = [
    (E.CMD_START, S.OBSERVE),
    (E.OBSERVE_DONE, S.CHARACTERIZE),
    (E.CHARACTERIZED, S.PLAN),
    (E.PLAN_READY, S.BOUND),
    (E.BOUND_READY, S.WAIT_FOR_START),
    (E.START_TIME_REACHED, S.APPROACH),
    (E.MATE_REACHED, S.MATED),
]


def drive_to(state: State) -> Coordinator:
    """A coordinator brought to `state` through legal transitions."""
    c = Coordinator()
    if state == S.IDLE:
        return c
    if state in (S.SAFE_HOLD, S.ABORT):
        c.handle(1, E.CMD_START, "go")
        c.handle(2, E.FAULT if state == S.SAFE_HOLD else E.CMD_ABORT, "test")
        return c
    for i, (ev, dst) in enumerate(NOMINAL):
        assert c.handle(10 + i, ev, "test")
        if dst == state:
            return c
    raise AssertionError(state)


@pytest.mark.parametrize("src, ev, dst", TRANSITIONS, ids=lambda x: getattr(x, "value", x))
def test_every_transition_in_the_table(src, ev, dst):
    c = drive_to(src)
    assert c.state == src
    assert c.handle(100, ev, "because test")
    assert c.state == dst and c.entered_ns == 100
    tr = c.history[-1]
    assert (tr.src, tr.event, tr.dst, tr.reason, tr.t_ns) == (src, ev, dst, "because test", 100)


def test_nominal_path_and_modes():
    c = Coordinator()
    assert c.mode() == Mode.HOLD_STANDOFF
    for i, (ev, dst) in enumerate(NOMINAL):
        c.handle(i, ev, "nominal")
        assert c.state == dst
    assert c.mode() == Mode.HOLD_MATE
    assert [t.dst for t in c.drain_transitions()] == [d for _, d in NOMINAL]
    assert c.drain_transitions() == []
    assert set(MODE_OF) == set(State)


@pytest.mark.parametrize("state", list(State))
def test_every_event_not_in_the_table_is_rejected_with_a_reason(state):
    table = {(s, e) for s, e, _ in TRANSITIONS}
    for ev in Ev:
        if (state, ev) in table:
            continue
        c = drive_to(state)
        n = len(c.history)
        assert not c.handle(5, ev, "stray")
        assert c.state == state and len(c.history) == n
        rej = c.rejected[-1]
        assert rej.event == ev and state.value in rej.reason and "stray" in rej.reason


@pytest.mark.parametrize("state", [s for s in State if s not in (S.SAFE_HOLD, S.ABORT)])
def test_fault_from_any_active_state_goes_to_safe_hold_with_the_reason(state):
    c = drive_to(state)
    assert c.handle(7, E.FAULT, "nav_stale: no navigation estimate for 0.6 s")
    assert c.state == S.SAFE_HOLD and c.mode() == Mode.HOLD_HERE
    assert c.status(8).fault == "nav_stale: no navigation estimate for 0.6 s"


@pytest.mark.parametrize("state", [s for s in State if s != S.ABORT])
def test_abort_from_any_state_and_abort_is_terminal(state):
    c = drive_to(state)
    assert c.command(9, "abort", "operator")
    assert c.state == S.ABORT and c.mode() == Mode.RETREAT
    for name in ("start", "resume", "reobserve"):
        assert not c.command(10, name)
    assert not c.handle(11, E.FAULT, "late fault")
    assert c.state == S.ABORT


def test_guarded_events_are_refused_while_unhealthy():
    assert {E.CMD_START, E.CMD_RESUME} <= NEEDS_HEALTHY
    c = Coordinator()
    assert not c.command(1, "start", healthy=False)
    assert c.state == S.IDLE and "tripped" in c.rejected[-1].reason
    c.command(2, "start")
    c.handle(3, E.FAULT, "keepout")
    assert not c.command(4, "resume", healthy=False)
    assert c.state == S.SAFE_HOLD
    assert c.command(5, "resume", healthy=True)
    assert c.state == S.OBSERVE and c.status(5).fault == ""


def test_mission_commands_by_name_and_unknown_commands():
    c = Coordinator()
    assert c.command(1, "START")
    assert not c.command(2, "launch")
    assert "unknown mission command" in c.rejected[-1].reason
    assert not c.handle(3, "NOT_AN_EVENT", "x")
    assert "unknown event" in c.rejected[-1].reason
    c.handle(4, E.OBSERVE_DONE, "t")
    assert c.command(5, "re-observe")
    assert c.state == S.OBSERVE


def test_timed_events_observe_period_start_time_and_mate():
    c = Coordinator(observe_ns=120_000_000_000, auto_start=True)
    c.step(0)
    assert c.state == S.OBSERVE
    c.step(119_984_000_000)
    assert c.state == S.OBSERVE
    c.step(120_000_000_000)
    assert c.state == S.CHARACTERIZE and "120.0 s" in c.history[-1].reason
    c.handle(121_000_000_000, E.CHARACTERIZED, "axes found")
    c.handle(122_000_000_000, E.PLAN_READY, "plan 1")
    c.handle(123_000_000_000, E.BOUND_READY, "W bound")
    c.set_start_time(130_000_000_000)
    c.step(129_000_000_000)
    assert c.state == S.WAIT_FOR_START
    c.step(130_000_000_000, healthy=False)
    assert c.state == S.WAIT_FOR_START  # start refused while unhealthy
    c.step(130_016_000_000)
    assert c.state == S.APPROACH
    c.step(140_000_000_000, dist_to_mate_m=0.05, mated_tol_m=0.02)
    assert c.state == S.APPROACH
    c.step(190_000_000_000, dist_to_mate_m=0.01, mated_tol_m=0.02)
    assert c.state == S.MATED
    st = c.status(190_000_000_000)
    assert st.state == S.MATED and st.last_event == "MATE_REACHED" and st.n_transitions == 7


def test_bound_infeasible_and_plan_failed_return_to_observe():
    c = drive_to(S.BOUND)
    c.handle(1, E.BOUND_INFEASIBLE, "tightened U empty")
    assert c.state == S.OBSERVE
    c = drive_to(S.PLAN)
    c.handle(1, E.PLAN_FAILED, "NLP infeasible")
    assert c.state == S.OBSERVE and c.t_start_ns is None


def test_table_is_unambiguous():
    seen = {}
    for s, e, d in TRANSITIONS:
        assert seen.setdefault((s, e), d) == d
