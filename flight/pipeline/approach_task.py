"""The tracker during APPROACH and MATED (LLP, 5 Hz): tube MPC on the re-rotated plan.

Inputs: the plan (body-frame reference relative to the Target's centre of mass, in T), the
tube (a feasible `TighteningResult` from the BOUND phase), each new Target attitude estimate
(online reference updates, `flight.control.reference.ReferenceUpdater`), and per step the
Chaser state from navigation. Output: the W-frame force and a `TubeSample` for telemetry.
Reference updates: with `update_gain` = 1 each new estimate re-anchors the reference as it is
(the paper); with a gain a < 1 the applied Target state is the previous one propagated to the
new estimate's time and moved the fraction a towards it (attitude by slerp, rate linearly), a
constant-gain filter that shrinks each reference jump (the tube's W) by about a, at the cost
of a lag of about (update period / a) against the estimator on model (rate) errors.
After the plan's end the reference holds the plan's last body-frame point (the mating point)
co-rotating with the Target: that is the MATED hold.
Start fade (`start_fade_s` > 0): the plan was made from an estimate a plan lead earlier, so under
the newest estimate its first point is centimetres from where the Chaser holds; that offset is
faded out smoothly over `start_fade_s` (part of the reference, with its feed-forward) instead of
being a jump of several centimetres at the first step.

Timing: the tracker task's period is 0.2 s, released at the first 16 ms tick at or after each
nominal time (12/13 ticks alternately); the MPC's dt is 0.2 s and the reference window is
indexed by sim time (nearest plan sample), so the alternation shifts the window by at most
one 8 ms half-tick, inside the tube's disturbance budget.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from flight.control.config import TubeMpcConfig
from flight.control.mpc import TubeMpc
from flight.control.reference import ReferenceUpdater, rerotate
from flight.control.tube import TighteningResult
from flight.models.tumble import propagate


@dataclass
class TubeSample:
    """One MPC step, the shape of `msgs.TubeStatus`."""

    t_ns: int
    x_W: np.ndarray
    z_W: np.ndarray
    x_ref_W: np.ndarray
    v_W: np.ndarray
    u_W: np.ndarray
    z_horizon_W: np.ndarray | None
    status: str
    feasible: bool
    tube_hash: str
    ucbound_hash: str
    w_max: np.ndarray
    u_tightened: np.ndarray
    margin: float


class ApproachTask:
    def __init__(self, cfg: TubeMpcConfig, J_T, mass_kg: float, update_gain: float = 1.0, start_fade_s: float = 0.0):
        self.cfg = cfg
        self.J_T = np.asarray(J_T, float).reshape(3, 3)
        self.mass_kg = mass_kg
        self.mpc = TubeMpc(cfg)
        self.ref: ReferenceUpdater | None = None
        self.plan = None
        self.tightening: TighteningResult | None = None
        self.ucbound_hash = ""
        self._est: tuple[int, np.ndarray, np.ndarray] | None = None
        self.update_gain = float(update_gain)
        self.start_fade_s = float(start_fade_s)
        self._anchor: tuple[int, np.ndarray] | None = None  # (t_ns, offset [m]) faded out from the start

    @property
    def ready(self) -> bool:
        return self.ref is not None and self.mpc.design is not None and self._est is not None

    def set_plan(self, plan, p_WT, est0=None) -> bool:
        """The plan, the Target centre it was made for, and (t_ns, q_WT, w_T) it was made from."""
        if est0 is not None:
            self._est = (int(est0[0]), np.asarray(est0[1], float), np.asarray(est0[2], float))
        ref = ReferenceUpdater(self.J_T, self.mass_kg, p_WT)
        if not ref.set_plan(plan.t_start_ns, plan.dt_s, plan.x_ref_T[:, :3], plan.x_ref_T[:, 3:]):
            return False
        self.ref, self.plan = ref, plan
        self._anchor = None
        if self._est is not None:
            ref.update_estimate(*self._est)
        return True

    def set_tube(self, tightening: TighteningResult, ucbound_hash: str) -> bool:
        if not self.mpc.set_tube(tightening):
            return False
        self.tightening = tightening
        self.ucbound_hash = ucbound_hash
        return True

    def update_estimate(self, t_ns: int, q_WT, w_T, p_WT=None) -> bool:
        """A new Target estimate; `p_WT` (optional) also moves the centre of mass the plan is rotated about."""
        q, w = np.asarray(q_WT, float), np.asarray(w_T, float)
        if p_WT is not None and self.ref is not None:
            p = np.asarray(p_WT, float)
            if p.shape == (3,) and np.all(np.isfinite(p)):
                self.ref.p_WT = p.copy()
        if not (q.shape == (4,) and w.shape == (3,) and np.all(np.isfinite(q)) and np.all(np.isfinite(w))):
            return False
        a = self.update_gain
        if self._est is not None and a < 1.0 and t_ns >= self._est[0]:
            t0, q0, w0 = self._est
            qs, ws = propagate(q0, w0, self.J_T, np.array([0.0, (t_ns - t0) * 1e-9]))
            R_pred = Rotation.from_quat(qs[-1])
            d = (R_pred.inv() * Rotation.from_quat(q)).as_rotvec()
            q = (R_pred * Rotation.from_rotvec(a * d)).as_quat()
            w = ws[-1] + a * (w - ws[-1])
        self._est = (int(t_ns), q, w)
        return self.ref.update_estimate(*self._est) if self.ref is not None else True

    def mp_W(self, t_ns: int, p_T_MP) -> np.ndarray | None:
        """[m] the mating point in W at t_ns by the newest Target estimate (None before one)."""
        if self._est is None or self.ref is None:
            return None
        t_e, q, w = self._est
        span = (t_ns - t_e) * 1e-9
        if span > 0:
            qs, ws = propagate(q, w, self.J_T, np.array([0.0, span]))
            q, w = qs[-1], ws[-1]
        return rerotate(np.asarray(p_T_MP, float), np.zeros(3), q, w, self.ref.p_WT)[:3]

    def _faded(self, t_ns: int, x: np.ndarray, x_ref: np.ndarray):
        """The reference with the start offset faded out: at the first step the offset d0 from the
        reference (under the newest estimate) to the Chaser holding at the plan's start, then
        d0 s(tau), s = 1 - 3 tau^2 + 2 tau^3, tau = (t - t_0) / start_fade_s (velocity d0 ds/dt, and
        u_ref from the velocities as `ReferenceUpdater` does: the offset is a reference, not a jump)."""
        if self._anchor is None:
            self._anchor = (int(t_ns), x[:3] - x_ref[0, :3])
        t0, d0 = self._anchor
        dt = float(self.plan.dt_s)
        k0 = int(round((t_ns - int(self.plan.t_start_ns)) / (dt * 1e9)))
        t_k = int(self.plan.t_start_ns) * 1e-9 + (k0 + np.arange(len(x_ref))) * dt
        tau = np.clip((t_k - t0 * 1e-9) / self.start_fade_s, 0.0, 1.0)
        s = 1.0 - 3.0 * tau**2 + 2.0 * tau**3
        ds = (-6.0 * tau + 6.0 * tau**2) / self.start_fade_s
        xr = x_ref.copy()
        xr[:, :3] += s[:, None] * d0
        xr[:, 3:] += ds[:, None] * d0
        return xr, self.mass_kg * np.diff(xr[:, 3:], axis=0) / dt

    def end_ns(self) -> int | None:
        if self.plan is None:
            return None
        return int(self.plan.t_start_ns) + int(round(float(self.plan.t_s[-1]) * 1e9))

    def step(self, t_ns: int, p_WC, v_WC) -> tuple[np.ndarray, TubeSample | None, list[tuple[str, str]]]:
        """Force in W [N], the telemetry sample, and (code, detail) events."""
        if not self.ready:
            return np.zeros(3), None, [("approach_not_ready", "no plan, tube or Target estimate")]
        win = self.ref.window(t_ns, self.mpc.N)
        if win is None:
            return np.zeros(3), None, [("no_reference", "reference window unavailable")]
        x_ref, u_ref = win
        x = np.r_[np.asarray(p_WC, float), np.asarray(v_WC, float)]
        if self.start_fade_s > 0:
            x_ref, u_ref = self._faded(t_ns, x, x_ref)
        out = self.mpc.step(t_ns, x, x_ref, u_ref)
        r = self.tightening
        sample = TubeSample(
            t_ns, x, np.asarray(out.z, float), x_ref[0], np.asarray(out.v, float), np.asarray(out.u_W, float),
            out.z_plan, str(out.status), not out.safe_hold_request, self.mpc.tube_hash, self.ucbound_hash,
            np.asarray(r.w_max, float), np.asarray(r.u_tightened, float), float(r.margin),
        )  # fmt: skip
        return np.asarray(out.u_W, float), sample, [(e.code, e.detail) for e in out.events]
