"""The timing report on the wire (TimingReport v1.1) and in the session report, end to end from a
real scheduler on synthetic costs; a v1.0 report still decodes and is read without the new fields."""

from __future__ import annotations

import math
import struct

import numpy as np

from flight.executive.scheduler import LLP, MLP, Scheduler, TaskSpec
from flight.process import timing_msg
from interfaces import msgs
from interfaces.timebase import LLP_TICK_NS
from interfaces.topics import topic
from replay.mcap_io import SessionWriter
from replay.report import make_report, timing_rows
from replay.session_data import load_session

T = LLP_TICK_NS
MS = 1_000_000


def _schedule() -> Scheduler:
    """ctl: 0.4 ms x 10 every tick; slam: 1 s period, 80 ms budget, its nominal run 10 ms host (100 ms
    charged, an overrun) then degraded (5 ms -> 50 ms) for good: recover_below predicts 100 ms > 0.9 x 80."""
    ctl = TaskSpec("ctl", LLP, T, 8 * MS, "skip_next", lambda t: t, fixed_cost_ns=400_000)
    slam = TaskSpec("slam", MLP, 1000 * MS, 80 * MS, "degrade", lambda t: "n", lambda t: "d", fixed_cost_ns=10 * MS,
                    degraded_cost_ns=5 * MS, degrade_cycles=3, recover_below=0.9)  # fmt: skip
    return Scheduler([ctl, slam], mode="deterministic", llp_slowdown=10, mlp_slowdown=10, mlp_cores=2)


def _write(path, reports: list[tuple[int, msgs.TimingReport]]) -> None:
    w = SessionWriter(path, {"seed": "0", "config": "{}"})
    for i, (t, m) in enumerate(reports):
        m.header.t_sample_ns, m.header.seq, m.header.source = t, i + 1, "flight"
        w.write_message(topic("flight/timing").key, m, log_time_ns=t + 1)
    w.close()


def test_a_v11_report_carries_the_per_task_figures_into_the_session_report(tmp_path):
    s = _schedule()
    reports = []
    for k in range(int(10.5 * 1000 * MS / T)):  # 10 s: slam released at 0 .. 10 s
        s.tick(k * T)
        if k and (k * T) % (1000 * MS) < T:
            reports.append((k * T, timing_msg(s.report(k * T))))
    m = reports[-1][1]
    back = msgs.decode(msgs.encode(m), msgs.TimingReport)
    assert back.mlp_cores == 2 and back.llp_cores == 1
    slam = {tk.name: tk for tk in back.tasks}["slam"]
    assert slam.releases == 11 and slam.runs == 11 and slam.degraded_runs == 10 and slam.degrade_entries == 1
    assert slam.p50_charged_ns == 50 * MS and slam.p95_charged_ns == 100 * MS and slam.deadline_ns == 1000 * MS
    assert slam.p50_response_ns == 50 * MS and slam.overruns == 1 and slam.deadline_misses == 0

    path = tmp_path / "session.mcap"
    _write(path, reports)
    rows = {r["task"]: r for r in timing_rows(load_session(path))}
    r = rows["slam"]
    assert (r["releases"], r["runs"], r["degraded_runs"], r["degrade_entries"], r["misses"]) == (11, 11, 10, 1, 0)
    assert (r["charged_p50_ms"], r["charged_p95_ms"], r["charged_max_ms"]) == (50.0, 100.0, 100.0)
    assert (r["budget_ms"], r["deadline_ms"], r["policy"]) == (80.0, 1000.0, "degrade")
    assert rows["ctl"]["charged_p50_ms"] == 4.0 and rows["ctl"]["releases"] == rows["ctl"]["runs"]
    rep = make_report(path, tmp_path / "report")
    index = (tmp_path / "report" / "index.md").read_text()
    assert "## Timing per task" in index and "timing.png" in rep.figures
    line = next(x for x in index.splitlines() if x.startswith("| slam |"))
    assert "| 11 | 11 | 50 / 100 / 100 | 80 |" in line and "| 10 (1) | 1 |" in line, line
    assert rep.headline["degraded_runs_per_task"] == {"slam": 10}
    assert rep.headline["timing_mode"] == "deterministic; LLP 10x, 1 core; MLP 10x, 2 cores"


def test_a_v10_report_still_decodes_and_reads_without_the_new_fields(tmp_path):
    """A TimingReport as a v1.0 build sent it (envelope minor 0, none of fields 18-24 / 8-9)."""
    old = msgs.TimingReport(llp_slowdown=10.0, mlp_slowdown=10.0, mode="measured")
    old.tasks.add(name="slam", processor="MLP", period_ns=1000 * MS, budget_ns=800 * MS, runs=5, policy="skip_next",
                  max_charged_ns=900 * MS, mean_charged_ns=500 * MS, deadline_misses=1, skipped=1)  # fmt: skip
    spec = msgs.spec_of(msgs.TimingReport)
    assert spec.minor == 1
    data = struct.pack("<3sBBI", b"RDV", spec.major, 0, spec.type_id) + old.SerializeToString()
    m = msgs.decode(data, msgs.TimingReport)
    tk = m.tasks[0]
    assert (tk.runs, tk.deadline_misses, tk.releases, tk.p95_charged_ns, m.mlp_cores) == (5, 1, 0, 0, 0)
    path = tmp_path / "old.mcap"
    _write(path, [(1000 * MS, m)])
    data_s = load_session(path)
    assert not data_s.timing["slam"].v11 and int(data_s.timing_meta["mlp_cores"][-1]) == 1
    r = timing_rows(data_s)[0]
    assert r["releases"] is None and math.isnan(r["charged_p50_ms"]) and math.isnan(r["response_p95_ms"])
    assert (r["charged_max_ms"], r["charged_mean_ms"], r["deadline_ms"]) == (900.0, 500.0, 1000.0)
    assert np.isnan(data_s.timing["slam"].deadline_s)
    make_report(path, tmp_path / "report")  # draws with the mean in place of the median
    assert "| slam | MLP | skip_next | - | 5 | - / - / 900 |" in (tmp_path / "report" / "index.md").read_text()
