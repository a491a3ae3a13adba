"""Ground's mission commander: scripted commands, sent again until flight shows them taken."""

from __future__ import annotations

import pytest

from ground.config import GroundConfig
from ground.process import MissionCommander
from interfaces import msgs
from interfaces.config import ConfigError, build

S = 1_000_000_000  # [ns]
TICK = 16_000_000  # [ns]


def run(cmdr: MissionCommander, t_end_s: float, ack_at_s: float | None = None, state=msgs.MissionState.MISSION_OBSERVE):
    sent = []
    for k in range(int(t_end_s * S / TICK)):
        t = k * TICK
        if ack_at_s is not None and t >= ack_at_s * S:
            cmdr.acknowledge(state)
        sent += [(t, c) for c in cmdr.step(t)]
    return sent


def commander(**mission) -> MissionCommander:
    return MissionCommander(build(GroundConfig, {"mission": mission}, "ground"))


def test_start_is_sent_again_with_the_same_id_and_time_until_flight_leaves_idle():
    sent = run(commander(start_at_s=0.5), 6.0, ack_at_s=3.2)
    assert [t / S for t, _ in sent] == pytest.approx([0.5, 1.5, 2.5], abs=0.05)  # on ticks; then OBSERVE shows
    assert {c.command_id for _, c in sent} == {1} and {c.header.t_sample_ns for _, c in sent} == {sent[0][0]}
    assert all(c.kind == msgs.MISSION_CMD_START for _, c in sent)


def test_an_unacknowledged_command_stops_after_resend_for_s_and_idle_is_no_acknowledgement():
    sent = run(commander(start_at_s=0.5, resend_for_s=5.0), 30.0, ack_at_s=0.0, state=msgs.MissionState.MISSION_IDLE)
    assert len(sent) == 5 and sent[-1][0] < 5.5 * S


def test_abort_is_taken_only_when_flight_reports_abort():
    cmdr = commander(start_at_s=0.2, abort_at_s=1.0)
    sent = run(cmdr, 4.0, ack_at_s=0.5, state=msgs.MissionState.MISSION_OBSERVE)  # START taken, not ABORT
    aborts = [c for _, c in sent if c.kind == msgs.MISSION_CMD_ABORT]
    assert len(sent) == 1 + 3 and len(aborts) == 3 and {c.command_id for c in aborts} == {2}
    cmdr.acknowledge(msgs.MissionState.MISSION_ABORT)
    assert cmdr.step(10 * S) == []


def test_resend_for_zero_sends_each_command_once():
    assert len(run(commander(start_at_s=0.5, resend_for_s=0.0), 10.0)) == 1


def test_a_resend_window_past_flights_command_age_limit_is_refused():
    with pytest.raises(ConfigError, match="resend_for_s"):
        build(GroundConfig, {"mission": {"resend_for_s": 40.0}}, "ground")
