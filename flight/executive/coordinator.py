"""Mission coordinator: the explicit state machine of the rendezvous pipeline (paper 3.1, 4.4).

IDLE -> OBSERVE -> CHARACTERIZE -> PLAN -> BOUND -> WAIT_FOR_START -> APPROACH -> MATED, and
SAFE_HOLD / ABORT from any state; WAIT_FOR_START goes back to PLAN when the plan under the newest
estimate, clipped into the room, would cut towards the Target (PLAN_STALE), and to OBSERVE when
re-planning did not help (PLAN_FAILED). The transitions are a table (`TRANSITIONS`, data): each
row is (from-state, event, to-state). An event that has no row for the current state is
rejected with a reason and counted; nothing raises. Every transition is recorded with its
time, event and reason.

Inputs: `handle(t_ns, event, reason)` for events from other tasks (SLAM: CHARACTERIZED; the
planner: PLAN_READY / PLAN_FAILED; the bound service: BOUND_READY / BOUND_INFEASIBLE; the
safety monitor: FAULT), `command(t_ns, name, reason)` for mission commands from ground
(start, abort, reobserve, resume), and `step(t_ns, ...)` for the events the coordinator
raises itself from time (observation period over, approach start time reached, mated).
Outputs: `state`, `mode()` (what the LLP control should do), `status(t_ns)`, and
`drain_transitions()`. State: the current state, the time it was entered, the approach start
time, the fault that caused SAFE_HOLD.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum


class State(StrEnum):
    IDLE = "IDLE"
    OBSERVE = "OBSERVE"
    CHARACTERIZE = "CHARACTERIZE"
    PLAN = "PLAN"
    BOUND = "BOUND"
    WAIT_FOR_START = "WAIT_FOR_START"
    APPROACH = "APPROACH"
    MATED = "MATED"
    SAFE_HOLD = "SAFE_HOLD"
    ABORT = "ABORT"


class Ev(StrEnum):
    # mission commands (ground)
    CMD_START = "CMD_START"
    CMD_ABORT = "CMD_ABORT"
    CMD_REOBSERVE = "CMD_REOBSERVE"
    CMD_RESUME = "CMD_RESUME"
    # pipeline progress
    OBSERVE_DONE = "OBSERVE_DONE"
    CHARACTERIZED = "CHARACTERIZED"
    CHARACTERIZE_FAILED = "CHARACTERIZE_FAILED"
    PLAN_READY = "PLAN_READY"
    PLAN_FAILED = "PLAN_FAILED"
    BOUND_READY = "BOUND_READY"
    BOUND_INFEASIBLE = "BOUND_INFEASIBLE"
    PLAN_STALE = "PLAN_STALE"  # the plan under the newest estimate, clipped into the room, nears the Target
    START_TIME_REACHED = "START_TIME_REACHED"
    MATE_REACHED = "MATE_REACHED"
    # safety
    FAULT = "FAULT"


S, E = State, Ev
_ACTIVE = (S.IDLE, S.OBSERVE, S.CHARACTERIZE, S.PLAN, S.BOUND, S.WAIT_FOR_START, S.APPROACH, S.MATED)

# (from, event, to). SAFE_HOLD and ABORT rows for "any state" are expanded below.
TRANSITIONS: tuple[tuple[State, Ev, State], ...] = (
    (S.IDLE, E.CMD_START, S.OBSERVE),
    (S.OBSERVE, E.OBSERVE_DONE, S.CHARACTERIZE),
    (S.CHARACTERIZE, E.CHARACTERIZED, S.PLAN),
    (S.CHARACTERIZE, E.CHARACTERIZE_FAILED, S.OBSERVE),
    (S.PLAN, E.PLAN_READY, S.BOUND),
    (S.PLAN, E.PLAN_FAILED, S.OBSERVE),
    (S.BOUND, E.BOUND_READY, S.WAIT_FOR_START),
    (S.BOUND, E.BOUND_INFEASIBLE, S.OBSERVE),  # paper 4.4.4: re-observe for better statistics
    (S.WAIT_FOR_START, E.START_TIME_REACHED, S.APPROACH),
    (S.WAIT_FOR_START, E.PLAN_STALE, S.PLAN),
    (S.WAIT_FOR_START, E.PLAN_FAILED, S.OBSERVE),  # still stale after the re-plans: do not start
    (S.APPROACH, E.MATE_REACHED, S.MATED),
    # ground asks for a new observation while holding at the standoff point
    (S.CHARACTERIZE, E.CMD_REOBSERVE, S.OBSERVE),
    (S.PLAN, E.CMD_REOBSERVE, S.OBSERVE),
    (S.BOUND, E.CMD_REOBSERVE, S.OBSERVE),
    (S.WAIT_FOR_START, E.CMD_REOBSERVE, S.OBSERVE),
    (S.SAFE_HOLD, E.CMD_REOBSERVE, S.OBSERVE),
    # leaving SAFE_HOLD (only when the monitor is healthy again): the old plan is stale,
    # so the pipeline resumes from a fresh observation
    (S.SAFE_HOLD, E.CMD_RESUME, S.OBSERVE),
    *((s, E.FAULT, S.SAFE_HOLD) for s in _ACTIVE),
    *((s, E.CMD_ABORT, S.ABORT) for s in (*_ACTIVE, S.SAFE_HOLD)),
)

# Guarded events: accepted only when the safety monitor reports healthy.
NEEDS_HEALTHY = frozenset({E.CMD_START, E.CMD_RESUME, E.CMD_REOBSERVE, E.START_TIME_REACHED})

COMMANDS = {"start": E.CMD_START, "abort": E.CMD_ABORT, "reobserve": E.CMD_REOBSERVE, "resume": E.CMD_RESUME}


class Mode(StrEnum):
    """What the LLP control does in a state."""

    HOLD_STANDOFF = "HOLD_STANDOFF"  # station keeping at the standoff point, pointing at the Target
    TRACK_PLAN = "TRACK_PLAN"  # tube MPC on the motion plan
    HOLD_MATE = "HOLD_MATE"  # track the mating point
    HOLD_HERE = "HOLD_HERE"  # SAFE_HOLD: hold the position where the fault happened
    RETREAT = "RETREAT"  # ABORT: back off to the abort distance and hold


MODE_OF = {
    S.IDLE: Mode.HOLD_STANDOFF,
    S.OBSERVE: Mode.HOLD_STANDOFF,
    S.CHARACTERIZE: Mode.HOLD_STANDOFF,
    S.PLAN: Mode.HOLD_STANDOFF,
    S.BOUND: Mode.HOLD_STANDOFF,
    S.WAIT_FOR_START: Mode.HOLD_STANDOFF,
    S.APPROACH: Mode.TRACK_PLAN,
    S.MATED: Mode.HOLD_MATE,
    S.SAFE_HOLD: Mode.HOLD_HERE,
    S.ABORT: Mode.RETREAT,
}


@dataclass
class Transition:
    t_ns: int
    src: State
    event: Ev
    dst: State
    reason: str


@dataclass
class Rejection:
    t_ns: int
    state: State
    event: Ev
    reason: str


@dataclass
class MissionStatus:
    """The shape of `msgs.MissionStatus`."""

    t_ns: int
    state: State
    mode: Mode
    entered_ns: int
    last_event: str
    last_reason: str
    n_transitions: int
    n_rejected: int
    t_start_ns: int | None  # approach start time from the plan
    fault: str  # the reason SAFE_HOLD was entered ("" when none)


@dataclass
class Coordinator:
    """Explicit mission state machine; see module docstring. No I/O, no clock."""

    observe_ns: int = 120_000_000_000  # [ns] observation period (paper: 120 s)
    auto_start: bool = False
    state: State = State.IDLE
    entered_ns: int = 0
    t_start_ns: int | None = None
    fault: str = ""
    history: list[Transition] = field(default_factory=list)
    rejected: list[Rejection] = field(default_factory=list)
    _table: dict = field(default_factory=dict, repr=False)
    _new: list[Transition] = field(default_factory=list, repr=False)
    _started: bool = False

    def __post_init__(self) -> None:
        table: dict[tuple[State, Ev], State] = {}
        for src, ev, dst in TRANSITIONS:
            if (src, ev) in table and table[(src, ev)] != dst:
                raise ValueError(f"transition table is ambiguous for {src.value} on {ev.value}")
            table[(src, ev)] = dst
        self._table = table

    # ------------------------------------------------------------------ inputs
    def handle(self, t_ns: int, event: Ev | str, reason: str, healthy: bool = True) -> bool:
        """Take `event` if the table has a row for it in the current state; True if taken."""
        try:
            ev = Ev(event)
        except ValueError:
            self.rejected.append(Rejection(t_ns, self.state, Ev.FAULT, f"unknown event {event!r}: {reason}"))
            return False
        dst = self._table.get((self.state, ev))
        if dst is None:
            self.rejected.append(Rejection(t_ns, self.state, ev, f"no transition from {self.state.value}: {reason}"))
            return False
        if ev in NEEDS_HEALTHY and not healthy:
            self.rejected.append(
                Rejection(t_ns, self.state, ev, f"refused while the safety monitor is tripped: {reason}")
            )
            return False
        tr = Transition(t_ns, self.state, ev, dst, reason)
        self.history.append(tr)
        self._new.append(tr)
        self.state = dst
        self.entered_ns = t_ns
        if dst == S.SAFE_HOLD:
            self.fault = reason
        elif dst == S.OBSERVE:
            self.fault = ""
            self.t_start_ns = None
        return True

    def command(self, t_ns: int, name: str, reason: str = "ground command", healthy: bool = True) -> bool:
        """A mission command from ground: start, abort, reobserve, resume."""
        ev = COMMANDS.get(name.strip().lower().replace("-", "").replace("_", ""))
        if ev is None:
            self.rejected.append(Rejection(t_ns, self.state, Ev.FAULT, f"unknown mission command {name!r}"))
            return False
        return self.handle(t_ns, ev, f"{name}: {reason}", healthy)

    def set_start_time(self, t_start_ns: int) -> None:
        """The approach start time from the motion plan."""
        self.t_start_ns = int(t_start_ns)

    def step(
        self, t_ns: int, healthy: bool = True, dist_to_mate_m: float | None = None, mated_tol_m: float = 0.02
    ) -> None:
        """Raise the time-driven events: auto start, observation over, start time, mate reached."""
        if self.auto_start and not self._started and self.state == S.IDLE:
            self._started = True
            self.handle(t_ns, Ev.CMD_START, "auto start (config)", healthy)
        if self.state == S.OBSERVE and t_ns - self.entered_ns >= self.observe_ns:
            self.handle(t_ns, Ev.OBSERVE_DONE, f"observed for {(t_ns - self.entered_ns) / 1e9:.1f} s", healthy)
        if self.state == S.WAIT_FOR_START and self.t_start_ns is not None and t_ns >= self.t_start_ns:
            self.handle(t_ns, Ev.START_TIME_REACHED, f"plan start time {self.t_start_ns / 1e9:.3f} s reached", healthy)
        if self.state == S.APPROACH and dist_to_mate_m is not None and dist_to_mate_m <= mated_tol_m:
            self.handle(t_ns, Ev.MATE_REACHED, f"{dist_to_mate_m * 100:.1f} cm from the mating point", healthy)

    # ----------------------------------------------------------------- outputs
    def mode(self) -> Mode:
        return MODE_OF[self.state]

    def status(self, t_ns: int) -> MissionStatus:
        last = self.history[-1] if self.history else None
        return MissionStatus(
            t_ns=t_ns,
            state=self.state,
            mode=self.mode(),
            entered_ns=self.entered_ns,
            last_event=last.event.value if last else "",
            last_reason=last.reason if last else "",
            n_transitions=len(self.history),
            n_rejected=len(self.rejected),
            t_start_ns=self.t_start_ns,
            fault=self.fault,
        )

    def drain_transitions(self) -> list[Transition]:
        new, self._new = self._new, []
        return new
