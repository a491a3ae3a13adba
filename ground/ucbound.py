"""Monte Carlo uncertainty bound for tube MPC (paper section 3.4, Fig. 6 algorithm), vectorised.

Given a body-frame plan (p_T, v_T sampled every dt), the Target estimate's statistics
N(q0, Sigma_q) (rotation-vector perturbation in T: q = q0 * exp(dtheta)), N(w0, Sigma_w) and
optionally a relative inertia error, n trials are drawn and propagated together (one loop over
time, vectorised over trials). Per trial:

- truth: (q, w) drawn from the statistics, propagated with the trial's inertia J_true;
- nominal reference r_0(t): the plan rotated into W (Eq. 9/10) with the tumble propagated from
  the estimate (q0, w0) and flight's inertia J (what the planner assumed);
- held reference r(t): flight's reference. It starts as r_0. At every online update (every
  `update_period_s`, a multiple of dt) flight receives a new estimate (truth at that instant
  times an estimation error drawn from Sigma_*_update), re-propagates from it with J and
  re-rotates the plan (Eq. 10). Between updates it holds that reference (no change).

Quantities, per state dimension [m, m, m, m/s, m/s, m/s], absolute values:
- w_step (the tube's W, Eq. 25): the jump of the held reference per control step,
  w(k) = r_{k+1}(t_{k+1}) - r_k(t_{k+1}); it is zero except at update steps, where it is the
  post-update minus the pre-update reference at the update instant. If r_k is dynamically
  consistent (u_ref from it), this is exactly the additive term of the tracking-error dynamics.
- w_eq11: Eq. 11, the reference rotated with the true tumble minus the nominal reference
  (no updates: how far the nominal plan drifts from the real one);
- w_track: the true-tumble reference minus the held reference (what the tube tracks wrong).
w_eq11 and w_track are sampled on the update grid (every update_period_s; every dt when
update_period_s = 0, which means no online updates); w_step is exact.

Each trial's maximum over time is taken; the bound at sigma level s is the quantile
p = erf(s / sqrt(2)) (two-sided normal coverage: 1 -> 68.3 %, 2 -> 95.4 %, 3 -> 99.73 %) of those
per-trial maxima ("higher" interpolation: an actually observed value); sigma = inf is the
maximum (the paper's "largest disturbance magnitudes"). Monotone in sigma by construction.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from flight.models.tumble import quat_multiply, rk4_step_soa


@dataclass(frozen=True)
class UcBoundRequest:
    p_T: np.ndarray  # (K, 3) [m] Chaser relative to Target, in T, every dt
    v_T: np.ndarray  # (K, 3) [m/s]
    q_WT0: np.ndarray  # (4,) estimate, scalar last
    w_T0: np.ndarray  # (3,) [rad/s] estimate
    J_T: np.ndarray  # (3, 3) [kg m^2] flight's Target inertia
    Sigma_q: np.ndarray  # (3, 3) [rad^2] attitude error covariance (rotation vector in T)
    Sigma_w: np.ndarray  # (3, 3) [rad^2/s^2]
    dt_s: float = 0.2  # [s] control step = plan sample period
    update_period_s: float = 1.0  # [s] online re-estimation period (multiple of dt); 0: no updates
    online_updates: bool = True  # False: no updates either (the grid stays update_period_s)
    Sigma_q_update: np.ndarray | None = None  # error of each online estimate; None: Sigma_q
    Sigma_w_update: np.ndarray | None = None  # None: Sigma_w
    sigma_J_rel: float = 0.0  # relative std of the inertia error: J_true = S J S, S = diag(1 + s e)
    n_trials: int = 1000
    sigmas: tuple[float, ...] = (3.0, 2.0, 1.0)
    max_step_s: float = 1.0  # [s] RK4 sub-step bound (measured: 3.6e-7 rad over 120 s at 5 deg/s)
    seed: int = 0
    request_id: str = ""


@dataclass(frozen=True)
class UcBoundReply:
    ok: bool
    error: str
    request_id: str
    sigmas: tuple[float, ...] = ()  # descending, inf (= maximum) first
    w_step: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # (len(sigmas), 6)
    w_eq11: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    w_track: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    n_trials: int = 0
    n_updates: int = 0
    input_hash: str = ""
    content_hash: str = ""  # sha256 over (inputs, outputs)

    def w_max(self, sigma: float) -> np.ndarray:
        """The stepwise bound (the tube's W half-widths) at a sigma level in `sigmas`."""
        return self.w_step[self.sigmas.index(sigma)]

    def table(self) -> dict[float, np.ndarray]:
        return {s: self.w_step[i] for i, s in enumerate(self.sigmas)}


def sigma_to_quantile(sigma: float) -> float:
    return 1.0 if math.isinf(sigma) else math.erf(sigma / math.sqrt(2.0))


def psd_sqrt(S: np.ndarray, name: str) -> np.ndarray:
    """L with L L^T = S for a symmetric positive semi-definite S (zero allowed)."""
    S = np.asarray(S, dtype=float)
    if S.shape != (3, 3) or not np.all(np.isfinite(S)):
        raise ValueError(f"{name}: must be a finite (3, 3) matrix")
    if np.max(np.abs(S - S.T)) > 1e-12 * max(1.0, np.max(np.abs(S))):
        raise ValueError(f"{name}: not symmetric")
    lam, V = np.linalg.eigh(S)
    if lam.min() < -1e-12 * max(1e-300, lam.max()):
        raise ValueError(f"{name}: not positive semi-definite (eigenvalue {lam.min():.3g})")
    return V * np.sqrt(np.clip(lam, 0.0, None))


def rotvec_to_quat(theta: np.ndarray) -> np.ndarray:
    """exp map (..., 3) -> unit quaternion (..., 4), scalar last; exact identity for zero."""
    a = np.linalg.norm(theta, axis=-1, keepdims=True)
    safe = np.where(a > 0, a, 1.0)
    s = np.where(a > 0, np.sin(0.5 * a) / safe, 0.5)
    return np.concatenate([theta * s, np.cos(0.5 * a)], axis=-1)


def _validate(req: UcBoundRequest) -> dict:
    p, v = np.asarray(req.p_T, float), np.asarray(req.v_T, float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape != v.shape or len(p) < 2:
        raise ValueError(f"p_T, v_T: must both be (K >= 2, 3), got {p.shape} and {v.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ValueError("p_T, v_T: non-finite entries")
    q0 = np.asarray(req.q_WT0, float)
    if q0.shape != (4,) or not np.all(np.isfinite(q0)) or not np.linalg.norm(q0) > 0.5:
        raise ValueError("q_WT0: must be a finite (near-)unit quaternion [x, y, z, w]")
    w0 = np.asarray(req.w_T0, float)
    if w0.shape != (3,) or not np.all(np.isfinite(w0)):
        raise ValueError("w_T0: must be a finite (3,) vector [rad/s]")
    J = np.asarray(req.J_T, float)
    if J.shape != (3, 3) or not np.all(np.isfinite(J)) or np.max(np.abs(J - J.T)) > 1e-9 * np.max(np.abs(J)):
        raise ValueError("J_T: must be a finite symmetric (3, 3) matrix")
    if np.linalg.eigvalsh(J).min() <= 0:
        raise ValueError("J_T: not positive definite")
    if not (req.dt_s > 0 and math.isfinite(req.dt_s)):
        raise ValueError(f"dt_s: must be > 0, got {req.dt_s}")
    u = req.update_period_s / req.dt_s if req.update_period_s != 0 else 1.0
    if not (req.update_period_s >= 0 and abs(u - round(u)) < 1e-9 and round(u) >= 1):
        got = req.update_period_s
        raise ValueError(f"update_period_s: must be 0 or a positive multiple of dt_s, got {got}")
    if not (0.0 <= req.sigma_J_rel < 0.3):
        raise ValueError(f"sigma_J_rel: must be in [0, 0.3), got {req.sigma_J_rel}")
    if not (isinstance(req.n_trials, int) and req.n_trials >= 1):
        raise ValueError(f"n_trials: must be a positive integer, got {req.n_trials}")
    if not req.sigmas or any(not (s > 0) for s in req.sigmas):
        raise ValueError(f"sigmas: must be positive levels, got {req.sigmas}")
    if not req.max_step_s > 0:
        raise ValueError("max_step_s: must be > 0")
    Lq, Lw = psd_sqrt(req.Sigma_q, "Sigma_q"), psd_sqrt(req.Sigma_w, "Sigma_w")
    Lqu = Lq if req.Sigma_q_update is None else psd_sqrt(req.Sigma_q_update, "Sigma_q_update")
    Lwu = Lw if req.Sigma_w_update is None else psd_sqrt(req.Sigma_w_update, "Sigma_w_update")
    return dict(p=p, v=v, q0=q0 / np.linalg.norm(q0), w0=w0, J=J, Lq=Lq, Lw=Lw, Lqu=Lqu, Lwu=Lwu,
                u=int(round(u)))


def draws(req: UcBoundRequest, n_updates: int):
    """All random numbers in their fixed order: initial (n, 9), then one (n, 6) per update."""
    rng = np.random.default_rng(req.seed)
    e0 = rng.standard_normal((req.n_trials, 9))
    ups = [rng.standard_normal((req.n_trials, 6)) for _ in range(n_updates)]
    return e0, ups


def initial_truth(req: UcBoundRequest, V: dict, e0: np.ndarray):
    """Per-trial true initial attitude (n, 4), rate (n, 3) and inertia (n, 3, 3)."""
    q = quat_multiply(V["q0"], rotvec_to_quat(e0[:, :3] @ V["Lq"].T))
    w = V["w0"] + e0[:, 3:6] @ V["Lw"].T
    S = 1.0 + req.sigma_J_rel * e0[:, 6:9]
    J = S[:, :, None] * V["J"][None] * S[:, None, :]
    return q, w, J


def rerotate_soa(p: np.ndarray, v: np.ndarray, q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Eq. 10 for one plan sample (p, v (3,)) and a batch of tumbles q (4, m), w (3, m): (6, m).

    Same result as `flight.control.reference.rerotate` (a test checks it), written with the
    quaternion rotation formula component by component to avoid (m, 3, 3) temporaries.
    """
    qx, qy, qz, qw = q[0], q[1], q[2], q[3]
    wx, wy, wz = w[0], w[1], w[2]
    ax = v[0] + wy * p[2] - wz * p[1]  # v_T + w_T x p_T
    ay = v[1] + wz * p[0] - wx * p[2]
    az = v[2] + wx * p[1] - wy * p[0]
    out = np.empty((6, q.shape[1]))
    for off, (x, y, z) in ((0, (p[0], p[1], p[2])), (3, (ax, ay, az))):
        tx = 2.0 * (qy * z - qz * y)  # t = 2 q_v x u; R u = u + qw t + q_v x t
        ty = 2.0 * (qz * x - qx * z)
        tz = 2.0 * (qx * y - qy * x)
        out[off] = x + qw * tx + (qy * tz - qz * ty)
        out[off + 1] = y + qw * ty + (qz * tx - qx * tz)
        out[off + 2] = z + qw * tz + (qx * ty - qy * tx)
    return out


def grid_indices(K: int, u: int) -> np.ndarray:
    return np.arange(0, K, u)


def _input_hash(req: UcBoundRequest) -> str:
    h = hashlib.sha256()
    meta = {k: getattr(req, k) for k in ("dt_s", "update_period_s", "online_updates", "sigma_J_rel",
                                          "n_trials", "sigmas", "max_step_s", "seed")}
    h.update(json.dumps(meta, sort_keys=True, default=float).encode())
    names = ("p_T", "v_T", "q_WT0", "w_T0", "J_T", "Sigma_q", "Sigma_w", "Sigma_q_update", "Sigma_w_update")
    for name in names:
        a = getattr(req, name)
        h.update(name.encode())
        if a is not None:
            h.update(np.ascontiguousarray(np.asarray(a, dtype="<f8")).tobytes())
    return h.hexdigest()


def uc_bound(req: UcBoundRequest) -> UcBoundReply:
    """The pure function: the bound for one request (raises ValueError naming a bad field)."""
    V = _validate(req)
    p, v, u, n = V["p"], V["v"], V["u"], req.n_trials
    ks = grid_indices(len(p), u)
    online = req.online_updates and req.update_period_s > 0
    n_upd = len(ks) - 1 if online else 0
    e0, ups = draws(req, n_upd)
    qt, wt, Jt = initial_truth(req, V, e0)
    # One batch, columns [truth (n) | held estimate (n) | nominal (1)], structure of arrays.
    q = np.concatenate([qt, np.tile(V["q0"], (n + 1, 1))]).T.copy()
    w = np.concatenate([wt, np.tile(V["w0"], (n + 1, 1))]).T.copy()
    if req.sigma_J_rel > 0:
        J = np.concatenate([Jt, np.tile(V["J"], (n + 1, 1, 1))]).transpose(1, 2, 0).copy()
        J_inv = np.linalg.inv(J.transpose(2, 0, 1)).transpose(1, 2, 0).copy()
    else:
        J, J_inv = V["J"], np.linalg.inv(V["J"])
    span = u * req.dt_s
    n_sub = max(1, int(math.ceil(span / req.max_step_s - 1e-9)))
    h = span / n_sub
    m_step = np.zeros((6, n))
    m_eq11 = np.zeros((6, n))
    m_track = np.zeros((6, n))
    T, E, NOM = slice(0, n), slice(n, 2 * n), slice(2 * n, 2 * n + 1)
    for j, k in enumerate(ks):
        x_all = rerotate_soa(p[k], v[k], q, w)  # (6, 2n+1)
        r_true, r_held, r_nom = x_all[:, T], x_all[:, E], x_all[:, NOM]
        np.maximum(m_eq11, np.abs(r_true - r_nom), out=m_eq11)
        if online and j >= 1:
            e = ups[j - 1]
            q[:, E] = quat_multiply(q[:, T].T, rotvec_to_quat(e[:, :3] @ V["Lqu"].T)).T
            w[:, E] = w[:, T] + (e[:, 3:] @ V["Lwu"].T).T
            r_post = rerotate_soa(p[k], v[k], q[:, E], w[:, E])
            np.maximum(m_step, np.abs(r_post - r_held), out=m_step)
            r_held = r_post
        np.maximum(m_track, np.abs(r_true - r_held), out=m_track)
        if j + 1 < len(ks):
            for _ in range(n_sub):
                q, w = rk4_step_soa(q, w, J, J_inv, h)
    sig = tuple(sorted({math.inf, *map(float, req.sigmas)}, reverse=True))
    ps = [sigma_to_quantile(s) for s in sig]

    def q_of(m):
        return np.stack([np.quantile(m, pp, axis=1, method="higher") for pp in ps])

    w_step, w_eq11, w_track = q_of(m_step), q_of(m_eq11), q_of(m_track)
    ih = _input_hash(req)
    hh = hashlib.sha256(ih.encode())
    for a in (np.array(sig), w_step, w_eq11, w_track):
        hh.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return UcBoundReply(True, "", req.request_id, sig, w_step, w_eq11, w_track, n, n_upd, ih, hh.hexdigest())


class UcBoundService:
    """Ground service wrapper: `handle(UcBoundRequest) -> UcBoundReply`, never raises.

    State: counters and a small cache keyed by the input hash (the computation is
    deterministic for a given seed, so a repeated request returns the identical reply).
    The lead's process wiring serves `handle` as a Zenoh queryable; no I/O here.
    """

    def __init__(self, max_trials: int = 200_000, cache_size: int = 8):
        self.max_trials = max_trials
        self.cache_size = cache_size
        self._cache: dict[str, UcBoundReply] = {}
        self.counters = {"requests": 0, "errors": 0, "cache_hits": 0}

    def handle(self, req: UcBoundRequest) -> UcBoundReply:
        self.counters["requests"] += 1
        rid = getattr(req, "request_id", "")
        try:
            if not isinstance(req, UcBoundRequest):
                raise ValueError(f"request: expected UcBoundRequest, got {type(req).__name__}")
            if isinstance(req.n_trials, int) and req.n_trials > self.max_trials:
                raise ValueError(f"n_trials: {req.n_trials} exceeds the service limit {self.max_trials}")
            key = _input_hash(req)
            if key in self._cache:
                self.counters["cache_hits"] += 1
                return dataclasses.replace(self._cache[key], request_id=req.request_id)
            reply = uc_bound(req)
        except Exception as exc:  # noqa: BLE001 - a service reply, not a crash
            self.counters["errors"] += 1
            return UcBoundReply(False, str(exc), str(rid))
        if len(self._cache) >= self.cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = reply
        return reply
