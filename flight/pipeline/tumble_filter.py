"""A Kalman filter on the Target's tumble state (attitude, rate) and its centre of mass.

Inputs: `update(t_ns, q_WT, Sigma_q, p_WT, Sigma_p)`: one refined keyframe pose (the SLAM pose
aligned to the known geometry) with its covariances. Output (`state()`): q_WT, w_T, p_WT at the
newest update and their covariances.
Why: the raw refined poses scatter by 1-3 deg and ~1 cm from keyframe to keyframe, and a
rate from two of them (10 s apart) by ~0.1-0.2 deg/s; the reference built on those lags or
jumps, and a wrong rate at the last close-range keyframes grows into centimetres at the mating
point over the hold. The Target's motion is known up to its state (torque free, known inertia,
centre of mass at rest), so each keyframe is one more measurement of the same trajectory.
Model: error state x = [d_theta (right perturbation in T: q = q_hat exp(d_theta)), d_w (T)];
d_theta' = -w x d_theta + d_w, J d_w' = (Jw)x d_w - w x (J d_w); the mean is propagated with
`flight.models.tumble.propagate`, the covariance with exp(A dt) per sub-step of at most
`max_step_s`, plus a rate random walk `q_w` [(rad/s)^2/s] for unmodelled torque. Centre of mass:
at rest in W with a random walk `q_p` [m^2/s]. An attitude measurement whose innovation is
beyond the chi-square gate is refused (counted); after `max_refused` in a row `lost` is set (the
caller re-initialises, `reacquire`, on a pose that agrees with the newest refused one:
`disagreement_with_last_refused_deg`). A switch of the estimator between the 180 deg axis conventions is a
relabelling of the state, not a measurement error (`update(..., turns=...)`).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from flight.models.tumble import propagate

CHI2_3_999 = 16.27  # chi-square 3 dof, 99.9 %


def _skew(v) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _sigma(Sigma) -> float:
    """[rad] the largest 1-sigma of an attitude covariance."""
    return float(np.sqrt(np.max(np.linalg.eigvalsh(np.asarray(Sigma, float)))))


def rate_between(q0, q1, dt_s: float, J, w0_guess, max_step_s: float = 0.05) -> np.ndarray:
    """w_T at the end of the torque-free motion from q0 (with a rate near `w0_guess`) that reaches q1 dt_s
    later: shooting, 3 Newton-like steps (body rates near constant over the baseline, small corrections)."""
    R1 = Rotation.from_quat(q1)
    w0 = np.asarray(w0_guess, float).copy()
    for _ in range(3):
        qs, _ = propagate(q0, w0, J, np.array([0.0, dt_s]), max_step_s=max_step_s)
        w0 = w0 + (Rotation.from_quat(qs[-1]).inv() * R1).as_rotvec() / dt_s  # in T at t1
    return propagate(q0, w0, J, np.array([0.0, dt_s]), max_step_s=max_step_s)[1][-1]


N_INERTIA = 6  # inertia parameters: log-moment errors (3) and a principal-axes rotation (3), in P


def inertia_of(J0_T: np.ndarray, par: np.ndarray) -> np.ndarray:
    """J_T of the a-priori `J0_T` with parameters `par` (..., 6): each principal moment times
    exp(kappa_i), the principal axes turned by the rotation vector phi (in P)."""
    lam, R_TP = np.linalg.eigh(J0_T)
    par = np.asarray(par, float)
    kappa, phi = par[..., :3], par[..., 3:]
    R_P = Rotation.from_rotvec(phi.reshape(-1, 3)).as_matrix().reshape(phi.shape[:-1] + (3, 3))
    R = R_TP @ R_P
    D = lam * np.exp(kappa)
    return np.einsum("...ij,...j,...kj->...ik", R, D, R)


class TumbleFilter:
    """See the module docstring. With `inertia_sigma_rel` or `axes_sigma_rad` > 0 the state also holds the
    inertia's parameters (`inertia_of`): the a-priori inertia is a guess (a 5 % error of Envisat's two near-
    equal moments changes a 60 s prediction by tens of degrees), so the filter learns it from the motion,
    starting from the model with those 1-sigma values. Its covariance is then propagated by differencing
    the torque-free motion of the perturbed states (one batch per sub-step) instead of exp(A dt)."""

    def __init__(self, J_T, q_w: float = 0.0, q_p: float = 0.0, gate: float = CHI2_3_999, max_refused: int = 5,
                 max_step_s: float = 0.5, inertia_sigma_rel: float = 0.0, axes_sigma_rad: float = 0.0,
                 com_offset_sigma_m: float = 0.0):  # fmt: skip
        self.J0 = np.asarray(J_T, float).reshape(3, 3)
        self.n_par = N_INERTIA if inertia_sigma_rel > 0 or axes_sigma_rad > 0 else 0
        self.par = np.zeros(self.n_par)
        self.P_par0 = np.diag([inertia_sigma_rel**2] * 3 + [axes_sigma_rad**2] * 3)[: self.n_par, : self.n_par]
        self._set_inertia(self.par)
        self.q_w, self.q_p, self.gate = float(q_w), float(q_p), float(gate)
        self.max_refused, self.max_step_s = int(max_refused), float(max_step_s)
        self.t_ns: int | None = None
        self.q = np.array([0.0, 0.0, 0.0, 1.0])
        self.w = np.zeros(3)
        self.P = np.eye(6 + self.n_par)
        if self.n_par:
            self.P[6:, 6:] = self.P_par0
        self.p = np.zeros(3)
        self.P_p = np.eye(3)
        # With com_offset_sigma_m > 0 the position measurements are of the model's origin, which sits at
        # p_TM in T (the CoM is not where the a-priori model puts it): x = [p_WT, p_TM], z = p_WT + R_WT p_TM.
        self.estimate_offset = com_offset_sigma_m > 0
        self.p_TM = np.zeros(3)
        self.P_x = np.eye(6)
        self.P_x[3:, 3:] = np.eye(3) * com_offset_sigma_m**2
        self.n_updates = 0  # accepted attitude updates since the (re-)initialisation
        self.n_refused = 0  # refused in total
        self._refused_run = 0
        self._refused_poses: list[tuple[int, np.ndarray, float]] = []  # this run's (t_ns, q_WT, sigma [rad])
        self.n_resets = 0
        self.turned: int | None = None  # index of the relabelling `turns` applied by the last update
        self.last_nis = 0.0  # normalised innovation squared of the last update's attitude (before it)

    @property
    def initialised(self) -> bool:
        return self.t_ns is not None

    def _set_inertia(self, par: np.ndarray) -> None:
        J = inertia_of(self.J0, par) if self.n_par else self.J0
        self.J = 0.5 * (J + J.T)
        self.J_inv = np.linalg.inv(self.J)

    def reset(self, t_ns: int, q_WT, w_T, Sigma_q, Sigma_w, p_WT, Sigma_p) -> None:
        """A new attitude track. The inertia parameters (a property of the body, not of the track) and their
        covariance are kept; their correlation with the old track's attitude and rate is dropped."""
        self.t_ns = int(t_ns)
        self.q = np.asarray(q_WT, float) / np.linalg.norm(q_WT)
        self.w = np.asarray(w_T, float).copy()
        P_par = self.P[6:, 6:].copy()
        self.P = np.zeros((6 + self.n_par, 6 + self.n_par))
        self.P[:3, :3] = np.asarray(Sigma_q, float)
        self.P[3:6, 3:6] = np.asarray(Sigma_w, float)
        self.P[6:, 6:] = P_par
        self.p = np.asarray(p_WT, float).copy()
        self.P_p = np.asarray(Sigma_p, float).copy()
        if self.estimate_offset:  # p_WT is the model origin's position: the CoM is p_WT - R_WT p_TM
            self.p = self.p - Rotation.from_quat(self.q).as_matrix() @ self.p_TM
            P_off = self.P_x[3:, 3:].copy()
            self.P_x = np.zeros((6, 6))
            self.P_x[:3, :3], self.P_x[3:, 3:] = self.P_p, P_off
        self.n_updates = 0
        self._refused_run = 0
        self._refused_poses = []

    def _A(self, w: np.ndarray) -> np.ndarray:
        A = np.zeros((6, 6))
        A[:3, :3] = -_skew(w)
        A[:3, 3:] = np.eye(3)
        A[3:, 3:] = self.J_inv @ (_skew(self.J @ w) - _skew(w) @ self.J)
        return A

    def predict(self, t_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, w, P) propagated to t_ns (not stored); t_ns before the state's time: unchanged."""
        dt = (int(t_ns) - self.t_ns) * 1e-9
        if dt <= 0:
            return self.q.copy(), self.w.copy(), self.P.copy()
        n = max(1, int(np.ceil(dt / self.max_step_s - 1e-9)))
        if self.n_par:
            return self._predict_differenced(dt, n)
        ts = np.linspace(0.0, dt, n + 1)
        qs, ws = propagate(self.q, self.w, self.J, ts)
        P = self.P
        h = dt / n
        for k in range(n):
            F = expm(self._A(0.5 * (ws[k] + ws[k + 1])) * h)
            P = F @ P @ F.T
            P[3:, 3:] += np.eye(3) * self.q_w * h
        return qs[-1], ws[-1], 0.5 * (P + P.T)

    def _predict_differenced(self, dt: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The augmented prediction: per sub-step the mean and one state perturbed along each error
        coordinate are propagated together; the differences are the transition matrix's columns."""
        m = 6 + self.n_par
        eps = np.r_[[1e-6] * 3, [1e-8] * 3, [1e-6] * self.n_par]
        q, w, P = self.q.copy(), self.w.copy(), self.P.copy()
        R0 = Rotation.from_quat(q)
        h = dt / n
        for _ in range(n):
            dq = np.tile(q, (m + 1, 1))
            dq[1:4] = (R0 * Rotation.from_rotvec(np.eye(3) * eps[:3, None])).as_quat()
            dw = np.tile(w, (m + 1, 1))
            dw[4:7] += np.eye(3) * eps[3:6, None]
            dp = np.tile(self.par, (m + 1, 1))
            dp[7:] += np.eye(self.n_par) * eps[6:, None]
            qs, ws = propagate(dq, dw, inertia_of(self.J0, dp), np.array([0.0, h]))
            R1 = Rotation.from_quat(qs[-1, 0])
            F = np.eye(m)
            F[:3, :] = ((R1.inv() * Rotation.from_quat(qs[-1, 1:])).as_rotvec() / eps[:, None]).T
            F[3:6, :] = ((ws[-1, 1:] - ws[-1, 0]) / eps[:, None]).T
            P = F @ P @ F.T
            P[3:6, 3:6] += np.eye(3) * self.q_w * h
            q, w, R0 = qs[-1, 0], ws[-1, 0], R1
        return q, w, 0.5 * (P + P.T)

    def advance(self, t_ns: int) -> None:
        """Time update only: the state carried to `t_ns` (later than its time) and kept, so a long run of
        predictions without measurements (a coast) costs one keyframe's step each, not the whole gap."""
        if int(t_ns) > self.t_ns:
            self.q, self.w, self.P = self.predict(t_ns)
            self.P_p = self.P_p + np.eye(3) * self.q_p * (int(t_ns) - self.t_ns) * 1e-9
            if self.estimate_offset:
                self.P_x[:3, :3] = self.P_p
            self.t_ns = int(t_ns)

    def attitude_at(self, t_ns: int) -> np.ndarray:
        """q_WT of the state's torque-free motion at t_ns, before or after the state's time (backwards:
        Euler's equations and the attitude kinematics are unchanged under t -> -t with w -> -w)."""
        dt = (int(t_ns) - self.t_ns) * 1e-9
        if dt == 0:
            return self.q.copy()
        qs, _ = propagate(self.q, self.w if dt > 0 else -self.w, self.J, np.array([0.0, abs(dt)]),
                          max_step_s=self.max_step_s)  # fmt: skip
        return qs[-1]

    def update(self, t_ns: int, q_WT, Sigma_q, p_WT=None, Sigma_p=None, turns=()) -> bool:
        """One refined keyframe pose; False if the attitude was refused by the gate.

        `turns`: rotations F (3, 3) in T that relabel the body frame without information (the 180 deg
        turns about principal axes that the estimator may switch between): a measurement more than
        90 deg from the prediction is compared with each relabelled prediction q F, and the nearest
        one, if the gate accepts it, relabels the state (q F, F^T w, the covariance rotated)."""
        q, w, P = self.predict(t_ns)
        dt = max(0.0, (int(t_ns) - self.t_ns) * 1e-9)
        P_p = self.P_p + np.eye(3) * self.q_p * dt
        self.t_ns = max(self.t_ns, int(t_ns))
        self.q, self.w, self.P, self.P_p = q, w, P, P_p
        R = np.asarray(Sigma_q, float)
        r = (Rotation.from_quat(q).inv() * Rotation.from_quat(q_WT)).as_rotvec()
        self.turned = None
        if np.linalg.norm(r) > np.pi / 2 and len(turns):
            Rm = Rotation.from_quat(q_WT)
            rs = [(Rotation.from_quat(q) * Rotation.from_matrix(F)).inv() * Rm for F in turns]
            i = int(np.argmin([x.magnitude() for x in rs]))
            F = np.asarray(turns[i], float)
            r_F = rs[i].as_rotvec()
            B = np.eye(6 + self.n_par)
            B[:3, :3] = B[3:6, 3:6] = F.T
            P_F = B @ P @ B.T
            if float(r_F @ np.linalg.solve(P_F[:3, :3] + R, r_F)) <= self.gate:
                q = (Rotation.from_quat(q) * Rotation.from_matrix(F)).as_quat()
                w, P, r = F.T @ w, P_F, r_F
                self.q, self.w, self.P = q, w, P
                self.turned = i
        S = P[:3, :3] + R
        d2 = float(r @ np.linalg.solve(S, r))
        self.last_nis = d2
        accepted = d2 <= self.gate
        if accepted:
            K = np.linalg.solve(S, P[:3, :]).T  # P H^T S^-1, H = [I 0]
            dx = K @ r
            self.q = (Rotation.from_quat(q) * Rotation.from_rotvec(dx[:3])).as_quat()
            self.w = w + dx[3:6]
            if self.n_par:
                self.par = self.par + dx[6:]
                self._set_inertia(self.par)
            IKH = np.eye(6 + self.n_par)
            IKH[:, :3] -= K
            self.P = IKH @ P @ IKH.T + K @ R @ K.T
            self.n_updates += 1
            self._refused_run = 0
            self._refused_poses = []
            if p_WT is not None and Sigma_p is not None and self.estimate_offset:
                self._update_position_and_offset(np.asarray(p_WT, float), np.asarray(Sigma_p, float), dt)
            elif p_WT is not None and Sigma_p is not None:
                Sp = P_p + np.asarray(Sigma_p, float)
                Kp = np.linalg.solve(Sp, P_p).T
                self.p = self.p + Kp @ (np.asarray(p_WT, float) - self.p)
                self.P_p = (np.eye(3) - Kp) @ P_p
        else:
            self.n_refused += 1
            self._refused_run += 1
            self._refused_poses.append((int(t_ns), np.asarray(q_WT, float).copy(), _sigma(R)))
        return accepted

    def _update_position_and_offset(self, z_W: np.ndarray, Sigma_z: np.ndarray, dt: float) -> None:
        """Kalman update of [p_WT, p_TM] with the model origin's measured position z = p_WT + R_WT p_TM
        (R_WT the updated attitude): the turning body makes the offset observable."""
        P = self.P_x.copy()
        P[:3, :3] += np.eye(3) * self.q_p * dt
        R = Rotation.from_quat(self.q).as_matrix()
        H = np.hstack([np.eye(3), R])
        S = H @ P @ H.T + Sigma_z
        K = np.linalg.solve(S, H @ P).T
        x = np.r_[self.p, self.p_TM] + K @ (z_W - self.p - R @ self.p_TM)
        IKH = np.eye(6) - K @ H
        self.P_x = IKH @ P @ IKH.T + K @ Sigma_z @ K.T
        self.p, self.p_TM = x[:3], x[3:]
        self.P_p = self.P_x[:3, :3].copy()

    def model_origin_W(self, R_WT: np.ndarray | None = None) -> np.ndarray:
        """[m] where the a-priori model's origin is in W: p_WT + R_WT p_TM (R_WT: the state's attitude)."""
        R = Rotation.from_quat(self.q).as_matrix() if R_WT is None else R_WT
        return self.p + R @ self.p_TM

    def disagreement_with_last_refused_deg(self, t_ns: int, q_WT) -> float:
        """[deg] between the attitude `q_WT` at `t_ns` and the newest refused one carried to that time with
        the state's rate (inf without one): a lost track is re-acquired only on poses that agree."""
        if not self._refused_poses:
            return float("inf")
        t0, q0, _ = self._refused_poses[-1]
        qs, _ = propagate(q0, self.w, self.J, np.array([0.0, max(0, int(t_ns) - t0) * 1e-9]),
                          max_step_s=self.max_step_s)  # fmt: skip
        return float(np.degrees((Rotation.from_quat(qs[-1]).inv() * Rotation.from_quat(q_WT)).magnitude()))

    def defer_reinit(self) -> None:
        """Keep the state (the refused poses disagree with each other): the refusal run starts over."""
        self._refused_run = 0
        self._refused_poses = []

    def reacquire(self, t_ns: int, q_WT, Sigma_q, p_WT, Sigma_p) -> bool:
        """Re-initialise a lost track on the pose (t_ns, q_WT). The attitude is the pose's. The rate is the
        state's, predicted to t_ns (a body rate turns in T: a near-flat spin's transverse rate turns ~3.6
        deg/s), fused with the rate that carries the run's oldest refused pose onto this one; that fitted
        rate alone when the two disagree beyond the gate (the track lost its rate too). True when the
        fitted rate replaced the prediction. Why not the fit alone: over a run of 5-6 s, poses 3-8 deg
        off give a rate good to ~1 deg/s, and a tracked one is good to ~0.05 deg/s."""
        _, w, P = self.predict(t_ns)
        S_w = P[3:6, 3:6]
        fit = self._rate_through_run(t_ns, q_WT, Sigma_q, w)
        refit = False
        if fit is not None:
            w_fit, S_fit = fit
            d = w_fit - w
            if float(d @ np.linalg.solve(S_w + S_fit, d)) <= self.gate:
                K = np.linalg.solve(S_w + S_fit, S_w).T  # S_w (S_w + S_fit)^-1
                w, S_w = w + K @ d, (np.eye(3) - K) @ S_w
            else:
                w, S_w, refit = w_fit, S_fit, True
        self.n_resets += 1
        self.reset(t_ns, q_WT, w, Sigma_q, 0.5 * (S_w + S_w.T), p_WT, Sigma_p)
        return refit

    def _rate_through_run(self, t_ns: int, q_WT, Sigma_q, w_guess) -> tuple[np.ndarray, np.ndarray] | None:
        """(w at t_ns, its covariance): the torque-free motion from the run's oldest refused pose that
        reaches q_WT at t_ns (shooting, 3 Newton-like steps); sigma: both poses' sigmas over the baseline."""
        if not self._refused_poses:
            return None
        t0, q0, s0 = self._refused_poses[0]
        dt = (int(t_ns) - t0) * 1e-9
        if dt <= 0:
            return None
        # The guess carried back to t0: Euler's equations are unchanged under t -> -t with w -> -w.
        w0 = -propagate(q0, -np.asarray(w_guess, float), self.J, np.array([0.0, dt]), max_step_s=self.max_step_s)[1][-1]
        w1 = rate_between(q0, q_WT, dt, self.J, w0, max_step_s=self.max_step_s)
        s = np.hypot(s0, _sigma(Sigma_q)) / dt
        return w1, np.eye(3) * s * s

    def state(self):
        """(t_ns, q_WT, w_T, Sigma_q, Sigma_w, p_WT, Sigma_p) at the newest update."""
        return (self.t_ns, self.q.copy(), self.w.copy(), self.P[:3, :3].copy(), self.P[3:6, 3:6].copy(),
                self.p.copy(), self.P_p.copy())  # fmt: skip

    def inertia(self) -> tuple[np.ndarray, np.ndarray]:
        """(J_T [kg m^2], covariance (6, 6) of its parameters `inertia_of`; empty without them)."""
        return self.J.copy(), self.P[6:, 6:].copy()

    @property
    def lost(self) -> bool:
        return self._refused_run >= self.max_refused
