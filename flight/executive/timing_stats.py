"""Timing accounting of the emulated processors: what the scheduler reports per task.

`TaskTiming` is one task's statistics (the shape of `msgs.TaskTiming`), `TimingReport` all
tasks' at one time. `Samples` keeps every charged time and response time of a task so that
the report can give exact percentiles (the median and the 95th percentile are observed
values: the smallest sample with at least that fraction of the samples at or below it).
A 600 s run of a 62.5 Hz task is 37 500 samples; a report sorts them once (~0.5 ms).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np


class Samples:
    """Integer samples [ns], appended in O(1); `percentiles_ms(qs)` over all of them."""

    def __init__(self) -> None:
        self._a = array("q")

    def add(self, v_ns: int) -> None:
        self._a.append(int(v_ns))

    def __len__(self) -> int:
        return len(self._a)

    def percentiles_ms(self, qs: tuple[float, ...]) -> list[float]:
        """[ms] the q-th percentiles (q in 0..100), observed values (inverted CDF); 0 without samples."""
        if not self._a:
            return [0.0] * len(qs)
        v = np.frombuffer(self._a, dtype=np.int64)
        return [float(x) / 1e6 for x in np.percentile(v, qs, method="inverted_cdf")]


@dataclass
class TaskTiming:
    """Per-task timing report (the shape of `msgs.TimingReport`'s per-task entry).

    `releases` counts every release (run or skipped); `runs` the runs charged. Charged time is
    host CPU time x the processor's slowdown (or the fixed cost); response time is release to
    finish on the emulated processor, preemption and waiting for a core included."""

    name: str
    processor: str
    period_ms: float
    budget_ms: float
    policy: str
    deadline_ms: float = 0.0  # [ms] relative deadline (the period for periodic tasks, the budget on demand)
    releases: int = 0
    runs: int = 0
    max_charged_ms: float = 0.0
    mean_charged_ms: float = 0.0
    last_charged_ms: float = 0.0
    p50_charged_ms: float = 0.0
    p95_charged_ms: float = 0.0
    max_response_ms: float = 0.0  # release to finish, including preemption
    p50_response_ms: float = 0.0
    p95_response_ms: float = 0.0
    deadline_misses: int = 0
    overruns: int = 0
    skipped: int = 0
    cancelled: int = 0
    degraded_runs: int = 0
    degrade_entries: int = 0  # times the task entered its degraded mode (policy degrade)
    exceptions: int = 0
    gc_excluded_ms: float = 0.0  # host garbage-collection time inside runs, not charged (x slowdown)
    offloaded: int = 0  # runs computed on the host worker (realtime)
    host_late: int = 0  # of those, completed on the host after their charged finish
    max_host_late_ms: float = 0.0  # [ms] host completion after the charged finish (worst)


@dataclass
class TimingReport:
    """All tasks' timing at `t_ns`. Utilization: charged time executed / (elapsed sim time x cores)."""

    t_ns: int
    mode: str
    llp_slowdown: float
    mlp_slowdown: float
    tasks: list[TaskTiming]
    llp_utilization: float = 0.0
    mlp_utilization: float = 0.0
    llp_cores: int = 1
    mlp_cores: int = 1

    def by_name(self) -> dict[str, TaskTiming]:
        return {t.name: t for t in self.tasks}
