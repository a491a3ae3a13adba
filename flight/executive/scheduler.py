"""Rate-group scheduler for two emulated Astrobee processors (LLP and MLP), in sim time.

Each task declares a period (0 = on demand), a budget, a processor and an overrun policy.
When a task is released its function runs at once on the host, on the inputs of its release
time, and the host thread CPU time of that run (`time.thread_time_ns`, the one host-clock read
allowed in flight, here in the executive's accounting only) times the processor's slowdown
factor is its *charged* time. In deterministic mode the charge is a fixed cost per task from
the config instead, so a run is reproducible to the byte.

The charge is then executed on an emulated processor with preemptive fixed-priority
scheduling (rate monotonic: shorter period = higher priority; on-demand tasks lowest, in
declaration order), in sim time. A processor has `cores` cores (default 1; global scheduling:
the `cores` most urgent ready jobs run, a job on one core at a time). A job's output takes
effect only at its finish time rounded up to the next LLP tick; until then consumers see the
previous output (zero-order hold). Per task the
scheduler counts releases, runs, charged and response time (max, mean, median, 95th
percentile: `timing_stats.py`), deadline misses (not finished by its deadline: the next release,
or `deadline_ns` after its release when declared, or its budget for on-demand tasks), overruns
(charge above budget), exceptions, skipped releases, degraded runs and entries into the
degraded mode, as F Prime's rate groups report max time and cycle slips.

Overrun policies (what happens when a job is charged more than its budget, or is still
running at its task's next release, a cycle slip):
  - ``skip_next``: the late job runs on (its output arrives late); the next release is skipped.
  - ``hold_last``: a job charged above its budget is cut at the budget and its output dropped;
    one still running at the next release is cancelled; consumers hold the last output that
    came in time.
  - ``degrade``: the late job runs on; the next ``degrade_cycles`` releases run the task's
    cheaper degraded function instead (with none, they are skipped). With ``recover_below``
    > 0 the task returns to its nominal function only when a degraded run predicts a nominal
    one within that fraction of the budget: its charge times the nominal/degraded ratio seen
    when the mode was entered (the last nominal run's charge over the first degraded run's);
    otherwise it stays degraded for ``degrade_cycles`` more releases.
A periodic task with a declared deadline longer than its period (`deadline_ns`) may overlap
its next release: that release is skipped (counted, an event; degrade: the degraded mode is
entered), and only a job not finished by its deadline is a miss.

Nothing raises out of a task: an exception is caught, counted, reported as an event, and the
task's fallback applies (``hold_last``/``skip_next``: no new output, consumers hold the last;
``degrade``: the degraded function's output for this release, if it has one).

Fault injection (`inject_stall`, config `flight.faults`): one run of a task is charged a
given extra time, so the task stalls its processor in sim time, reproducibly in either mode.

`on_effect(output, t_ns)` of a task is called when one of its outputs takes effect (main
thread, in the tick): the executive releases follow-up on-demand tasks from there.

Host offload (realtime; the hosts are in `hosts.py`): a task's function may return an
`Offload` instead of its output: it has snapshotted its inputs (on the main thread, at
release), `compute()` is the computation and `apply(result)` turns the result into the output
and does its side effects (events, state other tasks read) on the main thread. Without a
`HostWorker` (lockstep) the three parts run at once, at release, as one run. With one whose results
are not waited for (realtime), the computation runs on the worker (`HostWorker`, a thread, or
`ProcessHost`, a process: one per emulated processor, FIFO, so its jobs stay sequential as on
one processor) and the main thread goes on
ticking: the job takes effect at the first tick at or after max(charged finish, host
completion), where `apply` runs; a host completion later than the charged finish is counted
(`host_late`, an event), not waited for. In measured mode the charge (prepare + compute CPU
time) is known only at the host completion: until then the job occupies its emulated
processor, and then it finishes at its charged time or at once if that has passed.

Lockstep offload (`join_at_effect`, deterministic mode only): the computation is submitted at
release as in realtime, so the MLP host computes while the loop goes on ticking the LLP, but a
job whose charged finish has come is *waited for* (blocking) instead of running late: `apply`
runs at its effect tick, which the fixed charge fixes at release. The host computes on the
release's inputs, FIFO, so the outputs and their times are the same whatever the host's speed
(a cancelled job is joined at its cancellation). Against the inline run only the time of
`apply`'s side effects moves, from release to effect (as in realtime).

Host garbage-collection time inside a run is an artefact of running the flight code in
Python; it is measured with the collector's callbacks, excluded from the charge and reported
per task (`gc_excluded_ms`).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flight.executive.hosts import SEQ, HostJob, HostWorker, Offload, ProcessHost, _gc_clock
from flight.executive.timing_stats import Samples, TaskTiming, TimingReport
from interfaces.timebase import LLP_TICK_NS, ceil_to_tick

__all__ = ["LLP", "MLP", "PROCESSORS", "POLICIES", "MODES", "SEQ", "HostJob", "HostWorker", "Offload", "ProcessHost",
           "TaskSpec", "TaskTiming", "TimingReport", "SchedEvent", "Scheduler"]  # fmt: skip

LLP = "LLP"
MLP = "MLP"
_UNKNOWN_NS = 1 << 62  # [ns] processor time of an offloaded measured run until its charge is known
PROCESSORS = (LLP, MLP)
POLICIES = ("skip_next", "hold_last", "degrade")
MODES = ("measured", "deterministic")
_PCT = (50.0, 95.0)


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
    # [ns] relative deadline; 0 = the next release (periodic) or the budget (on demand)
    deadline_ns: int = 0
    # degrade policy: back to nominal only when a degraded run predicts a nominal one below this x budget
    # (0 = after degrade_cycles regardless; see the module docstring)
    recover_below: float = 0.0
    on_effect: Callable[[Any, int], None] | None = None  # (output, t_ns) when an output takes effect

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
        if self.deadline_ns < 0 or (self.period_ns and 0 < self.deadline_ns < self.period_ns):
            raise ValueError(f"task {self.name}: deadline {self.deadline_ns} ns must be 0 or at least the period")
        if self.recover_below < 0:
            raise ValueError(f"task {self.name}: recover_below must be >= 0")


@dataclass
class SchedEvent:
    """Something the executive reports as an event (overrun, miss, exception, ...)."""

    t_ns: int
    task: str
    kind: str  # "deadline_miss", "overrun", "exception", "skipped", "cancelled", "degraded", "recovered"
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
    host: HostJob | None = None  # offloaded computation (realtime), until collected
    apply: Callable[[Any], Any] | None = None  # its main-thread part, run when it takes effect
    prep_cpu_ns: int = 0  # [ns] measured mode: CPU time of the release part (charged with the host's)
    executed_ns: int = 0  # [ns] emulated processor time given to the job so far
    cancelled: bool = False
    accounted: bool = True  # charge known and accounted (measured-mode offloads: at host completion)
    done_wall: bool = True  # the host part has completed (always, without offload)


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
    degraded_mode: bool = False  # in the degraded mode (entered on an overrun, left at a nominal release)
    last_nominal_ns: int = 0  # [ns] charge of the last nominal run accounted
    entry_degraded_ns: int = 0  # [ns] charge of the first degraded run of the current degraded mode
    current: _Job | None = None
    last_output: Any = None
    last_output_ns: int | None = None  # [ns] when the last output took effect
    last_sample_ns: int | None = None  # [ns] release time of the last output that took effect
    charged: Samples = field(default_factory=Samples)
    response: Samples = field(default_factory=Samples)


@dataclass
class _Processor:
    name: str
    slowdown: float
    cores: int = 1
    time_ns: int = 0  # [ns] emulated processor time up to which jobs have been executed
    busy_ns: int = 0  # [ns] total charged time executed (summed over cores)
    queue: list[_Job] = field(default_factory=list)


class Scheduler:
    """Emulated LLP/MLP scheduler in sim time.

    Inputs: `tick(t_ns)` once per LLP tick (t_ns a multiple of the tick, ascending),
    `request(name, t_ns)` to release an on-demand task. `llp_cores`/`mlp_cores`: cores per
    emulated processor (global fixed-priority scheduling over them). `workers` ({processor: HostWorker}):
    where tasks returning an `Offload` compute; `wait_for_workers` False (realtime): their
    results are not waited for (see the module docstring), True: joined at release;
    `join_at_effect` (with False, deterministic mode): joined at the tick they take effect, waiting
    at most `join_timeout_s` of host time (after that, for the rest of the run, as in realtime).
    Outputs: `output(name)` (the last output that has taken effect), `report(t_ns)`, `drain_events()`,
    and the optional `sink` callback `sink(name, output, t_effect_ns, t_sample_ns)` called when an
    output takes effect.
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
        workers: dict[str, Any] | None = None,
        wait_for_workers: bool = True,
        join_at_effect: bool = False,
        join_timeout_s: float = 600.0,
        llp_cores: int = 1,
        mlp_cores: int = 1,
    ):
        if mode not in MODES:
            raise ValueError(f"timing mode {mode!r} not one of {MODES}")
        if join_at_effect and (wait_for_workers or mode != "deterministic"):
            # measured: the charge, so the effect time, is known only once the host has computed
            raise ValueError("join_at_effect needs wait_for_workers=False and deterministic mode")
        if llp_slowdown <= 0 or mlp_slowdown <= 0:
            raise ValueError("slowdown factors must be positive")
        if int(llp_cores) < 1 or int(mlp_cores) < 1:
            raise ValueError("an emulated processor needs at least one core")
        self.mode = mode
        self.tick_ns = tick_ns
        self.sink = sink
        self._cpu = cpu_clock_ns
        # GC time is measured with the real thread clock, so only when that is the task clock.
        use_gc = mode == "measured" and exclude_gc and cpu_clock_ns is time.thread_time_ns
        self._gc = _gc_clock() if use_gc else None
        self._procs = {LLP: _Processor(LLP, llp_slowdown, int(llp_cores)),
                       MLP: _Processor(MLP, mlp_slowdown, int(mlp_cores))}  # fmt: skip
        self._tasks: dict[str, _TaskState] = {}
        self._events: list[SchedEvent] = []
        self._t_ns: int | None = None
        self._t0_ns: int | None = None
        self._pending: list[_Job] = []
        self._stalls: dict[str, tuple[int, int]] = {}  # task -> (from [ns], extra charge [ns])
        # Host workers per processor (`HostWorker` or a fake with `submit(fn) -> HostJob`-like).
        self._workers: dict[str, Any] = dict(workers or {})
        self._async = bool(self._workers) and not wait_for_workers
        self._join = self._async and join_at_effect
        self._join_timeout_s = float(join_timeout_s)
        self._offloaded: list[_Job] = []  # jobs whose host computation is not collected yet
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
                deadline_ms=(spec.deadline_ns or spec.period_ns or spec.budget_ns) / 1e6,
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

    def running(self, name: str) -> bool:
        """Whether a job of `name` has been released and not finished (or cancelled) yet."""
        ts = self._tasks[name]
        return ts.current is not None and ts.current.finish_ns is None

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
        if not self._join:  # joined jobs are collected when they take effect (`_deliver`)
            self._collect(t_ns)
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
            s.p50_charged_ms, s.p95_charged_ms = ts.charged.percentiles_ms(_PCT)
            s.p50_response_ms, s.p95_response_ms = ts.response.percentiles_ms(_PCT)
            tasks.append(TaskTiming(**vars(s)))
        lp, mp = self._procs[LLP], self._procs[MLP]
        return TimingReport(
            t_ns=t or 0,
            mode=self.mode,
            llp_slowdown=lp.slowdown,
            mlp_slowdown=mp.slowdown,
            tasks=tasks,
            llp_utilization=lp.busy_ns / (elapsed * lp.cores),
            mlp_utilization=mp.busy_ns / (elapsed * mp.cores),
            llp_cores=lp.cores,
            mlp_cores=mp.cores,
        )

    def task_names(self) -> list[str]:
        return list(self._order)

    # --------------------------------------------------------------- internals
    def _release(self, ts: _TaskState, t_ns: int) -> None:
        spec = ts.spec
        nominal_ns = ts.next_release_ns
        ts.stats.releases += 1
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
        if job is not None and job.finish_ns is None and t_ns < job.deadline_ns:
            # Overlap within a declared deadline longer than the period: this release is skipped.
            ts.skip_pending = 0
            if spec.policy == "degrade":
                self._degrade(ts, t_ns, "previous job still running within its deadline")
            self._skip(ts, t_ns, "previous job still running (within its deadline)")
            return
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
                    self._degrade(ts, t_ns, "previous job still running at its next release")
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
        elif ts.degraded_mode:
            ts.degraded_mode = False
            self._event(t_ns, spec.name, "recovered", "nominal function again")
        output, ok, cpu_ns = self._run(spec, fn, t_ns, inline_offload=not self._async)
        off = output if ok and isinstance(output, Offload) else None
        if not ok:
            ts.stats.exceptions += 1
            if spec.policy == "degrade" and spec.degraded_fn is not None and not degraded:
                output, ok, cpu2 = self._run(spec, spec.degraded_fn, t_ns)
                cpu_ns += cpu2
                degraded = True
                self._degrade(ts, t_ns, "exception in the nominal function", spec.degrade_cycles - 1)
                if not ok:
                    ts.stats.exceptions += 1
        proc = self._procs[spec.processor]
        known = off is None or self.mode == "deterministic"  # measured offloads: at host completion
        if self.mode == "deterministic":
            cpu_ns = spec.degraded_cost_ns if degraded else spec.fixed_cost_ns
        stall_ns = 0
        stall = self._stalls.get(spec.name)
        if stall is not None and t_ns >= stall[0]:
            del self._stalls[spec.name]
            stall_ns = stall[1]
            self._event(t_ns, spec.name, "stall_injected", f"run charged {stall[1] / 1e6:.1f} ms more (injected fault)")
        if spec.period_ns and spec.deadline_ns:
            deadline = ceil_to_tick(nominal_ns + spec.deadline_ns, self.tick_ns)
        elif spec.period_ns:
            deadline = ceil_to_tick(ts.next_release_ns, self.tick_ns)  # done before the next release
        else:
            deadline = t_ns + (spec.deadline_ns or spec.budget_ns)
        if known:
            charged = int(round(cpu_ns * proc.slowdown)) + stall_ns
            run_ns, keep = self._account(ts, t_ns, charged, degraded)
        else:
            charged, run_ns, keep = stall_ns, _UNKNOWN_NS, True
        has_output = ok and output is not None and keep
        job = _Job(ts, t_ns, run_ns, charged, None if off is not None else output, has_output, degraded, deadline)
        if off is not None:
            job.host = self._workers[spec.processor].submit(off)
            job.apply, job.accounted, job.done_wall, job.prep_cpu_ns = off.apply, known, False, cpu_ns
            ts.stats.offloaded += 1
            self._offloaded.append(job)
        ts.current = job
        proc.queue.append(job)

    def _account(self, ts: _TaskState, t_ns: int, charged: int, degraded: bool) -> tuple[int, bool]:
        """A run's charge into the statistics and the overrun policy: (processor time it takes, output kept)."""
        spec, s = ts.spec, ts.stats
        s.runs += 1
        s.degraded_runs += int(degraded)
        s.last_charged_ms = charged / 1e6
        s.max_charged_ms = max(s.max_charged_ms, charged / 1e6)
        ts.sum_charged_ns += charged
        ts.charged.add(charged)
        run_ns, keep = charged, True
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
                run_ns, keep = spec.budget_ns, False
                s.cancelled += 1
                self._event(t_ns, spec.name, "cancelled", "cut at budget; holding last output")
            elif not degraded:
                self._degrade(ts, t_ns, f"charged {charged / 1e6:.1f} ms > budget {spec.budget_ns / 1e6:.1f} ms")
        if not degraded:
            ts.last_nominal_ns = charged
        elif spec.policy == "degrade" and spec.recover_below > 0:
            if ts.entry_degraded_ns <= 0:
                ts.entry_degraded_ns = max(1, charged)
            predicted = charged * ts.last_nominal_ns / ts.entry_degraded_ns  # the nominal function's charge now
            if predicted >= spec.recover_below * spec.budget_ns:  # not room enough for it: stay degraded
                ts.degrade_left = max(ts.degrade_left, spec.degrade_cycles)
        return run_ns, keep

    def _degrade(self, ts: _TaskState, t_ns: int, why: str, cycles: int | None = None) -> None:
        """Policy degrade: the next releases run the degraded function (an entry is counted once per mode)."""
        spec = ts.spec
        n = spec.degrade_cycles if cycles is None else cycles
        ts.degrade_left = max(ts.degrade_left, n)
        if not ts.degraded_mode:
            ts.degraded_mode = True
            ts.entry_degraded_ns = 0
            ts.stats.degrade_entries += 1
            self._event(t_ns, spec.name, "degraded", f"{why}: next {n} releases degraded")

    def _collect(self, t_ns: int) -> None:
        """Host computations completed since the last tick: their charge (measured mode), errors."""
        done = [job for job in self._offloaded if job.host.done()]
        for job in done:
            self._collect_job(job, t_ns)

    def _join_job(self, job: _Job, t_ns: int) -> None:
        """`join_at_effect`: wait for the job's host computation, then collect it. A host that has
        not answered within the timeout turns the scheduler to realtime behaviour for the run."""
        if job.host.wait(self._join_timeout_s):
            self._collect_job(job, t_ns)
        else:
            self._join = False
            why = f"no host result within {self._join_timeout_s:.0f} s: results no longer waited for"
            self._event(t_ns, job.task.spec.name, "host_timeout", why)

    def _collect_job(self, job: _Job, t_ns: int) -> None:
        """A completed host computation: its charge (measured mode), its error, a cancelled job's apply."""
        self._offloaded.remove(job)
        hj = job.host
        job.done_wall = True
        ts = job.task
        if hj.gc_ns:
            ts.stats.gc_excluded_ms += hj.gc_ns / 1e6
        if not job.accounted:
            job.accounted = True
            proc = self._procs[ts.spec.processor]
            job.charged_ns += int(round((job.prep_cpu_ns + hj.cpu_ns) * proc.slowdown))
            run_ns, kept = self._account(ts, t_ns, job.charged_ns, job.degraded)
            job.has_output = job.has_output and kept
            if job.executed_ns > run_ns:  # it held the processor past its charge while unknown
                proc.busy_ns -= job.executed_ns - run_ns
            job.remaining_ns = max(0, run_ns - job.executed_ns)
        if not hj.ok:
            ts.stats.exceptions += 1
            job.has_output = False
            self._event(t_ns, ts.spec.name, "exception", hj.error)
            if ts.spec.policy == "degrade" and ts.spec.degraded_fn is not None:
                self._degrade(ts, t_ns, "exception on the host")
        if job.cancelled and hj.ok:
            self._apply(job, t_ns)  # its side effects happen; its output is dropped

    def _apply(self, job: _Job, t_ns: int) -> None:
        """The main-thread part of an offloaded run (its output, events, shared state)."""
        fn, job.apply = job.apply, None
        try:
            job.output = fn(job.host.value)
        except Exception as exc:  # noqa: BLE001 - nothing raises out of a flight task
            job.task.stats.exceptions += 1
            job.has_output = False
            self._event(t_ns, job.task.spec.name, "exception",
                        traceback.format_exception_only(type(exc), exc)[-1].strip())  # fmt: skip
        if job.output is None:
            job.has_output = False

    def _on_effect(self, ts: _TaskState, output: Any, t_ns: int) -> None:
        try:
            ts.spec.on_effect(output, t_ns)
        except Exception as exc:  # noqa: BLE001 - nothing raises out of a flight task
            ts.stats.exceptions += 1
            self._event(t_ns, ts.spec.name, "exception",
                        "on_effect: " + traceback.format_exception_only(type(exc), exc)[-1].strip())  # fmt: skip

    def _skip(self, ts: _TaskState, t_ns: int, why: str) -> None:
        ts.stats.skipped += 1
        self._event(t_ns, ts.spec.name, "skipped", why)

    def _event(self, t_ns: int, task: str, kind: str, detail: str) -> None:
        self._events.append(SchedEvent(t_ns, task, kind, detail))

    def _run(self, spec: TaskSpec, fn: Callable[[int], Any], t_ns: int,
             inline_offload: bool = True) -> tuple[Any, bool, int]:  # fmt: skip
        """One run of `fn` (measured CPU time). An `Offload` it returns is completed here (computed
        inline, or on the processor's worker and joined) unless `inline_offload` is False."""
        measured = self.mode == "measured"
        g0 = self._gc.total_ns() if self._gc is not None else 0
        c0 = self._cpu() if measured else 0
        host_ns = 0
        try:
            out, ok = fn(t_ns), True
            if inline_offload and isinstance(out, Offload):
                worker = self._workers.get(spec.processor)
                if worker is None:
                    out = out.apply(out.compute())
                else:
                    hj = worker.submit(out)
                    hj.wait()
                    host_ns = hj.cpu_ns
                    if hj.gc_ns:
                        self._tasks[spec.name].stats.gc_excluded_ms += hj.gc_ns / 1e6
                    if not hj.ok:
                        raise RuntimeError(hj.error)
                    out = out.apply(hj.value)
        except Exception as exc:  # noqa: BLE001 - nothing raises out of a flight task
            out, ok = None, False
            self._event(t_ns, spec.name, "exception", traceback.format_exception_only(type(exc), exc)[-1].strip())
        c1 = self._cpu() if measured else 0
        gc_ns = (self._gc.total_ns() - g0) if self._gc is not None else 0
        if gc_ns:
            self._tasks[spec.name].stats.gc_excluded_ms += gc_ns / 1e6
        return out, ok, max(0, c1 - c0 - gc_ns) + (host_ns if measured else 0)

    def _cancel(self, job: _Job, t_ns: int, why: str) -> None:
        proc = self._procs[job.task.spec.processor]
        if job in proc.queue:
            proc.queue.remove(job)
        job.finish_ns = t_ns
        job.has_output = False
        job.cancelled = True
        job.task.stats.cancelled += 1
        job.task.current = None
        self._event(t_ns, job.task.spec.name, "cancelled", f"{why}; late output dropped, holding last")
        if self._join and job in self._offloaded:
            self._join_job(job, t_ns)  # its side effects at a time the host's speed does not move

    def _execute(self, proc: _Processor, until_ns: int) -> None:
        """Run queued jobs on the emulated processor (preemptive fixed priority) up to `until_ns`.

        Releases happen only at tick calls, so between two calls the ready set only shrinks:
        the most urgent ready job runs until it finishes or time reaches `until_ns`.
        """
        t = proc.time_ns
        while proc.queue:
            running = sorted(proc.queue, key=lambda j: (j.task.priority, j.release_ns))[: proc.cores]
            done = [j for j in running if j.remaining_ns == 0]
            if done:
                for job in done:
                    self._finish(proc, job, t)
                continue
            if t >= until_ns:
                break
            step = min(min(j.remaining_ns for j in running), until_ns - t)
            for job in running:
                job.remaining_ns -= step
                job.executed_ns += step
            proc.busy_ns += step * len(running)
            t += step
        proc.time_ns = max(t, until_ns)

    def _finish(self, proc: _Processor, job: _Job, t_ns: int) -> None:
        proc.queue.remove(job)
        job.finish_ns = t_ns
        s = job.task.stats
        s.max_response_ms = max(s.max_response_ms, (t_ns - job.release_ns) / 1e6)
        job.task.response.add(t_ns - job.release_ns)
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
        if self._join:
            for job in [j for j in self._pending if j.effect_ns <= t_ns and not j.done_wall]:
                self._join_job(job, t_ns)
        keep = []
        for job in self._pending:
            if job.effect_ns > t_ns or not job.done_wall:
                keep.append(job)
                continue
            ts = job.task
            if ts.current is job:
                ts.current = None
            if job.host is not None:
                if t_ns > job.effect_ns:  # the host finished after the charged time: late, not waited for
                    ts.stats.host_late += 1
                    late_ms = (t_ns - job.effect_ns) / 1e6
                    ts.stats.max_host_late_ms = max(ts.stats.max_host_late_ms, late_ms)
                    why = f"host result {late_ms:.0f} ms after its charged finish"
                    self._event(t_ns, ts.spec.name, "host_late", why)
                    job.effect_ns = t_ns
                if job.host.ok and job.apply is not None:
                    self._apply(job, t_ns)
            if job.has_output:
                ts.last_output = job.output
                ts.last_output_ns = job.effect_ns
                ts.last_sample_ns = job.release_ns
                if self.sink is not None:
                    self.sink(ts.spec.name, job.output, job.effect_ns, job.release_ns)
                if ts.spec.on_effect is not None:
                    self._on_effect(ts, job.output, t_ns)
        self._pending = keep
