"""A recorded session as numpy time series per topic, for plots, exports and headline numbers.

`load_session(path)` reads a complete MCAP session, or salvages a cut one up to its last
complete chunk, and returns a `SessionData`: one `Series` (a time vector `t_s` [s, sim] and
named arrays, one row per message) per stream, `None` where the session has no such stream,
so a session without a plan still reports. Times are the messages' `header.t_sample_ns`
(when the quantity was true), falling back to the publish time. Invalid fields (all-zero
quaternions, absent vectors, arrays of the wrong length) become NaN rows.

HazCam clouds are large: they are loaded only when asked (`hazcam=True`), every
`hazcam_stride`-th frame, at most `hazcam_max_points` points each. `streams` narrows what is
decoded to the series a caller uses (the evaluator needs 4 of the 9): a complete file is read by
one pass over its chunks (`interfaces.session_scan`) that copies out only those channels.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from interfaces import msgs
from interfaces.convert import unpack_f32
from interfaces.session_scan import scan_session
from interfaces.timebase import ns_to_s
from interfaces.topics import topic
from replay.mcap_io import RecordedMessage, read_metadata, read_session, salvage

NAN3 = (np.nan, np.nan, np.nan)
NAN4 = (np.nan, np.nan, np.nan, np.nan)

SUBJECTS = {
    "truth": "plant/truth",
    "nav": "flight/nav",
    "target_estimate": "flight/target_estimate",
    "plan": "flight/plan",
    "tube": "flight/tube",
    "timing": "flight/timing",
    "status": "flight/status",
    "hazcam": "plant/hazcam",
    "ft_cmd": "flight/ft_cmd",
}
EVENT_SUBJECTS = ("plant/events", "flight/events", "ground/events")
# What `load_session` decodes unless told otherwise (HazCam clouds by their own flag).
DEFAULT_STREAMS = ("truth", "nav", "target_estimate", "plan", "tube", "timing", "status", "events")
STREAMS = tuple(SUBJECTS) + ("events",)


@dataclass
class Series:
    """Rows of one stream: `t_s` (N,) [s] and arrays with N rows each (`s["p_WC"]` is (N, 3))."""

    t_s: np.ndarray
    fields: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]

    def __contains__(self, name: str) -> bool:
        return name in self.fields

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class Plan:
    """One MotionPlan: its reference in W and T at `t_s` = t_start + k dt [s]."""

    t_pub_s: float
    plan_id: int
    t_start_s: float
    dt_s: float
    t_s: np.ndarray          # (K,) [s] sim time of each reference sample
    x_ref_W: np.ndarray      # (K, 6) [m, m/s] in W
    x_ref_T: np.ndarray      # (K, 6) [m, m/s] in T
    u_ref_W: np.ndarray      # (K, 3) [N] in W
    q_WT0: np.ndarray        # (4,) Target attitude the plan used, scalar last
    w_T0: np.ndarray         # (3,) [rad/s] in T
    p_WT: np.ndarray         # (3,) [m] Target centre of mass in W
    lut_hash: str
    solver_status: str
    feasible: bool
    solve_time_s: float
    t_estimate_s: float      # [s] time of the Target estimate (q_WT0, w_T0) the plan used

    @property
    def t_end_s(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else self.t_start_s


@dataclass
class HazCamCloud:
    t_s: float
    frame_id: int
    xyz_H: np.ndarray        # (M, 3) [m] valid points in H
    p_CH: np.ndarray         # (3,) [m] camera in C
    q_CH: np.ndarray         # (4,) scalar last, takes H vectors to C


@dataclass
class EventRow:
    t_s: float
    topic: str
    severity: str
    component: str
    code: str
    reason: str
    data: dict[str, str]


@dataclass
class TaskStats:
    """Per-task timing over the timing reports (one entry per report; cumulative counts).

    The fields after `errors` came with TimingReport v1.1 (a v1.0 session: NaN percentiles and
    deadline, zero counts; `v11` False)."""

    name: str
    processor: str
    period_s: float
    budget_s: float
    t_s: np.ndarray
    max_charged_s: np.ndarray
    mean_charged_s: np.ndarray
    runs: np.ndarray
    deadline_misses: np.ndarray
    overruns: np.ndarray
    skipped: np.ndarray
    errors: np.ndarray
    policy: str = ""
    deadline_s: float = float("nan")
    releases: np.ndarray | None = None
    p50_charged_s: np.ndarray | None = None
    p95_charged_s: np.ndarray | None = None
    max_response_s: np.ndarray | None = None
    p50_response_s: np.ndarray | None = None
    p95_response_s: np.ndarray | None = None
    degraded_runs: np.ndarray | None = None
    degrade_entries: np.ndarray | None = None
    cancelled: np.ndarray | None = None
    v11: bool = False


@dataclass
class SessionData:
    path: str
    complete: bool                       # False: salvaged from a cut file
    salvage_error: str = ""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)   # messages per key
    undecodable: int = 0
    truth: Series | None = None
    nav: Series | None = None
    target_estimate: Series | None = None
    plans: list[Plan] = field(default_factory=list)
    tube: Series | None = None
    tube_horizons: list[np.ndarray] = field(default_factory=list)  # (N+1, 6) per tube row
    timing: dict[str, TaskStats] = field(default_factory=dict)
    timing_meta: Series | None = None      # llp/mlp slowdown per report
    status: Series | None = None
    ft_cmd: Series | None = None           # commanded F_C [N], tau_C [N m] (only when asked)
    events: list[EventRow] = field(default_factory=list)
    hazcam: list[HazCamCloud] = field(default_factory=list)

    @property
    def t_range_s(self) -> tuple[float, float]:
        streams = (self.truth, self.nav, self.target_estimate, self.tube, self.status)
        ts = [s.t_s for s in streams if s is not None and len(s)]
        if not ts:
            return (0.0, 0.0)
        return (float(min(t[0] for t in ts)), float(max(t[-1] for t in ts)))


def scenario_config(data: SessionData) -> dict:
    """The scenario configuration the session was recorded with (its `rdv.session` metadata), or {}."""
    try:
        return json.loads(data.metadata.get("rdv.session", {}).get("config", "{}")) or {}
    except (ValueError, TypeError):
        return {}


def _v3(m, name: str):
    if not m.HasField(name):
        return NAN3
    v = getattr(m, name)
    return (v.x, v.y, v.z)


def _q(m, name: str):
    if not m.HasField(name):
        return NAN4
    q = getattr(m, name)
    t = (q.x, q.y, q.z, q.w)
    return NAN4 if not any(t) else t


def _arr(values, n: int) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    return a if a.size == n else np.full(n, np.nan)


def _t_s(m, rec) -> float:
    h = m.header
    t = h.t_sample_ns if h.t_sample_ns > 0 else (h.t_pub_ns if h.t_pub_ns > 0 else rec.publish_time_ns)
    return ns_to_s(int(max(t, 0)))


def _series(t: list[float], cols: dict[str, list]) -> Series | None:
    if not t:
        return None
    t_s = np.asarray(t, dtype=float)
    order = np.argsort(t_s, kind="stable")
    return Series(t_s[order], {k: np.asarray(v)[order] for k, v in cols.items()})


class _Collector:
    def __init__(self, names):
        self.t: list[float] = []
        self.cols: dict[str, list] = {n: [] for n in names}

    def add(self, t: float, **vals) -> None:
        self.t.append(t)
        for k, v in vals.items():
            self.cols[k].append(v)

    def series(self) -> Series | None:
        return _series(self.t, self.cols)


def load_session(path: str | Path, hazcam: bool = False, hazcam_stride: int = 1,
                 hazcam_max_points: int = 20_000, streams=None) -> SessionData:  # fmt: skip
    """Read a session (complete or cut) into per-topic arrays. Raises only if the file cannot be opened
    (or `streams` names an unknown stream). `streams`: the series to decode (default
    DEFAULT_STREAMS; the others stay None or empty); "hazcam" is added when `hazcam` is set."""
    path = str(path)
    names = set(DEFAULT_STREAMS if streams is None else streams)
    unknown = names - set(STREAMS)
    if unknown:
        raise ValueError(f"load_session: streams {sorted(unknown)} unknown; choose from {list(STREAMS)}")
    if hazcam:
        names.add("hazcam")
    keys = {name: topic(sub).key for name, sub in SUBJECTS.items()}
    event_keys = {topic(s).key for s in EVENT_SUBJECTS}
    wanted_set = {k for n, k in keys.items() if n in names} | (event_keys if "events" in names else set())
    data = SessionData(path=path, complete=True)
    records, counted = _records(path, data, wanted_set)

    truth = _Collector(["p_WC", "v_WC", "q_WC", "w_C", "p_WT", "v_WT", "q_WT", "w_T",
                        "clearance_m", "wall_clearance_m", "collision", "F_C", "tau_C", "p_T_MP",
                        "model_geometry_error_m"])
    nav = _Collector(["p_WC", "v_WC", "q_WC", "w_C", "sigma_p_W", "sigma_v_W", "sigma_att_C", "health"])
    est = _Collector(["q_WT", "w_T", "q_WG", "w_G", "q_GP", "p_WT", "axes_found", "inertia_ratios", "health"])
    tube = _Collector(["z_W", "x_W", "x_ref_W", "tube_halfwidth", "u_tightened_N", "x_tightened", "v_W",
                       "u_W", "w_max", "feasible", "margin", "solve_ms", "status", "tube_hash", "ucbound_hash"])
    status = _Collector(["state", "state_name", "armed", "reason", "content_hashes"])
    tmeta = _Collector(["llp_slowdown", "mlp_slowdown", "mode", "llp_cores", "mlp_cores"])
    ft = _Collector(["F_C", "tau_C"])
    tasks: dict[str, dict] = {}
    hz_i = 0
    for rec in records:
        if not counted:
            data.counts[rec.topic] = data.counts.get(rec.topic, 0) + 1
        if rec.topic not in wanted_set:
            continue
        if rec.topic == keys["hazcam"]:
            hz_i += 1
            if not hazcam or (hz_i - 1) % max(1, hazcam_stride):
                continue  # clouds are large: decode only the frames kept
        try:
            m = rec.decode()
        except msgs.DecodeError:
            data.undecodable += 1
            continue
        t = _t_s(m, rec)
        k = rec.topic
        if k == keys["truth"]:
            truth.add(t, p_WC=_v3(m, "p_WC"), v_WC=_v3(m, "v_WC"), q_WC=_q(m, "q_WC"), w_C=_v3(m, "w_C"),
                      p_WT=_v3(m, "p_WT"), v_WT=_v3(m, "v_WT"), q_WT=_q(m, "q_WT"), w_T=_v3(m, "w_T"),
                      clearance_m=m.clearance_m, wall_clearance_m=m.wall_clearance_m, collision=m.collision,
                      F_C=_v3(m, "F_C"), tau_C=_v3(m, "tau_C"), p_T_MP=_v3(m, "p_T_MP"),
                      model_geometry_error_m=m.model_geometry_error_m)
        elif k == keys["nav"]:
            nav.add(t, p_WC=_v3(m, "p_WC"), v_WC=_v3(m, "v_WC"), q_WC=_q(m, "q_WC"), w_C=_v3(m, "w_C"),
                    sigma_p_W=_v3(m, "sigma_p_W"), sigma_v_W=_v3(m, "sigma_v_W"),
                    sigma_att_C=_v3(m, "sigma_att_C"), health=int(m.health))
        elif k == keys["target_estimate"]:
            ratios = _v3(m, "inertia_ratios")
            est.add(t, q_WT=_q(m, "q_WT"), w_T=_v3(m, "w_T"), q_WG=_q(m, "q_WG"), w_G=_v3(m, "w_G"),
                    q_GP=_q(m, "q_GP"), p_WT=_v3(m, "p_WT"), axes_found=bool(m.axes_found),
                    inertia_ratios=ratios, health=int(m.health))
        elif k == keys["plan"]:
            data.plans.append(_plan(m, rec))
        elif k == keys["tube"]:
            tube.add(t, z_W=_arr(m.z_W, 6), x_W=_arr(m.x_W, 6), x_ref_W=_arr(m.x_ref_W, 6),
                     tube_halfwidth=_arr(m.tube_halfwidth, 6), u_tightened_N=_arr(m.u_tightened_N, 6),
                     x_tightened=_arr(m.x_tightened, 12), v_W=_arr(m.v_W, 3), u_W=_arr(m.u_W, 3),
                     w_max=_arr(m.w_max, 6), feasible=bool(m.feasible), margin=m.margin, solve_ms=m.solve_ms,
                     status=m.status, tube_hash=m.tube_hash, ucbound_hash=m.ucbound_hash)
            zh = np.asarray(m.z_horizon_W, dtype=float)
            data.tube_horizons.append(zh.reshape(-1, 6) if zh.size and zh.size % 6 == 0 else np.zeros((0, 6)))
        elif k == keys["timing"]:
            tmeta.add(t, llp_slowdown=m.llp_slowdown, mlp_slowdown=m.mlp_slowdown, mode=m.mode,
                      llp_cores=m.llp_cores or 1, mlp_cores=m.mlp_cores or 1)  # fmt: skip
            for tk in m.tasks:
                d = tasks.setdefault(tk.name, {"processor": tk.processor, "period_ns": tk.period_ns,
                                               "budget_ns": tk.budget_ns, "rows": []})
                d["policy"], d["deadline_ns"] = tk.policy, tk.deadline_ns
                d["rows"].append((t, tk.max_charged_ns, tk.mean_charged_ns, tk.runs, tk.deadline_misses,
                                  tk.overruns, tk.skipped, tk.errors, tk.releases, tk.p50_charged_ns,
                                  tk.p95_charged_ns, tk.max_response_ns, tk.p50_response_ns, tk.p95_response_ns,
                                  tk.degraded_runs, tk.degrade_entries, tk.cancelled))  # fmt: skip
        elif k == keys["status"]:
            status.add(t, state=int(m.state), state_name=msgs.MissionState.Name(m.state)
                       if m.state in msgs.MissionState.values() else str(m.state), armed=bool(m.armed),
                       reason=m.reason, content_hashes=m.content_hashes)
        elif k in event_keys:
            sev = msgs.Severity.Name(m.severity) if m.severity in msgs.Severity.values() else str(m.severity)
            data.events.append(EventRow(t, k.split("/", 2)[-1], sev.removeprefix("SEVERITY_"), m.component,
                                        m.code, m.reason, dict(m.data)))
        elif k == keys["ft_cmd"]:
            ft.add(t, F_C=_v3(m, "F_C"), tau_C=_v3(m, "tau_C"))
        elif k == keys["hazcam"]:
            cloud = _cloud(m, t, hazcam_max_points)
            if cloud is not None:
                data.hazcam.append(cloud)

    data.truth, data.nav, data.target_estimate = truth.series(), nav.series(), est.series()
    data.tube, data.status, data.timing_meta = tube.series(), status.series(), tmeta.series()
    data.ft_cmd = ft.series()
    if data.tube is not None and data.tube_horizons:
        order = np.argsort(np.asarray(tube.t), kind="stable")
        data.tube_horizons = [data.tube_horizons[i] for i in order]
    data.plans.sort(key=lambda p: p.t_pub_s)
    data.events.sort(key=lambda e: e.t_s)
    data.hazcam.sort(key=lambda c: c.t_s)
    for name, d in tasks.items():
        rows = np.array(sorted(d["rows"], key=lambda r: r[0]), dtype=float)
        v11 = bool(np.any(rows[:, 8] > 0))  # releases: absent (0) in a v1.0 report

        def sec(i, rows=rows, v11=v11):
            return np.where((rows[:, i] >= 0) & v11, rows[:, i] * 1e-9, np.nan)

        data.timing[name] = TaskStats(
            name, d["processor"], ns_to_s(d["period_ns"]), ns_to_s(d["budget_ns"]), rows[:, 0],
            np.where(rows[:, 1] >= 0, rows[:, 1] * 1e-9, np.nan), np.where(rows[:, 2] >= 0, rows[:, 2] * 1e-9, np.nan),
            rows[:, 3], rows[:, 4], rows[:, 5], rows[:, 6], rows[:, 7], policy=d.get("policy", ""),
            deadline_s=ns_to_s(d["deadline_ns"]) if v11 and d.get("deadline_ns") else float("nan"),
            releases=rows[:, 8], p50_charged_s=sec(9), p95_charged_s=sec(10),
            max_response_s=np.where(rows[:, 11] >= 0, rows[:, 11] * 1e-9, np.nan), p50_response_s=sec(12),
            p95_response_s=sec(13), degraded_runs=rows[:, 14], degrade_entries=rows[:, 15], cancelled=rows[:, 16],
            v11=v11)  # fmt: skip
    return data


def _records(path: str, data: SessionData, wanted: set[str]):
    """The session's messages, and whether `data.counts` is filled already. A complete file: one
    scan that counts every topic and keeps only the `wanted` ones (the library's reader when the
    file has no chunk index or the scan fails on it). A cut file: all messages salvaged, and
    `data` says so."""
    try:
        scan = scan_session(path, topics=wanted, metadata=True, publish_times=False)
    except FileNotFoundError:
        raise
    except Exception:  # noqa: BLE001 - a cut file fails in several ways
        scan = None
    if scan is not None:
        data.metadata, data.counts = scan.metadata, scan.counts
        return [RecordedMessage(m.topic, m.schema_name, m.log_time_ns, m.publish_time_ns, m.sequence, m.data)
                for m in scan.messages], True  # fmt: skip
    if _has_summary(path):
        try:
            data.metadata = read_metadata(path)
        except Exception:  # noqa: BLE001 - metadata is optional
            pass
        return read_session(path), False
    res = salvage(path)
    data.complete = False
    data.salvage_error = res.error or "no summary section"
    data.metadata = res.metadata
    return res.messages, False


def _has_summary(path: str) -> bool:
    with open(path, "rb") as f:
        try:
            return make_reader(f).get_summary() is not None
        except Exception:  # noqa: BLE001 - a cut file fails in several ways
            return False


def _plan(m, rec) -> Plan:
    n = int(m.n_steps)
    dt = float(m.dt_s)
    t0 = ns_to_s(m.t_start_ns) if m.t_start_ns >= 0 else float("nan")

    def rows(values, width):
        a = np.asarray(values, dtype=float)
        return a.reshape(n, width) if n and a.size == n * width else np.full((n, width), np.nan)

    rep = m.report if m.HasField("report") else msgs.SolverReport()
    t_pub = ns_to_s(m.header.t_pub_ns if m.header.t_pub_ns > 0 else rec.publish_time_ns)
    return Plan(t_pub, int(m.plan_id), t0, dt, t0 + dt * np.arange(n), rows(m.x_ref_W, 6), rows(m.x_ref_T, 6),
                rows(m.u_ref_W, 3), np.asarray(_q(m, "q_WT0")), np.asarray(_v3(m, "w_T0")),
                np.asarray(_v3(m, "p_WT")), m.lut_hash, rep.status, bool(rep.feasible), rep.solve_time_s,
                ns_to_s(m.t_estimate_ns) if m.t_estimate_ns > 0 else t_pub)


def _cloud(m, t: float, max_points: int) -> HazCamCloud | None:
    n = len(m.xyz_H) // 12
    if n == 0 or len(m.xyz_H) != 12 * n:
        return None
    xyz = unpack_f32(m.xyz_H, (n, 3)).astype(float)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    if len(xyz) > max_points:
        xyz = xyz[:: int(np.ceil(len(xyz) / max_points))]
    return HazCamCloud(t, int(m.frame_id), xyz, np.asarray(_v3(m, "p_CH")), np.asarray(_q(m, "q_CH")))


def interp_rows(t_query: np.ndarray, t: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of `a` (N, k) at `t_query`; NaN outside [t0, tN]."""
    t_query = np.atleast_1d(np.asarray(t_query, dtype=float))
    a2 = a.reshape(len(t), -1)
    out = np.empty((len(t_query), a2.shape[1]))
    for j in range(a2.shape[1]):
        out[:, j] = np.interp(t_query, t, a2[:, j], left=np.nan, right=np.nan)
    return out.reshape((len(t_query),) + a.shape[1:])


def nearest_rows(t_query: np.ndarray, t: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Rows of `a` at the sample nearest each query time (quaternions must not be averaged)."""
    t_query = np.atleast_1d(np.asarray(t_query, dtype=float))
    n = len(t)
    i = np.clip(np.searchsorted(t, t_query), 0, n - 1)
    j = np.clip(i - 1, 0, n - 1)
    return a[np.where(np.abs(t[j] - t_query) <= np.abs(t[i] - t_query), j, i)]
