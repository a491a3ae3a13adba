"""The mission-command gate: at most once, duplicates / reordered / replays refused with a reason."""

from flight.executive.command_gate import CommandGate

S = 1_000_000_000


def test_each_command_executes_at_most_once_and_old_ones_are_refused():
    g = CommandGate(max_age_ns=5 * S)
    now = 20 * S
    assert g.check("ground", 10, now, now) is None
    assert "duplicate" in g.check("ground", 10, now, now)
    assert "stale" in g.check("ground", 9, now - S, now)
    assert "stale" in g.check("ground", 3, now - 10 * S, now)
    assert "stale" in g.check("ground", 11, now - S, now)  # newer id but older than what ran
    assert g.check("ground", 11, now + S, now + S) is None


def test_a_replayed_old_command_is_refused_even_as_the_first_one():
    g = CommandGate(max_age_ns=5 * S)
    assert "replay" in g.check("ground", 1, 0, 30 * S)
    assert g.check("ground", 1, 29 * S, 30 * S) is None


def test_sources_are_tracked_separately():
    g = CommandGate()
    assert g.check("ground", 5, S, S) is None
    assert g.check("operator", 5, S, S) is None
