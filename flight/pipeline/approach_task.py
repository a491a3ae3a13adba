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
Update gate: after the first update of a plan (the re-anchoring on the newest estimate), an estimate
whose attitude or rate is more than `mpc.update_gate_deg` / `mpc.update_gate_w_deg_s` from the last
applied one (propagated to its time) is rejected, counted and reported (campaign case 4: a 156 deg
jump of the estimate at 0.6 m from the Target moved the reference 1.1 m). The gate does not latch:
when `mpc.update_reacquire_after` rejected estimates in a row agree with each other, the applied one
is the stale one (campaign case 15: the gate rejected every later estimate after the one it applied
went 15 deg off); the newest is applied, if it jumps at most `mpc.update_reacquire_max_deg` (never a
relabelling), and the reference is faded onto it from the Chaser's state as at the start (event
`reference_reacquired`).
Start fade (`start_fade_s` > 0): the plan was made from an estimate a plan lead earlier, so under
the newest estimate its first point is centimetres (up to tens of centimetres) from where the Chaser
holds, and it moves: a point fixed in T 1.5 m from the centre moves at 0.1 m/s in W when the
predicted rate is a few deg/s off (campaign case 13: 0.125 m/s). Both offsets, position and
velocity, are faded out smoothly over `start_fade_s` (part of the reference, with its feed-forward):
the reference starts on the Chaser's state instead of asking for a jump.
Force box: the MPC's input box is per axis of W; the thrust box F_MAX_C is per axis of C. Given the
Chaser attitude, a force outside the C box is scaled down (direction kept) to `F_C_FRACTION` of it
(case 13: 0.385 N commanded along C y, limit 0.216 N).

Telemetry: `TubeSample` carries every field of `msgs.TubeStatus`: the tube cross-section as the box
outer bound of S (the RPI set the MPC enforces, x - z_0 in S; it contains Z), the tightened state box
X minus S (inf where X is off), and the host time of the step's QP solves, read from `clock` (host
seconds; the flight process passes its host clock; None: NaN).

Timing: the tracker task's period is 0.2 s, released at the first 16 ms tick at or after each
nominal time (12/13 ticks alternately); the MPC's dt is 0.2 s and the reference window is
indexed by sim time (nearest plan sample), so the alternation shifts the window by at most
one 8 ms half-tick, inside the tube's disturbance budget.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from flight.control.config import TubeMpcConfig
from flight.control.mpc import TubeMpc
from flight.control.reference import ReferenceUpdater, rerotate
from flight.control.tube import TighteningResult
from flight.models.tumble import propagate
from flight.planning.config import F_MAX_C

F_C_FRACTION = 0.97  # of F_MAX_C: the LLP applies the 5 Hz force at its own, later attitude


def _jump(est: tuple[int, np.ndarray, np.ndarray], t_ns: int, q, w, J_T) -> tuple[float, float]:
    """[deg], [deg/s] from the estimate `est` (t_ns, q_WT, w_T), propagated to t_ns, to (q, w)."""
    t0, q0, w0 = est
    qs, ws = propagate(q0, w0, J_T, np.array([0.0, max(t_ns - t0, 0) * 1e-9]))
    jump_deg = float(np.degrees((Rotation.from_quat(qs[-1]).inv() * Rotation.from_quat(q)).magnitude()))
    return jump_deg, float(np.degrees(np.linalg.norm(np.asarray(w, float) - ws[-1])))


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
    margin: float  # [1] smallest tightened half-width as a fraction of the original
    tube_halfwidth: np.ndarray  # (6,) [m, m/s] box outer bound of S (contains Z)
    x_tightened: np.ndarray  # (12,) [m, m/s] b_x of [I; -I] z <= b_x, X minus S (inf: X off)
    solve_ms: float  # [ms] host time of the step's QP solves (NaN: no clock or no solve)


class ApproachTask:
    def __init__(self, cfg: TubeMpcConfig, J_T, mass_kg: float, update_gain: float = 1.0, start_fade_s: float = 0.0,
                 clock: Callable[[], float] | None = None):  # fmt: skip
        self.cfg = cfg
        self.J_T = np.asarray(J_T, float).reshape(3, 3)
        self.mass_kg = mass_kg
        self.mpc = TubeMpc(cfg, clock=clock)
        self.ref: ReferenceUpdater | None = None
        self.plan = None
        self.tightening: TighteningResult | None = None
        self.ucbound_hash = ""
        self._est: tuple[int, np.ndarray, np.ndarray] | None = None
        self.update_gain = float(update_gain)
        self.start_fade_s = float(start_fade_s)
        self._anchor: tuple[int, np.ndarray, np.ndarray] | None = None  # (t_ns, d0 [m], e0 [m/s]) faded out
        self._gate_armed = False  # the first update after set_plan re-anchors without the gate
        self._pending: list[tuple[str, str]] = []
        self.counters = {"updates": 0, "updates_rejected": 0, "reacquired": 0, "force_scaled": 0}
        self._rejected: tuple[int, np.ndarray, np.ndarray] | None = None  # the last rejected estimate
        self._rejected_run = 0  # rejected estimates in a row that agree with each other
        self._scaling = False
        self._rejecting = False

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
        self._gate_armed = False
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
        if not (q.shape == (4,) and w.shape == (3,) and np.all(np.isfinite(q)) and np.all(np.isfinite(w))):
            return False
        a = self.update_gain
        mc = self.cfg.mpc
        if self._est is not None and self._gate_armed and self.ref is not None:
            jump_deg, jump_w = _jump(self._est, t_ns, q, w, self.J_T)
            if jump_deg > mc.update_gate_deg or jump_w > mc.update_gate_w_deg_s:
                agree = False
                if self._rejected is not None:
                    d_deg, d_w = _jump(self._rejected, t_ns, q, w, self.J_T)
                    agree = d_deg <= mc.update_reacquire_agree_deg and d_w <= mc.update_reacquire_agree_w_deg_s
                self._rejected_run = self._rejected_run + 1 if agree else 1
                self._rejected = (int(t_ns), q.copy(), w.copy())
                end = self.end_ns()
                near_end = end is not None and t_ns >= end - int(mc.update_reacquire_end_s * 1e9)
                n_re = mc.update_reacquire_after
                reacquire = n_re and self._rejected_run >= n_re and not near_end
                if not (reacquire and jump_deg <= mc.update_reacquire_max_deg):
                    self.counters["updates_rejected"] += 1
                    if not self._rejecting:
                        self._pending.append(("reference_update_rejected", f"estimate jumps {jump_deg:.1f} deg, "
                                              f"{jump_w:.2f} deg/s from the applied one (gate {mc.update_gate_deg} "
                                              f"deg, {mc.update_gate_w_deg_s} deg/s; first of a run)"))
                    self._rejecting = True
                    return False
                self.counters["reacquired"] += 1
                self._pending.append(("reference_reacquired", f"{self._rejected_run} rejected estimates in a row "
                                      f"agree: the newest ({jump_deg:.1f} deg, {jump_w:.2f} deg/s from the applied "
                                      f"one) is applied" + (f", faded in over {self.start_fade_s} s"
                                                            if self.start_fade_s > 0 else "")))
                self._anchor = None  # the fade restarts from the Chaser's state at the next step
                a = 1.0
        self._rejecting = False
        self._rejected, self._rejected_run = None, 0
        if p_WT is not None and self.ref is not None:
            p = np.asarray(p_WT, float)
            if p.shape == (3,) and np.all(np.isfinite(p)):
                self.ref.p_WT = p.copy()
        if self._est is not None and a < 1.0 and t_ns >= self._est[0]:
            t0, q0, w0 = self._est
            qs, ws = propagate(q0, w0, self.J_T, np.array([0.0, (t_ns - t0) * 1e-9]))
            R_pred = Rotation.from_quat(qs[-1])
            d = (R_pred.inv() * Rotation.from_quat(q)).as_rotvec()
            q = (R_pred * Rotation.from_rotvec(a * d)).as_quat()
            w = ws[-1] + a * (w - ws[-1])
        self._est = (int(t_ns), q, w)
        if self.ref is None:
            return True
        self._gate_armed = True
        self.counters["updates"] += 1
        return self.ref.update_estimate(*self._est)

    def mp_W(self, t_ns: int, p_T_MP) -> np.ndarray | None:
        """[m] the mating point in W at t_ns by the newest Target estimate (None before one)."""
        x = self.mp_state_W(t_ns, p_T_MP)
        return None if x is None else x[:3]

    def mp_state_W(self, t_ns: int, p_T_MP) -> np.ndarray | None:
        """[m, m/s] the mating point's position and velocity in W at t_ns by the newest Target estimate."""
        if self._est is None or self.ref is None:
            return None
        t_e, q, w = self._est
        span = (t_ns - t_e) * 1e-9
        if span > 0:
            qs, ws = propagate(q, w, self.J_T, np.array([0.0, span]))
            q, w = qs[-1], ws[-1]
        return rerotate(np.asarray(p_T_MP, float), np.zeros(3), q, w, self.ref.p_WT)

    def _faded(self, t_ns: int, x: np.ndarray, x_ref: np.ndarray):
        """The reference with the start offset faded out: at the first step the offsets d0 (position)
        and e0 (velocity) from the reference (under the newest estimate) to the Chaser holding at the
        plan's start, then d0 s(tau) + e0 T g(tau), s = 1 - 3 tau^2 + 2 tau^3, g = tau (1 - tau)^2,
        tau = (t - t_0) / T, T = start_fade_s (velocity d0 ds/dt + e0 (1 - tau)(1 - 3 tau), and u_ref
        from the velocities as `ReferenceUpdater` does: the offset is a reference, not a jump)."""
        if self._anchor is None:
            self._anchor = (int(t_ns), x[:3] - x_ref[0, :3], x[3:] - x_ref[0, 3:])
        t0, d0, e0 = self._anchor
        dt = float(self.plan.dt_s)
        k0 = int(round((t_ns - int(self.plan.t_start_ns)) / (dt * 1e9)))
        t_k = int(self.plan.t_start_ns) * 1e-9 + (k0 + np.arange(len(x_ref))) * dt
        tau = np.clip((t_k - t0 * 1e-9) / self.start_fade_s, 0.0, 1.0)
        s = 1.0 - 3.0 * tau**2 + 2.0 * tau**3
        ds = (-6.0 * tau + 6.0 * tau**2) / self.start_fade_s
        g = self.start_fade_s * tau * (1.0 - tau) ** 2
        dg = (1.0 - tau) * (1.0 - 3.0 * tau)
        xr = x_ref.copy()
        xr[:, :3] += s[:, None] * d0 + g[:, None] * e0
        xr[:, 3:] += ds[:, None] * d0 + dg[:, None] * e0
        return xr, self.mass_kg * np.diff(xr[:, 3:], axis=0) / dt

    def end_ns(self) -> int | None:
        if self.plan is None:
            return None
        return int(self.plan.t_start_ns) + int(round(float(self.plan.t_s[-1]) * 1e9))

    def _force_in_c_box(self, F_W: np.ndarray, q_WC) -> np.ndarray:
        """F_W scaled (direction kept) so that its C components are within F_C_FRACTION F_MAX_C."""
        if q_WC is None:
            return F_W
        q = np.asarray(q_WC, float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or not np.linalg.norm(q) > 0.5:
            return F_W
        F_C = Rotation.from_quat(q).as_matrix().T @ F_W
        lim = F_C_FRACTION * np.asarray(F_MAX_C, float)
        k = float(np.max(np.abs(F_C) / lim))
        scaled = k > 1.0
        if scaled:
            self.counters["force_scaled"] += 1
            if not self._scaling:
                self._pending.append(("force_scaled", f"F_C {np.round(F_C, 3).tolist()} N outside the thrust box: "
                                      f"scaled by {1.0 / k:.3f}"))
            F_W = F_W / k
        self._scaling = scaled
        return F_W

    def step(self, t_ns: int, p_WC, v_WC, q_WC=None) -> tuple[np.ndarray, TubeSample | None, list[tuple[str, str]]]:
        """Force in W [N], the telemetry sample, and (code, detail) events. With the Chaser attitude
        `q_WC` the force is kept inside the thrust box in C."""
        pending, self._pending = self._pending, []
        F, sample, events = self._step(t_ns, p_WC, v_WC, q_WC)
        return F, sample, pending + events

    def _step(self, t_ns, p_WC, v_WC, q_WC):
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
        u_W = self._force_in_c_box(np.asarray(out.u_W, float), q_WC)
        r = self.tightening
        sample = TubeSample(
            t_ns, x, np.asarray(out.z, float), x_ref[0], np.asarray(out.v, float), u_W,
            out.z_plan, str(out.status), not out.safe_hold_request, self.mpc.tube_hash, self.ucbound_hash,
            np.asarray(r.w_max, float), np.asarray(r.u_tightened, float), float(r.margin),
            self.mpc.tube_halfwidth.copy(), self.mpc.x_tightened.copy(), float(out.solve_ms),
        )  # fmt: skip
        return u_W, sample, [(e.code, e.detail) for e in out.events]
