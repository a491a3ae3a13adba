"""JEM workspace and truth collision checks (evaluation truth, not a flight input).

Chaser = sphere about its CoM (radius from assets/target_envisat.yaml). Against the Target's
primitives at the Target's true pose: signed minimum distance with python-fcl (negative =
penetration depth). Against the JEM box walls: the exact sphere-in-box clearance, computed in
closed form (an axis-aligned box needs no collision library). Transitions in and out of contact
are returned as events.
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np

from .assets import TargetGeometry
from .rotations import quat_to_matrix


@dataclass(frozen=True)
class PlantEvent:
    t_ns: int
    kind: str  # e.g. "target_collision_begin", "wall_contact_end", "pmc_timeout_begin"
    severity: str  # "info" | "warning" | "error"
    message: str
    value: float = float("nan")  # a number the event is about (clearance [m], count, ...)


@dataclass(frozen=True)
class ClearanceReport:
    target_clearance_m: float  # signed distance Chaser sphere - nearest Target primitive [m]
    target_nearest: str  # name of the nearest primitive
    target_collision: bool
    wall_clearance_m: float  # distance from the sphere to the nearest wall [m] (negative = through it)
    wall_nearest: str  # "+x", "-y", ...
    wall_collision: bool


class Workspace:
    """Inputs: `check(t_ns, p_WC, p_WT, q_WT)`. Outputs: (ClearanceReport, events).
    State: the contact flags of the last check (for begin/end events)."""

    def __init__(
        self,
        geometry: TargetGeometry,
        size_m: np.ndarray,
        center_W: np.ndarray,
        chaser_radius: float | None = None,
    ):
        self.size = np.asarray(size_m, dtype=float)
        self.center = np.asarray(center_W, dtype=float)
        self.r = geometry.chaser_radius if chaser_radius is None else float(chaser_radius)
        self._sphere = fcl.CollisionObject(fcl.Sphere(self.r), fcl.Transform())
        self._prims = []
        for pr in geometry.primitives:
            g = fcl.Box(*[float(s) for s in pr.size]) if pr.kind == "box" else fcl.Cylinder(pr.radius, pr.length)
            self._prims.append((pr.name, pr.R_T, pr.p_T, fcl.CollisionObject(g, fcl.Transform())))
        self._req = fcl.DistanceRequest()
        self._req_signed = fcl.DistanceRequest(enable_signed_distance=True)
        self._in_target = False
        self._in_wall = False

    def clearance(self, p_WC, p_WT, q_WT) -> ClearanceReport:
        R_WT = quat_to_matrix(q_WT)
        p_WT = np.asarray(p_WT, dtype=float)
        self._sphere.setTransform(fcl.Transform(np.eye(3), np.asarray(p_WC, dtype=float)))
        best, best_name = np.inf, ""
        for name, R_Tp, p_Tp, obj in self._prims:
            obj.setTransform(fcl.Transform(R_WT @ R_Tp, p_WT + R_WT @ p_Tp))
            # the unsigned query is exact for sphere-box / sphere-cylinder; it returns -1 on
            # contact, where the (GJK, ~1e-5 m) signed query gives the penetration depth
            d = fcl.distance(self._sphere, obj, self._req, fcl.DistanceResult())
            if d < 0:
                d = min(fcl.distance(self._sphere, obj, self._req_signed, fcl.DistanceResult()), 0.0)
            if d < best:
                best, best_name = d, name
        rel = np.asarray(p_WC, dtype=float) - self.center
        per_face = np.concatenate([0.5 * self.size - rel, 0.5 * self.size + rel]) - self.r  # +x,+y,+z,-x,-y,-z
        i = int(np.argmin(per_face))
        wall = ("+x", "+y", "+z", "-x", "-y", "-z")[i]
        return ClearanceReport(
            target_clearance_m=float(best),
            target_nearest=best_name,
            target_collision=bool(best <= 0.0),
            wall_clearance_m=float(per_face[i]),
            wall_nearest=wall,
            wall_collision=bool(per_face[i] <= 0.0),
        )

    def check(self, t_ns: int, p_WC, p_WT, q_WT) -> tuple[ClearanceReport, list[PlantEvent]]:
        rep = self.clearance(p_WC, p_WT, q_WT)
        ev: list[PlantEvent] = []
        if rep.target_collision != self._in_target:
            kind = "target_collision_begin" if rep.target_collision else "target_collision_end"
            sev = "error" if rep.target_collision else "info"
            ev.append(
                PlantEvent(t_ns, kind, sev, f"Chaser sphere vs Target '{rep.target_nearest}'", rep.target_clearance_m)
            )
            self._in_target = rep.target_collision
        if rep.wall_collision != self._in_wall:
            kind = "wall_contact_begin" if rep.wall_collision else "wall_contact_end"
            sev = "error" if rep.wall_collision else "info"
            ev.append(
                PlantEvent(t_ns, kind, sev, f"Chaser sphere vs JEM wall {rep.wall_nearest}", rep.wall_clearance_m)
            )
            self._in_wall = rep.wall_collision
        return rep, ev
