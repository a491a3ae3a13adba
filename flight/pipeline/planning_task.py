"""The planner task (MLP, on demand): `flight.planning.planner.Planner` with its LUT warm start.

Construction loads the LUT named by the config (path relative to the repository root) and
checks its content hash and that it was built for this Target inertia, approach time and
spline. Any failure, or no LUT configured, is a declared fallback: cold start, with the
reason kept in `lut_status` (the executive publishes it as an event).
`plan(t_ns, query_inputs)` builds the `PlanQuery` from the characterised Target estimate and
the Chaser state and returns the `PlanResult`. The start time is the planner's choice among the
configured start delays, offset by `plan_lead_s` (the plan cannot start before it and the
ground bound are available). Never raises.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from flight.planning.config import PlannerConfig
from flight.planning.geometry import TargetGeometry
from flight.planning.lut import Lut, LutError, load_lut
from flight.planning.planner import Planner, PlanQuery, PlanResult, SolverReport

REPO_ROOT = Path(__file__).resolve().parents[2]
UNLIMITED_S = 1e9  # [s] a host-time limit that never binds (NLopt and IPOPT take it as a number)


class PlanningTask:
    def __init__(self, cfg: PlannerConfig, J_T, lut_path: str = "", lut_sha256: str = "",
                 plan_lead_s: float = 0.0, clock: Callable[[], float] | None = None,
                 host_time_limit: bool = True, geometry: TargetGeometry | None = None):  # fmt: skip
        """`host_time_limit` False (deterministic timing): the solves are bounded by `max_iter` only,
        not by `max_time_s` of host time, so the plan does not depend on how busy the host is.
        `geometry`: the a-priori Target model's (flight/target_model.py; None: the planner's default file)."""
        if not host_time_limit:
            cfg = replace(cfg, max_time_s=UNLIMITED_S)
        self.cfg = cfg
        self.J_T = np.asarray(J_T, float).reshape(3, 3)
        self.plan_lead_s = float(plan_lead_s)
        self.planner = Planner(cfg, geom=geometry, clock=clock)
        self.lut: Lut | None = None
        self.lut_status = "cold start: no LUT configured"
        self.lut_ok = False
        if lut_path:
            path = Path(lut_path)
            path = path if path.is_absolute() else REPO_ROOT / path
            try:
                lut = load_lut(path, lut_sha256 or None)
                lut.check_scenario(self.J_T, cfg.t_f_s, cfg.n_free, cfg.degree)
                self.lut = lut
                self.lut_ok = True
                self.lut_status = f"LUT {lut_path} loaded: {lut.n_entries} entries, hash {lut.hash}"
            except (LutError, OSError, ValueError) as exc:
                self.lut_status = f"cold start: LUT {lut_path} refused: {exc}"

    @property
    def lut_hash(self) -> str:
        return self.lut.hash if self.lut is not None else ""

    def delays(self) -> list[float]:
        return [self.plan_lead_s + float(d) for d in self.cfg.start_delays_s]

    def plan(self, t_estimate_ns: int, q_WT0, w_T0, p_WT, p_WC0, v_WC0=None, J_T=None, p_T_MP=None) -> PlanResult:
        """`J_T`: the estimated inertia the Target's motion is predicted with (None: the a-priori one);
        `p_T_MP`: the estimated mating point in T (None: the geometry's)."""
        q = PlanQuery(
            t_estimate_ns=int(t_estimate_ns),
            q_WT0=np.asarray(q_WT0, float),
            w_T0=np.asarray(w_T0, float),
            J_T=self.J_T if J_T is None else np.asarray(J_T, float).reshape(3, 3),
            p_WT=np.asarray(p_WT, float),
            p_WC0=np.asarray(p_WC0, float),
            v_WC0=np.zeros(3) if v_WC0 is None else np.asarray(v_WC0, float),
            p_T_MP=None if p_T_MP is None else np.asarray(p_T_MP, float),
        )
        try:
            return self.planner.plan(q, lut=self.lut, delays=self.delays())
        except Exception as exc:  # noqa: BLE001 - a planner bug is a failed plan, not a crash
            text = traceback.format_exception_only(type(exc), exc)[-1].strip()
            rep = SolverReport(self.cfg.solver, "bad_input", False, False, 0, float("nan"), float("nan"),
                               float("inf"), {}, f"planner raised: {text}")  # fmt: skip
            return PlanResult(None, rep)
