"""The uncertainty-bound service on the wire: `rdv/@v1/ground/ucbound` messages <-> ground.ucbound dataclasses."""

from __future__ import annotations

import math

import numpy as np

from ground.ucbound import UcBoundReply, UcBoundRequest, UcBoundService
from interfaces import msgs
from interfaces.convert import np3, npq, rows


def request_from_wire(m: msgs.UcBoundRequest) -> UcBoundRequest:
    """Wire request -> service request; ValueError names the field that is wrong."""
    x = rows(m.x_ref_T, 6)
    if m.n_steps and len(x) != m.n_steps:
        raise ValueError(f"x_ref_T: {len(x)} rows, n_steps says {m.n_steps}")
    for name in ("cov_att_T", "cov_w_T", "J_T"):
        if len(getattr(m, name)) != 9:
            raise ValueError(f"{name}: must have 9 entries (3x3 row-major), got {len(getattr(m, name))}")
    for name in ("cov_att_update_T", "cov_w_update_T"):
        if len(getattr(m, name)) not in (0, 9):
            raise ValueError(f"{name}: must be empty or have 9 entries, got {len(getattr(m, name))}")
    upd_q = np.asarray(m.cov_att_update_T, float).reshape(3, 3) if len(m.cov_att_update_T) else None
    upd_w = np.asarray(m.cov_w_update_T, float).reshape(3, 3) if len(m.cov_w_update_T) else None
    sigmas = tuple(m.sigma_levels) or ((m.sigma_level,) if m.sigma_level > 0 else (3.0,))
    return UcBoundRequest(
        p_T=x[:, :3], v_T=x[:, 3:], q_WT0=npq(m.q_WT0), w_T0=np3(m.w_T0),
        J_T=np.asarray(m.J_T, float).reshape(3, 3),
        Sigma_q=np.asarray(m.cov_att_T, float).reshape(3, 3), Sigma_w=np.asarray(m.cov_w_T, float).reshape(3, 3),
        dt_s=m.dt_s, update_period_s=m.update_period_s, online_updates=m.update_period_s > 0,
        Sigma_q_update=upd_q, Sigma_w_update=upd_w,
        sigma_J_rel=m.inertia_rel_sigma, n_trials=int(m.n_trials) or 1000, sigmas=sigmas,
        seed=int(m.seed), request_id=str(m.request_id),
    )


def reply_to_wire(r: UcBoundReply, request_id: int, sigma_level: float, compute_s: float) -> msgs.UcBoundReply:
    out = msgs.UcBoundReply(request_id=request_id, ok=r.ok, error=r.error, n_trials=r.n_trials,
                            compute_s=compute_s, content_hash=r.content_hash, n_updates=r.n_updates)
    if r.ok:
        out.sigma_levels.extend(float(s) for s in r.sigmas)
        out.w_table.extend(float(v) for v in np.asarray(r.w_step).ravel())
        level = sigma_level if sigma_level in r.sigmas else r.sigmas[0]
        out.sigma_level = level if math.isfinite(level) else 0.0
        out.w_max.extend(float(v) for v in r.w_max(level))
    return out


class UcBoundServer:
    """Wire-level handler around UcBoundService: never raises; bad requests get ok=false and a reason.

    `host_time_s` is the clock used to report compute time (passed in; the process gives a
    monotonic clock).
    """

    def __init__(self, service: UcBoundService, host_time_s):
        self.service = service
        self._now = host_time_s

    def handle(self, m: msgs.UcBoundRequest) -> msgs.UcBoundReply:
        t0 = self._now()
        try:
            req = request_from_wire(m)
        except Exception as exc:  # noqa: BLE001 - reply with the reason
            return msgs.UcBoundReply(request_id=m.request_id, ok=False, error=f"bad request: {exc}")
        reply = self.service.handle(req)
        level = m.sigma_level if m.sigma_level > 0 else req.sigmas[0]
        return reply_to_wire(reply, m.request_id, level, self._now() - t0)
