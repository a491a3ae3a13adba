"""Scheduler accounting: charged time, rounding to ticks, preemption, misses, policies, determinism."""

from __future__ import annotations

import pytest

from flight.executive.scheduler import LLP, MLP, HostJob, HostWorker, Offload, Scheduler, TaskSpec
from interfaces.timebase import LLP_TICK_NS

T = LLP_TICK_NS  # [ns] 16 ms
MS = 1_000_000  # [ns]


class FakeCpu:
    """A thread-CPU clock the task functions advance by a chosen cost (measured mode)."""

    def __init__(self):
        self.ns = 0

    def __call__(self) -> int:
        return self.ns

    def burn(self, ns: int) -> None:
        self.ns += ns


def run(s: Scheduler, n_ticks: int, t0: int = 0) -> None:
    for k in range(n_ticks):
        s.tick(t0 + k * T)


def test_charge_is_cpu_time_times_slowdown_and_output_waits_for_next_tick():
    cpu = FakeCpu()
    seen = []

    def fn(t):
        cpu.burn(150_000)  # 0.15 ms host -> 1.5 ms at slowdown 10
        return t

    s = Scheduler(
        [TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", fn)],
        llp_slowdown=10,
        cpu_clock_ns=cpu,
        sink=lambda name, out, t_eff, t_smp: seen.append((out, t_eff)),
    )
    s.tick(0)
    assert s.output("ctl") is None  # 1.5 ms charge: not yet in effect at t = 0
    s.tick(T)
    assert s.output("ctl") == 0 and s.output_time("ctl") == T and s.output_sample_time("ctl") == 0
    rep = s.report().by_name()["ctl"]
    assert rep.runs == 2
    assert rep.max_charged_ms == pytest.approx(1.5)
    assert rep.mean_charged_ms == pytest.approx(1.5)
    assert rep.deadline_misses == 0 and rep.overruns == 0
    assert seen == [(0, T)]


def test_charge_longer_than_a_tick_rounds_up_to_the_tick_after_finish():
    cpu = FakeCpu()
    s = Scheduler(
        [TaskSpec("mpc", LLP, 13 * T, 100 * MS, "skip_next", lambda t: (cpu.burn(1_700_000), t)[1])],
        llp_slowdown=10,  # 17 ms charged: finishes at 17 ms -> effect at 32 ms
        cpu_clock_ns=cpu,
    )
    s.tick(0)
    s.tick(T)
    assert s.output("mpc") is None
    s.tick(2 * T)
    assert s.output("mpc") == 0 and s.output_time("mpc") == 2 * T


def test_zero_cost_output_takes_effect_in_the_same_tick():
    s = Scheduler([TaskSpec("a", LLP, T, MS, "skip_next", lambda t: t, fixed_cost_ns=0)], mode="deterministic")
    s.tick(0)
    assert s.output("a") == 0 and s.output_time("a") == 0


def test_slowdown_factor_scales_the_charge_per_processor():
    cpu = FakeCpu()

    def fn(t):
        cpu.burn(1 * MS)
        return 1

    tasks = [
        TaskSpec("l", LLP, 4 * T, 50 * MS, "skip_next", fn),
        TaskSpec("m", MLP, 4 * T, 50 * MS, "skip_next", fn),
    ]
    s = Scheduler(tasks, llp_slowdown=3, mlp_slowdown=7, cpu_clock_ns=cpu)
    s.tick(0)
    r = s.report().by_name()
    assert r["l"].max_charged_ms == pytest.approx(3.0)
    assert r["m"].max_charged_ms == pytest.approx(7.0)


def test_preemption_protects_the_fast_task_and_delays_the_slow_one():
    # ctl: 5 ms every 16 ms (highest rate); mpc: 72 ms every 200 ms on the same processor.
    tasks = [
        TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", lambda t: t, fixed_cost_ns=500_000),
        TaskSpec("mpc", LLP, 200 * MS, 100 * MS, "degrade", lambda t: t, fixed_cost_ns=7_200_000),
    ]
    s = Scheduler(tasks, mode="deterministic", llp_slowdown=10)
    run(s, 63)  # ~1 s
    r = s.report().by_name()
    assert r["ctl"].deadline_misses == 0 and r["ctl"].max_response_ms == pytest.approx(5.0)
    assert r["mpc"].deadline_misses == 0 and r["mpc"].overruns == 0
    # 72 ms of work with 5 ms of every 16 ms taken by ctl: done after 107 ms (closed form below)
    # 72 = 11 * 6 + 6 -> six full 11 ms slices end at 96 ms, then 5 ms of ctl, then 6 ms -> 107 ms.
    assert r["mpc"].max_response_ms == pytest.approx(107.0)
    assert r["mpc"].runs == 5  # released at 0, 208, 400, 608, 800 ms (5 Hz rounded to ticks)


def test_non_multiple_period_keeps_its_average_rate():
    rel = []
    s = Scheduler([TaskSpec("mpc", LLP, 200 * MS, 100 * MS, "skip_next", rel.append)], mode="deterministic")
    run(s, 626)  # ticks 0 .. 10.0 s inclusive
    assert len(rel) == 51 and rel[-1] == 10_000 * MS
    gaps = {b - a for a, b in zip(rel, rel[1:], strict=False)}
    assert gaps == {12 * T, 13 * T}


def test_deadline_miss_and_skip_next_policy():
    # 20 ms charge for a 16 ms task: every job overruns and is still running at the next release.
    tasks = [TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", lambda t: t, fixed_cost_ns=2 * MS)]
    s = Scheduler(tasks, mode="deterministic", llp_slowdown=10)
    run(s, 20)
    r = s.report().by_name()["ctl"]
    assert r.runs == 10 and r.skipped == 10  # every other release skipped
    assert r.overruns == 10
    assert r.deadline_misses == 10
    kinds = {e.kind for e in s.drain_events()}
    assert {"overrun", "deadline_miss", "skipped"} <= kinds


def test_skip_next_after_an_overrun_within_the_period():
    # 10 ms charge: over the 8 ms budget, done before the next release; the policy skips one.
    tasks = [TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", lambda t: t, fixed_cost_ns=1 * MS)]
    s = Scheduler(tasks, mode="deterministic", llp_slowdown=10)
    run(s, 10)
    r = s.report().by_name()["ctl"]
    assert r.runs == 5 and r.skipped == 5 and r.overruns == 5 and r.deadline_misses == 0


def test_hold_last_policy_drops_late_outputs_and_holds_the_last():
    cost = {"ns": 100_000}  # 1 ms charged: in budget

    def fn(t):
        return t

    spec = TaskSpec("nav", LLP, T, 4 * MS, "hold_last", fn, fixed_cost_ns=100_000)
    s = Scheduler([spec], mode="deterministic", llp_slowdown=10)
    s.tick(0)
    s.tick(T)
    assert s.output("nav") == 0
    spec.fixed_cost_ns = 1 * MS  # 10 ms > 4 ms budget: cut at budget, output dropped
    s.tick(2 * T)
    s.tick(3 * T)
    r = s.report().by_name()["nav"]
    assert r.overruns == 2 and r.cancelled == 2
    assert s.output("nav") == T  # the job released at T, the last one in budget
    spec.fixed_cost_ns = cost["ns"]
    s.tick(4 * T)
    s.tick(5 * T)
    assert s.output("nav") == 4 * T
    assert r.deadline_misses == 0


def test_degrade_policy_runs_the_degraded_function_then_recovers():
    calls = []

    def nominal(t):
        calls.append(("nominal", t))
        return "nominal"

    def degraded(t):
        calls.append(("degraded", t))
        return "degraded"

    spec = TaskSpec(
        "mpc", LLP, 13 * T, 100 * MS, "degrade", nominal, degraded, fixed_cost_ns=15 * MS,
        degraded_cost_ns=100_000, degrade_cycles=3,
    )  # fmt: skip
    s = Scheduler([spec], mode="deterministic", llp_slowdown=10)  # 150 ms > 100 ms budget
    s.tick(0)
    spec.fixed_cost_ns = 1 * MS  # later nominal runs fit
    run(s, 13 * 6, t0=T)
    kinds = [k for k, _ in calls]
    assert kinds[:5] == ["nominal", "degraded", "degraded", "degraded", "nominal"]
    r = s.report().by_name()["mpc"]
    assert r.overruns == 1 and r.degraded_runs == 3 and r.deadline_misses == 0


def test_exception_is_caught_counted_and_the_last_output_held():
    state = {"fail": False}

    def fn(t):
        if state["fail"]:
            raise RuntimeError("solver blew up")
        return t

    s = Scheduler([TaskSpec("ctl", LLP, T, 8 * MS, "hold_last", fn)], mode="deterministic")
    s.tick(0)
    state["fail"] = True
    s.tick(T)
    s.tick(2 * T)
    assert s.output("ctl") == 0
    r = s.report().by_name()["ctl"]
    assert r.exceptions == 2 and r.runs == 3
    ev = [e for e in s.drain_events() if e.kind == "exception"]
    assert len(ev) == 2 and "solver blew up" in ev[0].detail


def test_exception_with_degrade_policy_falls_back_to_the_degraded_function():
    def bad(t):
        raise ValueError("infeasible")

    s = Scheduler([TaskSpec("mpc", LLP, 13 * T, 100 * MS, "degrade", bad, lambda t: "pd")], mode="deterministic")
    s.tick(0)
    assert s.output("mpc") == "pd"
    assert s.report().by_name()["mpc"].exceptions == 1


def test_on_demand_task_runs_at_the_next_tick_with_budget_as_deadline():
    calls = []
    spec = TaskSpec("planner", MLP, 0, 2000 * MS, "skip_next", lambda t: calls.append(t) or "plan",
                    fixed_cost_ns=112 * MS)  # fmt: skip
    s = Scheduler([spec], mode="deterministic", mlp_slowdown=10)  # 1.12 s charged
    run(s, 10)
    assert calls == []
    assert s.request("planner", 9 * T + 1)  # between ticks: released at the next one
    run(s, 100, t0=10 * T)
    assert calls == [10 * T]
    assert s.output_time("planner") == 10 * T + 1120 * MS + (-(1120 * MS) % T)
    r = s.report().by_name()["planner"]
    assert r.runs == 1 and r.deadline_misses == 0
    # too slow: 3 s > 2 s budget -> a miss
    spec.fixed_cost_ns = 300 * MS
    s.request("planner", 110 * T)
    run(s, 300, t0=110 * T)
    r = s.report().by_name()["planner"]
    assert r.runs == 2 and r.deadline_misses == 1 and r.overruns == 1


def test_request_while_running_is_refused():
    spec = TaskSpec("planner", MLP, 0, 2000 * MS, "skip_next", lambda t: 1, fixed_cost_ns=100 * MS)
    s = Scheduler([spec], mode="deterministic")
    s.request("planner", 0)
    s.tick(0)
    assert not s.request("planner", T)
    assert s.report().by_name()["planner"].skipped == 1


def _record_run(mode: str) -> tuple[list, str]:
    """A small multi-rate system whose outputs depend on when inputs took effect."""
    board = {"nav": 0.0, "cmd": 0.0}
    outputs = []

    def nav(t):
        return board["cmd"] * 0.5 + t * 1e-9

    def tracker(t):
        return 0.1 * board["nav"] + 1.0

    def ctl(t):
        return board["nav"] * 0.01 + board["cmd"]

    def sink(name, out, t_eff, t_smp):
        if name == "ctl":
            outputs.append((t_eff, out))
        board["cmd" if name == "tracker" else name] = out

    tasks = [
        TaskSpec("nav", LLP, T, 4 * MS, "hold_last", nav, fixed_cost_ns=150_000),
        TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", ctl, fixed_cost_ns=400_000),
        TaskSpec("tracker", LLP, 200 * MS, 100 * MS, "degrade", tracker, lambda t: 0.0, fixed_cost_ns=7_200_000),
        TaskSpec("slam", MLP, 1000 * MS, 800 * MS, "skip_next", lambda t: None, fixed_cost_ns=80 * MS),
    ]
    s = Scheduler(tasks, mode=mode, llp_slowdown=10, mlp_slowdown=10, sink=sink, cpu_clock_ns=_no_clock)
    run(s, 300)
    return outputs, repr(s.report())


def _no_clock() -> int:
    raise AssertionError("deterministic mode must not read the CPU clock")


def test_deterministic_mode_is_reproducible_and_reads_no_clock():
    a, ra = _record_run("deterministic")
    b, rb = _record_run("deterministic")
    assert a == b and ra == rb
    assert len(a) > 250


def test_measured_mode_reports_nonzero_charges_from_thread_cpu_time():
    def busy(t):
        x = 0
        for i in range(2000):
            x += i
        return x

    # The real thread-CPU clock: the charge is whatever this host needs, so an overrun (and the
    # skipped tick it causes) is legitimate on a slow or loaded machine; every tick is accounted for.
    s = Scheduler([TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", busy)], llp_slowdown=10)
    run(s, 5)
    r = s.report().by_name()["ctl"]
    assert r.runs >= 1 and r.runs + r.skipped == 5
    assert r.max_charged_ms > 0.0 and r.mean_charged_ms > 0.0


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        (dict(processor="GPU"), "processor"),
        (dict(policy="retry"), "policy"),
        (dict(period_ns=5 * MS), "period"),
        (dict(budget_ns=0), "budget"),
    ],
)
def test_bad_task_declarations_are_refused(kwargs, msg):
    base = dict(name="x", processor=LLP, period_ns=T, budget_ns=MS, policy="skip_next", fn=lambda t: 0)
    base.update(kwargs)
    with pytest.raises(ValueError, match=msg):
        Scheduler([TaskSpec(**base)])


def test_ticks_must_advance_on_the_tick_grid():
    s = Scheduler([TaskSpec("a", LLP, T, MS, "skip_next", lambda t: 0)])
    s.tick(0)
    with pytest.raises(ValueError):
        s.tick(0)
    with pytest.raises(ValueError):
        s.tick(T + 1)


def test_injected_stall_charges_one_run_in_sim_time_and_is_reported():
    """`inject_stall`: the first run released at or after the time is charged the stall on top
    of its cost (not scaled by the slowdown), once; the late output, the slips and an event follow."""
    s = Scheduler([TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", lambda t: t, fixed_cost_ns=400_000)],
                  mode="deterministic", llp_slowdown=10)  # fmt: skip
    s.inject_stall("ctl", 5 * T + 1, 300 * MS)
    run(s, 40)
    ev = s.drain_events()
    inj = [e for e in ev if e.kind == "stall_injected"]
    assert len(inj) == 1 and inj[0].t_ns == 6 * T
    r = s.report().by_name()["ctl"]
    assert r.max_charged_ms == pytest.approx(304.0) and r.overruns == 1
    assert r.skipped >= 300 * MS // T - 1  # releases during the stall slipped
    # the stalled run's output takes effect at the tick after 6 T + 304 ms; nothing new before
    assert s.output_sample_time("ctl") > 6 * T and s.output_time("ctl") > 6 * T + 304 * MS
    with pytest.raises(ValueError, match="no task"):
        s.inject_stall("nope", 0, 1)


# ------------------------------------------------------------------ host offload (realtime MLP)
class FakeWorker:
    """A host worker whose computations complete only when the test says so (host wall time)."""

    def __init__(self, cpu: FakeCpu | None = None):
        self.cpu = cpu or FakeCpu()
        self.jobs: list[HostJob] = []

    def submit(self, off: Offload) -> HostJob:
        job = HostJob(off.compute)
        self.jobs.append(job)
        return job

    def complete(self) -> None:
        """The oldest computation finishes (FIFO, one at a time as on one processor)."""
        self.jobs.pop(0)._run(self.cpu, None)


def _offload_task(log: list, cost_ms: float = 10.0, period_ns: int = 1000 * MS, cpu: FakeCpu | None = None,
                  compute_ns: int = 0, policy: str = "skip_next", budget_ns: int = 800 * MS,
                  fail: bool = False):  # fmt: skip
    """An MLP task split as the pipeline's: inputs at release, computation, apply when in effect."""

    def fn(t):
        log.append(("release", t))

        def compute():
            if cpu is not None:
                cpu.burn(compute_ns)
            if fail:
                raise ValueError("bad keyframe")
            return t * 2

        def apply(r):
            log.append(("apply", r))
            return r

        return Offload(compute, apply)

    return TaskSpec("slam", MLP, period_ns, budget_ns, policy, fn, fixed_cost_ns=int(cost_ms * MS))


def _ctl_task(outs: list):
    return TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", lambda t: outs.append(t) or t, fixed_cost_ns=0)


def test_offload_without_worker_runs_all_parts_at_release_as_a_plain_task():
    log = []
    s = Scheduler([_offload_task(log)], mode="deterministic", mlp_slowdown=10)  # 100 ms charged
    s.tick(0)
    assert log == [("release", 0), ("apply", 0)] and s.output("slam") is None
    run(s, 8, T)  # finish at 100 ms -> effect at the tick at 112 ms
    assert s.output("slam") == 0 and s.output_time("slam") == 7 * T


def test_offload_joined_on_a_worker_thread_gives_the_same_outputs_and_times():
    import threading

    def outputs(workers, wait):
        log, seen, where = [], [], []
        spec = _offload_task(log)
        inner = spec.fn

        def fn(t):
            off = inner(t)
            c = off.compute
            return Offload(lambda: where.append(threading.get_ident()) or c(), off.apply)

        spec.fn = fn
        s = Scheduler([spec], mode="deterministic", sink=lambda n, o, te, ts: seen.append((o, te, ts)),
                      workers=workers, wait_for_workers=wait)  # fmt: skip
        run(s, 200)
        return seen, log, where

    ref, ref_log, ref_where = outputs(None, True)
    w = HostWorker("test-host")
    try:
        got, log, where = outputs({MLP: w}, True)
    finally:
        w.close()
    assert got == ref and log == ref_log and len(ref) == 4
    assert set(ref_where) == {threading.get_ident()} and threading.get_ident() not in set(where)


def test_realtime_host_later_than_the_charge_takes_effect_when_done_and_is_counted():
    log, ctl = [], []
    wk = FakeWorker()
    s = Scheduler([_offload_task(log), _ctl_task(ctl)], mode="deterministic", workers={MLP: wk},
                  wait_for_workers=False)  # fmt: skip
    run(s, 20)  # charged finish at 100 ms (effect tick 112 ms); the host has not finished by 304 ms
    assert log == [("release", 0)] and s.output("slam") is None
    assert ctl == [k * T for k in range(20)]  # the LLP went on ticking meanwhile
    wk.complete()
    s.tick(20 * T)
    assert log[-1] == ("apply", 0) and s.output("slam") == 0 and s.output_time("slam") == 20 * T
    rep = s.report().by_name()["slam"]
    assert rep.host_late == 1 and rep.offloaded == 1 and rep.max_host_late_ms == pytest.approx((20 - 7) * 16)
    assert [e.kind for e in s.drain_events()] == ["host_late"]


def test_realtime_host_earlier_than_the_charge_takes_effect_at_the_charged_finish():
    log = []
    wk = FakeWorker()
    s = Scheduler([_offload_task(log)], mode="deterministic", workers={MLP: wk}, wait_for_workers=False)
    s.tick(0)
    wk.complete()
    run(s, 6, T)
    assert s.output("slam") is None and log == [("release", 0)]  # apply waits for the effect time
    s.tick(7 * T)
    assert s.output("slam") == 0 and s.output_time("slam") == 7 * T and log[-1] == ("apply", 0)
    assert s.report().by_name()["slam"].host_late == 0


def test_realtime_measured_charge_is_known_at_host_completion_and_the_policy_acts():
    cpu, wcpu = FakeCpu(), FakeCpu()
    log = []
    wk = FakeWorker(wcpu)
    # 90 ms of host CPU x 10 = 900 ms > the 800 ms budget: an overrun, found at completion
    spec = _offload_task(log, cpu=wcpu, compute_ns=90 * MS)
    s = Scheduler([spec], mode="measured", mlp_slowdown=10, cpu_clock_ns=cpu, workers={MLP: wk},
                  wait_for_workers=False)  # fmt: skip
    run(s, 10)  # the host has not finished: the job holds its processor, charge unknown
    rep = s.report().by_name()["slam"]
    assert rep.runs == 0 and s.output("slam") is None
    wk.complete()
    run(s, 60, 10 * T)  # charged finish 900 ms -> effect tick 912 ms
    rep = s.report().by_name()["slam"]
    assert rep.runs == 1 and rep.max_charged_ms == pytest.approx(900.0) and rep.overruns == 1
    assert s.output("slam") == 0 and s.output_time("slam") == 57 * T and rep.host_late == 0
    run(s, 10, 70 * T)  # the release at 1 s is skipped (skip_next after the overrun)
    assert s.report().by_name()["slam"].skipped == 1 and [x for x in log if x[0] == "release"] == [("release", 0)]


def test_realtime_host_exception_is_counted_and_the_last_output_held():
    log = []
    wk = FakeWorker()
    s = Scheduler([_offload_task(log, fail=True)], mode="deterministic", workers={MLP: wk}, wait_for_workers=False)
    run(s, 3)
    wk.complete()
    run(s, 10, 3 * T)
    rep = s.report().by_name()["slam"]
    assert rep.exceptions == 1 and s.output("slam") is None and ("apply", 0) not in log
    assert any(e.kind == "exception" and "bad keyframe" in e.detail for e in s.drain_events())


def test_realtime_cancelled_job_still_applies_its_side_effects_but_not_its_output():
    log = []
    wk = FakeWorker()
    # hold_last, 20 ticks charged (320 ms) with a 160 ms period: still running at the next release
    spec = _offload_task(log, cost_ms=32.0, period_ns=10 * T, policy="hold_last", budget_ns=400 * MS)
    s = Scheduler([spec], mode="deterministic", workers={MLP: wk}, wait_for_workers=False)
    run(s, 11)  # cancelled at 160 ms
    assert s.report().by_name()["slam"].cancelled == 1
    wk.complete()  # the cancelled job's computation ends: its apply runs, its output is dropped
    s.tick(11 * T)
    assert ("apply", 0) in log and s.output("slam") is None


def test_host_worker_runs_its_jobs_in_order_on_one_thread():
    import threading

    w = HostWorker("test-host")
    seen = []
    jobs = [w.submit(Offload(lambda i=i: seen.append((i, threading.get_ident())) or i)) for i in range(5)]
    assert all(j.wait(5.0) for j in jobs)
    w.close()
    assert [i for i, _ in seen] == list(range(5)) and len({tid for _, tid in seen}) == 1
    assert [j.value for j in jobs] == list(range(5)) and all(j.ok for j in jobs)


def test_process_host_keeps_its_state_in_another_process_and_runs_in_order():
    from flight.executive.scheduler import ProcessHost

    h = ProcessHost(list, (), name="test-host")  # the host's state: a list built in its process
    try:
        jobs = [h.submit(Offload(lambda: None, remote=("append", (i,)))) for i in range(4)]
        got = h.submit(Offload(lambda: None, remote=("copy", ())))
        bad = h.submit(Offload(lambda: None, remote=("index", (99,))))
        assert all(j.wait(30.0) for j in [*jobs, got, bad])
        assert got.ok and got.value == [0, 1, 2, 3]
        assert not bad.ok and "ValueError" in bad.error  # a failing call is reported, the host goes on
        again = h.submit(Offload(lambda: None, remote=("__len__", ())))
        assert again.wait(30.0) and again.value == 4
    finally:
        h.close()


def _sleepy_offload_task(log: list, sleep_s, cost_ms: float = 10.0, **kw):
    """`_offload_task` whose computation takes `sleep_s(t)` of host wall time (a slow MLP host)."""
    import time

    spec = _offload_task(log, cost_ms=cost_ms, **kw)
    inner = spec.fn

    def fn(t):
        off = inner(t)
        c = off.compute
        return Offload(lambda: time.sleep(sleep_s(t)) or c(), off.apply)

    spec.fn = fn
    return spec


def _joined(spec, ctl=None, **kw):
    tasks = [spec] + ([_ctl_task(ctl)] if ctl is not None else [])
    w = HostWorker("test-host")
    seen = []
    s = Scheduler(tasks, mode="deterministic", workers={MLP: w}, wait_for_workers=False, join_at_effect=True,
                  sink=lambda n, o, te, ts: seen.append((n, o, te, ts)), **kw)  # fmt: skip
    return s, w, seen


def test_lockstep_join_waits_at_the_effect_tick_for_a_host_slower_than_the_charge():
    import time

    log, ctl = [], []
    s, w, seen = _joined(_sleepy_offload_task(log, lambda t: 0.3), ctl)  # 100 ms charged: effect tick 112 ms
    try:
        w0 = time.perf_counter()
        run(s, 7)  # the LLP goes on ticking while the host computes
        assert time.perf_counter() - w0 < 0.25 and ctl == [k * T for k in range(7)] and s.output("slam") is None
        s.tick(7 * T)  # the charged finish: waits for the host, then takes effect at this tick
        assert time.perf_counter() - w0 >= 0.3
    finally:
        w.close()
    assert s.output("slam") == 0 and s.output_time("slam") == 7 * T and log == [("release", 0), ("apply", 0)]
    rep = s.report().by_name()["slam"]
    assert rep.offloaded == 1 and rep.host_late == 0 and ("slam", 0, 7 * T, 0) in seen


def test_lockstep_join_gives_the_outputs_and_times_of_the_inline_run_whatever_the_host_speed():
    import random

    def inline():
        log, seen = [], []
        s = Scheduler([_offload_task(log), _ctl_task([])], mode="deterministic",
                      sink=lambda n, o, te, ts: seen.append((n, o, te, ts)))  # fmt: skip
        run(s, 200)
        return seen, [x for x in log if x[0] == "apply"]

    def joined(delays):
        log = []
        s, w, seen = _joined(_sleepy_offload_task(log, lambda t: delays.pop()), [])
        try:
            run(s, 200)
        finally:
            w.close()
        return seen, [x for x in log if x[0] == "apply"]

    rng = random.Random(3)
    ref = inline()
    assert len([x for x in ref[0] if x[0] == "slam"]) == 4
    assert joined([0.0] * 4) == ref
    assert joined([rng.uniform(0.0, 0.15) for _ in range(4)]) == ref  # sometimes later than the 7-tick charge


def test_lockstep_join_host_exception_is_counted_at_the_effect_tick():
    log = []
    s, w, _ = _joined(_sleepy_offload_task(log, lambda t: 0.05, fail=True))
    try:
        run(s, 7)
        assert s.report().by_name()["slam"].exceptions == 0  # not known before its effect tick
        s.tick(7 * T)
    finally:
        w.close()
    rep = s.report().by_name()["slam"]
    assert rep.exceptions == 1 and s.output("slam") is None and ("apply", 0) not in log
    ev = s.drain_events()
    assert [(e.t_ns, e.kind) for e in ev] == [(7 * T, "exception")] and "bad keyframe" in ev[0].detail


def test_lockstep_join_cancelled_job_applies_its_side_effects_at_its_cancellation():
    log = []
    spec = _sleepy_offload_task(log, lambda t: 0.05, cost_ms=32.0, period_ns=10 * T, policy="hold_last",
                                budget_ns=400 * MS)  # fmt: skip
    s, w, _ = _joined(spec)
    try:
        run(s, 10)
        assert ("apply", 0) not in log
        s.tick(10 * T)  # still running at its next release: cancelled, joined, side effects now
        assert ("apply", 0) in log and s.output("slam") is None
    finally:
        w.close()
    assert s.report().by_name()["slam"].cancelled == 1


def test_lockstep_join_of_a_host_that_never_answers_times_out_once_and_goes_on_as_realtime():
    log = []
    wk = FakeWorker()
    s = Scheduler([_offload_task(log)], mode="deterministic", workers={MLP: wk}, wait_for_workers=False,
                  join_at_effect=True, join_timeout_s=0.01)  # fmt: skip
    run(s, 10)
    assert [e.kind for e in s.drain_events()] == ["host_timeout"] and s.output("slam") is None
    wk.complete()
    s.tick(10 * T)
    assert s.output("slam") == 0 and s.output_time("slam") == 10 * T and s.report().by_name()["slam"].host_late == 1


def test_lockstep_join_needs_deterministic_timing_and_unjoined_workers():
    with pytest.raises(ValueError, match="join_at_effect"):
        Scheduler([_offload_task([])], mode="measured", workers={MLP: FakeWorker()}, wait_for_workers=False,
                  join_at_effect=True)  # fmt: skip
    with pytest.raises(ValueError, match="join_at_effect"):
        Scheduler([_offload_task([])], mode="deterministic", workers={MLP: FakeWorker()}, join_at_effect=True)


def test_process_host_start_reports_its_state_built():
    from flight.executive.scheduler import ProcessHost

    h = ProcessHost(list, (), name="test-host")
    try:
        ready = h.start()
        assert ready.wait(30.0) and ready.ok and ready.value is True
    finally:
        h.close()


# ------------------------------------------------------------------ cores, statistics, degrade, deadlines


def _mlp_task(name: str, cost_ms: float, period_ns: int = 1000 * MS, budget_ms: float = 900.0, **kw) -> TaskSpec:
    return TaskSpec(name, MLP, period_ns, int(budget_ms * MS), kw.pop("policy", "skip_next"), lambda t: name,
                    fixed_cost_ns=int(cost_ms * MS), **kw)  # fmt: skip


@pytest.mark.parametrize("cores, finish_ms", [(1, (64, 112)), (2, (64, 64))])
def test_cores_run_the_most_urgent_ready_jobs_in_parallel(cores, finish_ms):
    """Two MLP jobs of 50 ms charged released together: one core runs them one after the other
    (effect at the ticks after 50 and 100 ms), two cores side by side (both after 50 ms)."""
    a, b = _mlp_task("a", 5.0, period_ns=500 * MS), _mlp_task("b", 5.0)  # a: higher priority (shorter period)
    s = Scheduler([a, b], mode="deterministic", mlp_slowdown=10, mlp_cores=cores)
    run(s, 10)
    assert (s.output_time("a"), s.output_time("b")) == (finish_ms[0] * MS, finish_ms[1] * MS)
    rep = s.report(9 * T)
    assert rep.mlp_cores == cores and rep.llp_cores == 1
    assert rep.mlp_utilization == pytest.approx(100 * MS / (9 * T * cores))  # busy / (elapsed x cores)
    assert rep.by_name()["b"].max_response_ms == pytest.approx(100.0 if cores == 1 else 50.0)


def test_one_core_reproduces_the_single_processor_order():
    """A zero-cost low-priority job waits behind a running urgent one on one core (as before cores)."""
    urgent, idle = _mlp_task("urgent", 3.2, period_ns=200 * MS), _mlp_task("idle", 0.0)
    s = Scheduler([urgent, idle], mode="deterministic", mlp_slowdown=10)
    s.tick(0)
    assert s.output("idle") is None  # queued behind the 32 ms job
    run(s, 3, t0=T)
    assert s.output_time("idle") == 2 * T and s.output_time("urgent") == 2 * T


def test_percentiles_and_releases_are_exact_on_synthetic_costs():
    """Charged 1..20 ms (x10: 10..200 ms) on a 1 s period: median and p95 are observed values
    (inverted CDF: the 10th and 19th smallest), releases count every release."""
    cpu = FakeCpu()
    costs = iter(range(1, 21))

    def fn(t):
        cpu.burn(next(costs) * MS)
        return t

    s = Scheduler([TaskSpec("slam", MLP, 1000 * MS, 900 * MS, "skip_next", fn)], mode="measured",
                  mlp_slowdown=10, cpu_clock_ns=cpu)  # fmt: skip
    run(s, int(20 * 1000 * MS / T) - 1)  # 20 releases (0 .. 19 s)
    r = s.report().by_name()["slam"]
    assert r.releases == 20 and r.runs == 20
    assert (r.p50_charged_ms, r.p95_charged_ms, r.max_charged_ms) == (100.0, 190.0, 200.0)
    # response: release to the finish on the emulated processor (not rounded to the tick of its effect)
    assert (r.p50_response_ms, r.p95_response_ms) == (100.0, 190.0)


def test_degrade_stays_until_a_degraded_run_predicts_a_nominal_one_within_budget():
    """Budget 100 ms: a nominal run of 150 ms enters the degraded mode; degraded runs of 60 ms predict
    60 x 150 / 60 = 150 ms >= 0.9 x 100: it stays degraded; once they cost 30 ms (75 ms predicted) it
    returns to nominal after its degrade_cycles, and one entry was counted."""
    kinds = []
    state = {"deg_ms": 6.0}
    cpu = FakeCpu()

    def nominal(t):
        kinds.append("n")
        cpu.burn(15 * MS)
        return "n"

    def degraded(t):
        kinds.append("d")
        cpu.burn(int(state["deg_ms"] * MS))
        return "d"

    spec = TaskSpec("slam", MLP, 1000 * MS, 100 * MS, "degrade", nominal, degraded, degrade_cycles=2,
                    recover_below=0.9)  # fmt: skip
    s = Scheduler([spec], mode="measured", mlp_slowdown=10, cpu_clock_ns=cpu)
    ticks = iter(range(0, 20 * 1000 * MS, T))

    def until(t_s: float) -> None:  # tick up to (not including) t_s
        for t in ticks:
            s.tick(t)
            if t + T >= t_s * 1000 * MS:
                return

    until(5.5)  # releases at 0 .. 5 s
    assert kinds == ["n", "d", "d", "d", "d", "d"]  # stays degraded while 60 ms predicts 150 ms
    state["deg_ms"] = 3.0
    until(9.5)  # releases at 6 .. 9 s
    # the first 30 ms run predicts 75 ms (< 90): no extension; the cycles left run out, then nominal again,
    # which overruns and degrades once more
    assert kinds[6:] == ["d", "d", "n", "d"]
    r = s.report().by_name()["slam"]
    assert r.degrade_entries == 2 and r.overruns == 2 and r.deadline_misses == 0
    assert r.degraded_runs == kinds.count("d") == 8
    assert [e.kind for e in s.drain_events() if e.kind in ("degraded", "recovered")] == \
        ["degraded", "recovered", "degraded"]  # fmt: skip


def test_a_deadline_longer_than_the_period_skips_the_overlapped_release_without_a_miss():
    """Period 1 s, deadline 2 s: a 1.5 s job overlaps the release at 1 s (skipped, counted) and is not
    a miss; a 2.5 s job is (still running at 2 s after its release)."""
    costs = iter([150, 250, 10, 10])
    cpu = FakeCpu()

    def fn(t):
        cpu.burn(next(costs) * MS)
        return t

    spec = TaskSpec("slam", MLP, 1000 * MS, 3000 * MS, "skip_next", fn, deadline_ns=2000 * MS)
    s = Scheduler([spec], mode="measured", mlp_slowdown=10, cpu_clock_ns=cpu)
    run(s, int(6 * 1000 * MS / T))
    r = s.report().by_name()["slam"]
    assert r.deadline_ms == 2000.0
    assert r.runs == 3  # at 0 s (1.5 s), 2 s (2.5 s: still running at 4 s), 5 s
    assert r.skipped == 3  # 1 s and 3 s (within the deadline), 4 s (the miss's skip)
    assert r.deadline_misses == 1 and r.releases == 6


def test_a_declared_deadline_shorter_than_the_period_is_refused():
    with pytest.raises(ValueError, match="deadline"):
        TaskSpec("slam", MLP, 1000 * MS, 800 * MS, "skip_next", lambda t: t, deadline_ns=500 * MS).validate()


def test_on_effect_is_called_when_the_output_takes_effect_and_never_raises_out():
    seen = []
    spec_a = _mlp_task("a", 3.2, on_effect=lambda out, t: seen.append((out, t)))
    spec_b = _mlp_task("b", 0.0, on_effect=lambda out, t: 1 / 0)
    s = Scheduler([spec_a, spec_b], mode="deterministic", mlp_slowdown=10, mlp_cores=2)
    run(s, 4)
    assert seen == [("a", 2 * T)]  # 32 ms charged: finishes at 32 ms, effect at that tick
    r = s.report().by_name()["b"]
    assert r.exceptions == 1 and s.output("b") == "b"
    assert any(e.kind == "exception" and "on_effect" in e.detail for e in s.drain_events())


def test_request_from_on_effect_releases_a_follow_up_task_at_the_same_tick():
    s = None

    def chain(out, t):
        s.request("follow", t)

    first = _mlp_task("first", 1.6, on_effect=chain)
    follow = TaskSpec("follow", MLP, 0, 500 * MS, "skip_next", lambda t: t, fixed_cost_ns=0)
    s = Scheduler([first, follow], mode="deterministic", mlp_slowdown=10)
    run(s, 3)
    assert s.output_time("first") == T and s.output("follow") == T and s.output_time("follow") == T
    assert not s.running("follow")


def test_a_host_request_may_name_a_dotted_method_and_run_a_sequence_on_one_state():
    """`ProcessHost` requests: "est.slam.prepare_keyframe"-style paths, and SEQ runs several in order
    (the keyframe prefixed with its preparation), returning the last one's value."""
    from flight.executive.hosts import SEQ, _call

    class Inner:
        def __init__(self):
            self.log = []

        def mark(self, x):
            self.log.append(x)
            return len(self.log)

    class State:
        def __init__(self):
            self.inner = Inner()

    st = State()
    assert _call(st, "", "inner.mark", ("a",)) == 1
    assert _call(st, "", SEQ, (("inner.mark", ("b",)), ("inner.mark", ("c",)))) == 3
    assert st.inner.log == ["a", "b", "c"]
    with pytest.raises(RuntimeError, match="not built: boom"):
        _call(None, "boom", "inner.mark", ("d",))


@pytest.mark.parametrize("mode, analysis, registered", [("measured", "auto", True), ("deterministic", "auto", False),
                                                        ("deterministic", "task", True),
                                                        ("measured", "keyframe", False)])  # fmt: skip
def test_the_slam_analysis_task_is_registered_as_the_timing_config_says(mode, analysis, registered):
    from flight.config import flight_config_from_scenario
    from flight.executive.executive import FlightExecutive

    cfg = flight_config_from_scenario({"timing": {"mode": mode, "slam_analysis": analysis, "mlp_cores": 2,
                                                  "lockstep_mlp": "inline"},
                                       "flight": {"pipeline": {"enabled": True}}})  # fmt: skip
    ex = FlightExecutive(cfg)
    try:
        assert ("slam_analysis" in ex.sched.task_names()) == registered
        rep = ex.timing_report()
        assert rep.mlp_cores == 2 and rep.by_name()["slam"].policy == "degrade"
    finally:
        ex.close()
