"""Rate-group scheduler for two emulated Astrobee processors (LLP and MLP), in sim time.

Each task declares a period (0 = on demand), a budget, a processor and an overrun policy.
When a task is released its function runs at once on the host, on the inputs of its release
time, and the host thread CPU time of that run (`time.thread_time_ns`, the one host-clock read
allowed in flight, here in the executive's accounting only) times the processor's slowdown
factor is its *charged* time. In deterministic mode the charge is a fixed cost per task from
the config instead, so a run is reproducible to the byte.

The charge is then executed on an emulated single-core processor with preemptive
fixed-priority scheduling (rate monotonic: shorter period = higher priority; on-demand tasks
lowest), in sim time. A job's output takes effect only at its finish time rounded up to the
next LLP tick; until then consumers see the previous output (zero-order hold). Per task the
scheduler counts runs, charged time (max, mean), deadline misses (not finished by its next
release, or by its budget for on-demand tasks), overruns (charge above budget), exceptions,
skipped releases and degraded runs, as F Prime's rate groups report max time and cycle slips.

Overrun policies (what happens when a job is charged more than its budget, or is still
running at its task's next release, a cycle slip):
  - ``skip_next``: the late job runs on (its output arrives late); the next release is skipped.
  - ``hold_last``: a job charged above its budget is cut at the budget and its output dropped;
    one still running at the next release is cancelled; consumers hold the last output that
    came in time.
  - ``degrade``: the late job runs on; the next ``degrade_cycles`` releases run the task's
    cheaper degraded function instead (with none, they are skipped).

Nothing raises out of a task: an exception is caught, counted, reported as an event, and the
task's fallback applies (``hold_last``/``skip_next``: no new output, consumers hold the last;
``degrade``: the degraded function's output for this release, if it has one).

Fault injection (`inject_stall`, config `flight.faults`): one run of a task is charged a
given extra time, so the task stalls its processor in sim time, reproducibly in either mode.

Host garbage-collection time inside a run is an artefact of running the flight code in
Python; it is measured with the collector's callbacks, excluded from the charge and reported
per task (`gc_excluded_ms`).
"""

from __future__ import annotations

import gc
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from interfaces.timebase import LLP_TICK_NS, ceil_to_tick

LLP = "LLP"
MLP = "MLP"
PROCESSORS = (LLP, MLP)
POLICIES = ("skip_next", "hold_last", "degrade")
MODES = ("measured", "deterministic")


@dataclass
class TaskSpec:
    """A task's declaration. `fn(t_ns) -> output` reads its inputs itself (a closure over the
    blackboard) and returns its output, or None for "no new output"."""

    name: str
    processor: str  # LLP or MLP
    period_ns: int  # [ns] 0 = on demand (released by `Scheduler.request`); >= one tick otherwise
    budget_ns: int  # [ns] charge above this is an overrun
    policy: str  # one of POLICIES
    fn: Callable[[int], Any]
    degraded_fn: Callable[[int], Any] | None = None
    fixed_cost_ns: int = 0  # [ns] host-equivalent cost per run in deterministic mode (before slowdown)
    degraded_cost_ns: int = 0  # [ns] the same for the degraded function
    degrade_cycles: int = 5  # releases run degraded after an overrun
    offset_ns: int = 0  # [ns] first release time (phase)
    priority: int | None = None  # lower = more urgent; default: rate monotonic

    def validate(self) -> None:
        if self.processor not in PROCESSORS:
            raise ValueError(f"task {self.name}: processor {self.processor!r} not one of {PROCESSORS}")
        if self.policy not in POLICIES:
            raise ValueError(f"task {self.name}: policy {self.policy!r} not one of {POLICIES}")
        if self.period_ns < 0 or (self.period_ns and self.period_ns < LLP_TICK_NS):
            raise ValueError(f"task {self.name}: period {self.period_ns} ns must be 0 or at least one LLP tick")
        if self.budget_ns <= 0:
            raise ValueError(f"task {self.name}: budget must be positive, got {self.budget_ns} ns")
        if self.fixed_cost_ns < 0 or self.degraded_cost_ns < 0:
            raise ValueError(f"task {self.name}: fixed costs must be >= 0")


@dataclass
class TaskTiming:
    """Per-task timing report (the shape of `msgs.TimingReport`'s per-task entry)."""

    name: str
    processor: str
    period_ms: float
    budget_ms: float
    policy: str
    runs: int = 0
    max_charged_ms: float = 0.0
    mean_charged_ms: float = 0.0
    last_charged_ms: float = 0.0
    max_response_ms: float = 0.0  # release to finish, including preemption
    deadline_misses: int = 0
    overruns: int = 0
    skipped: int = 0
    cancelled: int = 0
    degraded_runs: int = 0
    exceptions: int = 0
    gc_excluded_ms: float = 0.0  # host garbage-collection time inside runs, not charged (x slowdown)


@dataclass
class TimingReport:
    """All tasks' timing at `t_ns`."""

    t_ns: int
    mode: str
    llp_slowdown: float
    mlp_slowdown: float
    tasks: list[TaskTiming]
    llp_utilization: float = 0.0  # charged time / elapsed sim time
    mlp_utilization: float = 0.0

    def by_name(self) -> dict[str, TaskTiming]:
        return {t.name: t for t in self.tasks}


class _GcClock:
    """Thread CPU time spent in Python's garbage collector, per thread.

    A collection that happens to start inside a task run is an artefact of emulating the flight
    code in Python (the LLP runs compiled code); the scheduler subtracts it from the run and
    reports it separately instead of charging it."""

    def __init__(self, cpu_clock_ns: Callable[[], int]):
        self._cpu = cpu_clock_ns
        self._local = threading.local()
        gc.callbacks.append(self._cb)

    def _cb(self, phase: str, info: dict) -> None:
        loc = self._local
        if phase == "start":
            loc.t0 = self._cpu()
        elif getattr(loc, "t0", None) is not None:
            loc.total = getattr(loc, "total", 0) + self._cpu() - loc.t0
            loc.t0 = None

    def total_ns(self) -> int:
        return getattr(self._local, "total", 0)


_GC_CLOCK: _GcClock | None = None


def _gc_clock() -> _GcClock:
    """The one collector hook of the process (shared by all schedulers)."""
    global _GC_CLOCK
    if _GC_CLOCK is None:
        _GC_CLOCK = _GcClock(time.thread_time_ns)
    return _GC_CLOCK


@dataclass
class SchedEvent:
    """Something the executive reports as an event (overrun, miss, exception, ...)."""

    t_ns: int
    task: str
    kind: str  # "deadline_miss", "overrun", "exception", "skipped", "cancelled", "degraded"
    detail: str


@dataclass
class _Job:
    task: _TaskState
    release_ns: int
    remaining_ns: int
    charged_ns: int
    output: Any
    has_output: bool
    degraded: bool
    deadline_ns: int
    finish_ns: int | None = None
    effect_ns: int = 0
    missed: bool = False


@dataclass
class _TaskState:
    spec: TaskSpec
    priority: int
    next_release_ns: int | None  # [ns] nominal (not yet rounded to a tick)
    stats: TaskTiming
    n_released: int = 0
    sum_charged_ns: int = 0
    skip_pending: int = 0
    degrade_left: int = 0
    current: _Job | None = None
    last_output: Any = None
    last_output_ns: int | None = None  # [ns] when the last output took effect
    last_sample_ns: int | None = None  # [ns] release time of the last output that took effect


@dataclass
class _Processor:
    name: str
    slowdown: float
    time_ns: int = 0  # [ns] emulated processor time up to which jobs have been executed
    busy_ns: int = 0  # [ns] total charged time executed
    queue: list[_Job] = field(default_factory=list)


class Scheduler:
    """Emulated LLP/MLP scheduler in sim time.

    Inputs: `tick(t_ns)` once per LLP tick (t_ns a multiple of the tick, ascending),
    `request(name, t_ns)` to release an on-demand task. Outputs: `output(name)` (the last
    output that has taken effect), `report(t_ns)`, `drain_events()`, and the optional `sink`
    callback `sink(name, output, t_effect_ns, t_sample_ns)` called when an output takes effect.
    State: per-processor job queues and per-task statistics. Reads no clock except the thread
    CPU time around task runs in measured mode (`cpu_clock_ns`, injectable for tests).
    """

    def __init__(
        self,
        tasks: list[TaskSpec],
        mode: str = "measured",
        llp_slowdown: float = 10.0,
        mlp_slowdown: float = 10.0,
        tick_ns: int = LLP_TICK_NS,
        sink: Callable[[str, Any, int, int], None] | None = None,
        cpu_clock_ns: Callable[[], int] = time.thread_time_ns,
        exclude_gc: bool = True,
    ):
        if mode not in MODES:
            raise ValueError(f"timing mode {mode!r} not one of {MODES}")
        if llp_slowdown <= 0 or mlp_slowdown <= 0:
            raise ValueError("slowdown factors must be positive")
        self.mode = mode
        self.tick_ns = tick_ns
        self.sink = sink
        self._cpu = cpu_clock_ns
        # GC time is measured with the real thread clock, so only when that is the task clock.
        use_gc = mode == "measured" and exclude_gc and cpu_clock_ns is time.thread_time_ns
        self._gc = _gc_clock() if use_gc else None
        self._procs = {LLP: _Processor(LLP, llp_slowdown), MLP: _Processor(MLP, mlp_slowdown)}
        self._tasks: dict[str, _TaskState] = {}
        self._events: list[SchedEvent] = []
        self._t_ns: int | None = None
        self._t0_ns: int | None = None
        self._pending: list[_Job] = []
        self._stalls: dict[str, tuple[int, int]] = {}  # task -> (from [ns], extra charge [ns])
        names = set()
        for spec in tasks:
            spec.validate()
            if spec.name in names:
                raise ValueError(f"duplicate task name {spec.name!r}")
            names.add(spec.name)
        # Rate monotonic order; ties by declaration order. On-demand tasks come last.
        order = sorted(
            enumerate(tasks),
            key=lambda it: (
                it[1].priority if it[1].priority is not None else (it[1].period_ns or 1 << 62),
                it[0],
            ),
        )
        for prio, (_, spec) in enumerate(order):
            stats = TaskTiming(
                name=spec.name,
                processor=spec.processor,
                period_ms=spec.period_ns / 1e6,
                budget_ms=spec.budget_ns / 1e6,
                policy=spec.policy,
            )
            first = spec.offset_ns if spec.period_ns else None
            self._tasks[spec.name] = _TaskState(spec, prio, first, stats)
        # keep declaration order for reports
        self._order = [s.name for s in tasks]

    # ------------------------------------------------------------------ inputs
    def request(self, name: str, t_ns: int) -> bool:
        """Release an on-demand task at the next tick >= t_ns. False if it is still running."""
        ts = self._tasks[name]
        if ts.current is not None and ts.current.finish_ns is None:
            ts.stats.skipped += 1
            self._events.append(SchedEvent(t_ns, name, "skipped", "requested while still running"))
            return False
        ts.next_release_ns = ceil_to_tick(t_ns, self.tick_ns)
        return True

    def inject_stall(self, name: str, at_ns: int, extra_ns: int) -> None:
        """Fault injection: the first run of `name` released at or after `at_ns` is charged
        `extra_ns` more on its processor (sim time, not scaled by the slowdown; once)."""
        if name not in self._tasks:
            raise ValueError(f"no task {name!r} to stall; tasks: {self._order}")
        if extra_ns < 0:
            raise ValueError(f"stall of {extra_ns} ns must be >= 0")
        self._stalls[name] = (int(at_ns), int(extra_ns))

    def tick(self, t_ns: int) -> None:
        """Advance the emulated processors to `t_ns`, deliver outputs due by then, release due tasks."""
        if t_ns < 0 or t_ns % self.tick_ns:
            raise ValueError(f"tick time {t_ns} ns is not a multiple of the tick {self.tick_ns} ns")
        if self._t_ns is not None and t_ns <= self._t_ns:
            raise ValueError(f"tick time {t_ns} ns does not advance past {self._t_ns} ns")
        if self._t0_ns is None:
            self._t0_ns = t_ns
            for p in self._procs.values():
                p.time_ns = t_ns
        for p in self._procs.values():
            self._execute(p, t_ns)
        self._deliver(t_ns)
        self._t_ns = t_ns
        for name in sorted(self._tasks, key=lambda n: self._tasks[n].priority):
            ts = self._tasks[name]
            if ts.next_release_ns is not None and ceil_to_tick(ts.next_release_ns, self.tick_ns) <= t_ns:
                self._release(ts, t_ns)
        # Zero-cost jobs finish at once and take effect this tick; any other job finishes
        # later and takes effect at the first tick at or after its finish.
        for p in self._procs.values():
            self._execute(p, t_ns)
        self._deliver(t_ns)

    # ----------------------------------------------------------------- outputs
    def output(self, name: str) -> Any:
        return self._tasks[name].last_output

    def output_time(self, name: str) -> int | None:
        """[ns] when the task's last output took effect (None before the first)."""
        return self._tasks[name].last_output_ns

    def output_sample_time(self, name: str) -> int | None:
        """[ns] release (input sample) time of the task's last output that took effect."""
        return self._tasks[name].last_sample_ns

    def drain_events(self) -> list[SchedEvent]:
        ev, self._events = self._events, []
        return ev

    def report(self, t_ns: int | None = None) -> TimingReport:
        t = self._t_ns if t_ns is None else t_ns
        elapsed = max(1, (t or 0) - (self._t0_ns or 0))
        tasks = []
        for name in self._order:
            ts = self._tasks[name]
            s = ts.stats
            s.mean_charged_ms = (ts.sum_charged_ns / s.runs / 1e6) if s.runs else 0.0
            tasks.append(TaskTiming(**vars(s)))
        return TimingReport(
            t_ns=t or 0,
            mode=self.mode,
            llp_slowdown=self._procs[LLP].slowdown,
            mlp_slowdown=self._procs[MLP].slowdown,
            tasks=tasks,
            llp_utilization=self._procs[LLP].busy_ns / elapsed,
            mlp_utilization=self._procs[MLP].busy_ns / elapsed,
        )

    def task_names(self) -> list[str]:
        return list(self._order)

    # --------------------------------------------------------------- internals
    def _release(self, ts: _TaskState, t_ns: int) -> None:
        spec = ts.spec
        if spec.period_ns:
            # Nominal releases at offset + k * period, each at the first tick at or after it,
            # so a 5 Hz task alternates 12 and 13 ticks and keeps its 200 ms average.
            ts.n_released += 1
            ts.next_release_ns = spec.offset_ns + ts.n_released * spec.period_ns
            while ceil_to_tick(ts.next_release_ns, self.tick_ns) <= t_ns:  # after a gap in ticks
                ts.n_released += 1
                ts.next_release_ns = spec.offset_ns + ts.n_released * spec.period_ns
        else:
            ts.next_release_ns = None
        job = ts.current
        if job is not None and job.finish_ns is None:
            # Cycle slip: the previous job is still running at this release.
            if not job.missed:
                job.missed = True
                ts.stats.deadline_misses += 1
                self._event(t_ns, spec.name, "deadline_miss", f"job released at {job.release_ns} ns still running")
            if spec.policy == "hold_last":
                self._cancel(job, t_ns, "still running at next release")
            else:
                ts.skip_pending = 0  # this skip is the one the overrun asked for
                if spec.policy == "degrade":
                    ts.degrade_left = max(ts.degrade_left, spec.degrade_cycles)
                self._skip(ts, t_ns, "previous job still running")
                return
        if ts.skip_pending > 0:
            ts.skip_pending -= 1
            self._skip(ts, t_ns, "skip after overrun")
            return
        degraded = False
        fn = spec.fn
        if ts.degrade_left > 0:
            ts.degrade_left -= 1
            if spec.degraded_fn is None:
                self._skip(ts, t_ns, "degraded: no degraded function")
                return
            degraded, fn = True, spec.degraded_fn
        output, ok, cpu_ns = self._run(spec, fn, t_ns)
        if not ok:
            ts.stats.exceptions += 1
            if spec.policy == "degrade" and spec.degraded_fn is not None and not degraded:
                output, ok, cpu2 = self._run(spec, spec.degraded_fn, t_ns)
                cpu_ns += cpu2
                degraded = True
                ts.degrade_left = max(ts.degrade_left, spec.degrade_cycles - 1)
                if not ok:
                    ts.stats.exceptions += 1
        proc = self._procs[spec.processor]
        if self.mode == "deterministic":
            cpu_ns = spec.degraded_cost_ns if degraded else spec.fixed_cost_ns
        charged = int(round(cpu_ns * proc.slowdown))
        stall = self._stalls.get(spec.name)
        if stall is not None and t_ns >= stall[0]:
            del self._stalls[spec.name]
            charged += stall[1]
            self._event(t_ns, spec.name, "stall_injected", f"run charged {stall[1] / 1e6:.1f} ms more (injected fault)")
        s = ts.stats
        s.runs += 1
        s.degraded_runs += int(degraded)
        s.last_charged_ms = charged / 1e6
        s.max_charged_ms = max(s.max_charged_ms, charged / 1e6)
        ts.sum_charged_ns += charged
        run_ns = charged
        has_output = ok and output is not None
        if charged > spec.budget_ns:
            s.overruns += 1
            self._event(
                t_ns,
                spec.name,
                "overrun",
                f"charged {charged / 1e6:.3f} ms > budget {spec.budget_ns / 1e6:.3f} ms",
            )
            if spec.policy == "skip_next":
                ts.skip_pending = 1
            elif spec.policy == "hold_last":
                # The job is cut at its budget: it occupies the processor that long and its
                # output is dropped, so consumers hold the last output that came in time.
                run_ns = spec.budget_ns
                has_output = False
                s.cancelled += 1
                self._event(t_ns, spec.name, "cancelled", "cut at budget; holding last output")
            elif not degraded:
                ts.degrade_left = max(ts.degrade_left, spec.degrade_cycles)
                self._event(t_ns, spec.name, "degraded", f"next {spec.degrade_cycles} releases degraded")
        if spec.period_ns:
            deadline = ceil_to_tick(ts.next_release_ns, self.tick_ns)  # done before the next release
        else:
            deadline = t_ns + spec.budget_ns
        job = _Job(ts, t_ns, run_ns, charged, output, has_output, degraded, deadline)
        ts.current = job
        proc.queue.append(job)

    def _skip(self, ts: _TaskState, t_ns: int, why: str) -> None:
        ts.stats.skipped += 1
        self._event(t_ns, ts.spec.name, "skipped", why)

    def _event(self, t_ns: int, task: str, kind: str, detail: str) -> None:
        self._events.append(SchedEvent(t_ns, task, kind, detail))

    def _run(self, spec: TaskSpec, fn: Callable[[int], Any], t_ns: int) -> tuple[Any, bool, int]:
        measured = self.mode == "measured"
        g0 = self._gc.total_ns() if self._gc is not None else 0
        c0 = self._cpu() if measured else 0
        try:
            out, ok = fn(t_ns), True
        except Exception as exc:  # noqa: BLE001 - nothing raises out of a flight task
            out, ok = None, False
            self._event(t_ns, spec.name, "exception", traceback.format_exception_only(type(exc), exc)[-1].strip())
        c1 = self._cpu() if measured else 0
        gc_ns = (self._gc.total_ns() - g0) if self._gc is not None else 0
        if gc_ns:
            self._tasks[spec.name].stats.gc_excluded_ms += gc_ns / 1e6
        return out, ok, max(0, c1 - c0 - gc_ns)

    def _cancel(self, job: _Job, t_ns: int, why: str) -> None:
        proc = self._procs[job.task.spec.processor]
        if job in proc.queue:
            proc.queue.remove(job)
        job.finish_ns = t_ns
        job.has_output = False
        job.task.stats.cancelled += 1
        job.task.current = None
        self._event(t_ns, job.task.spec.name, "cancelled", f"{why}; late output dropped, holding last")

    def _execute(self, proc: _Processor, until_ns: int) -> None:
        """Run queued jobs on the emulated processor (preemptive fixed priority) up to `until_ns`.

        Releases happen only at tick calls, so between two calls the ready set only shrinks:
        the most urgent ready job runs until it finishes or time reaches `until_ns`.
        """
        t = proc.time_ns
        while proc.queue:
            job = min(proc.queue, key=lambda j: (j.task.priority, j.release_ns))
            if job.remaining_ns == 0:
                self._finish(proc, job, t)
                continue
            if t >= until_ns:
                break
            step = min(job.remaining_ns, until_ns - t)
            job.remaining_ns -= step
            proc.busy_ns += step
            t += step
        proc.time_ns = max(t, until_ns)

    def _finish(self, proc: _Processor, job: _Job, t_ns: int) -> None:
        proc.queue.remove(job)
        job.finish_ns = t_ns
        s = job.task.stats
        s.max_response_ms = max(s.max_response_ms, (t_ns - job.release_ns) / 1e6)
        if t_ns > job.deadline_ns and not job.missed:
            job.missed = True
            s.deadline_misses += 1
            self._event(
                t_ns,
                job.task.spec.name,
                "deadline_miss",
                f"finished {(t_ns - job.deadline_ns) / 1e6:.3f} ms late",
            )
        job.effect_ns = ceil_to_tick(t_ns, self.tick_ns)
        self._pending.append(job)

    def _deliver(self, t_ns: int) -> None:
        keep = []
        for job in self._pending:
            if job.effect_ns > t_ns:
                keep.append(job)
                continue
            ts = job.task
            if ts.current is job:
                ts.current = None
            if job.has_output:
                ts.last_output = job.output
                ts.last_output_ns = job.effect_ns
                ts.last_sample_ns = job.release_ns
                if self.sink is not None:
                    self.sink(ts.spec.name, job.output, job.effect_ns, job.release_ns)
        self._pending = keep
