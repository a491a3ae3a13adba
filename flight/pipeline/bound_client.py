"""BOUND phase data: what flight asks ground's `ground/ucbound` and what it gets back.

`BoundQuery` (built by the executive from the plan and the Target statistics) and
`BoundReply` are plain data; `query_msg` / `reply_from_msg` convert them for the process
wiring (flight/process.py does the blocking query; the executive gets the reply as input).
The update-error covariances are measured in flight from the innovations of consecutive
SLAM estimates (`EstimationTask.update_covariance`); without enough of them ground uses the
estimate's own covariances. The Target state sent is the estimate propagated to the plan's start (the plan's x_ref_T
starts there), with the estimate's covariances (not grown by the propagation: the online
updates at `update_period_s` are what the bound models).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flight.models.tumble import propagate
from interfaces import msgs
from interfaces.convert import set_quat, set_vec3


@dataclass
class BoundQuery:
    request_id: int
    dt_s: float
    x_ref_T: np.ndarray  # (K, 6) [m, m/s]
    q_WT0: np.ndarray  # Target attitude at the plan start
    w_T0: np.ndarray  # [rad/s]
    p_WT: np.ndarray  # [m]
    Sigma_q: np.ndarray  # (3, 3) [rad^2]
    Sigma_w: np.ndarray  # (3, 3) [rad^2/s^2]
    Sigma_q_update: np.ndarray | None  # (3, 3) [rad^2] error of each online estimate (None: Sigma_q)
    Sigma_w_update: np.ndarray | None  # (3, 3) [rad^2/s^2]
    J_T: np.ndarray  # (3, 3) [kg m^2]
    sigma: float
    sigma_levels: tuple[float, ...]
    n_trials: int
    update_period_s: float
    inertia_rel_sigma: float
    seed: int
    timeout_s: float


@dataclass
class BoundReply:
    request_id: int
    ok: bool
    error: str = ""
    table: dict[float, np.ndarray] = field(default_factory=dict)  # sigma -> w_max (6,)
    content_hash: str = ""
    n_trials: int = 0
    compute_s: float = float("nan")
    source: str = "ground"  # "ground" or "fallback" (no reply: the configured conservative bound)


def make_query(request_id: int, plan, est_q_WT, est_w_T, est_t_ns: int, p_WT, Sigma_q, Sigma_w, J_T,
               bcfg, update_period_s: float, seed: int, update_cov=None) -> BoundQuery:  # fmt: skip
    span = max(0.0, (int(plan.t_start_ns) - int(est_t_ns)) * 1e-9)
    qs, ws = propagate(np.asarray(est_q_WT, float), np.asarray(est_w_T, float), J_T, np.array([0.0, span]))
    return BoundQuery(
        request_id=int(request_id), dt_s=float(plan.dt_s), x_ref_T=np.asarray(plan.x_ref_T, float),
        q_WT0=qs[-1], w_T0=ws[-1], p_WT=np.asarray(p_WT, float), Sigma_q=np.asarray(Sigma_q, float),
        Sigma_w=np.asarray(Sigma_w, float),
        Sigma_q_update=None if update_cov is None else np.asarray(update_cov[0], float),
        Sigma_w_update=None if update_cov is None else np.asarray(update_cov[1], float),
        J_T=np.asarray(J_T, float).reshape(3, 3), sigma=float(bcfg.sigma),
        sigma_levels=tuple(float(s) for s in bcfg.sigma_levels), n_trials=int(bcfg.n_trials),
        update_period_s=float(update_period_s), inertia_rel_sigma=float(bcfg.inertia_rel_sigma), seed=int(seed),
        timeout_s=float(bcfg.timeout_s),
    )  # fmt: skip


def query_msg(q: BoundQuery) -> msgs.UcBoundRequest:
    m = msgs.UcBoundRequest(request_id=q.request_id, dt_s=q.dt_s, n_steps=len(q.x_ref_T), n_trials=q.n_trials,
                            sigma_level=q.sigma, update_period_s=q.update_period_s, seed=q.seed,
                            inertia_rel_sigma=q.inertia_rel_sigma)  # fmt: skip
    m.x_ref_T.extend(q.x_ref_T.ravel().tolist())
    set_quat(m.q_WT0, q.q_WT0)
    set_vec3(m.w_T0, q.w_T0)
    set_vec3(m.p_WT, q.p_WT)
    m.cov_att_T.extend(q.Sigma_q.ravel().tolist())
    m.cov_w_T.extend(q.Sigma_w.ravel().tolist())
    m.J_T.extend(q.J_T.ravel().tolist())
    if q.Sigma_q_update is not None and q.Sigma_w_update is not None:
        m.cov_att_update_T.extend(q.Sigma_q_update.ravel().tolist())
        m.cov_w_update_T.extend(q.Sigma_w_update.ravel().tolist())
    m.sigma_levels.extend(q.sigma_levels)
    return m


def reply_from_msg(m: msgs.UcBoundReply | None, request_id: int) -> BoundReply:
    if m is None:
        return BoundReply(request_id, False, "no reply from ground/ucbound (timeout)")
    if not m.ok:
        return BoundReply(request_id, False, m.error or "ground replied ok=false")
    levels = list(m.sigma_levels)
    w = np.asarray(m.w_table, float)
    table: dict[float, np.ndarray] = {}
    if levels and len(w) == 6 * len(levels):
        for i, s in enumerate(levels):
            table[float(s)] = w[6 * i : 6 * i + 6].copy()
    elif len(m.w_max) == 6:
        table[float(m.sigma_level)] = np.asarray(m.w_max, float)
    if not table or any(not np.all(np.isfinite(v)) for s, v in table.items() if math.isfinite(s)):
        return BoundReply(request_id, False, f"malformed reply: {len(levels)} levels, {len(w)} table entries")
    return BoundReply(request_id, True, "", table, m.content_hash, int(m.n_trials), float(m.compute_s))
