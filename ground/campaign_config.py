"""Typed randomisation spec of a Monte Carlo campaign (the `campaign:` section of scenarios/campaign.yaml).

A campaign runs one base scenario many times; each case changes only what the spec randomises,
through scenario overrides (`--set plant.target.w_T0_deg_s=[...]`), so ground never needs the
plant's code: the field names are the plant's scenario keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from interfaces.config import ConfigError, nonneg, pos, within

PREFIX = "campaign"
PROCESS_NAMES = ("recorder", "ground", "flight", "plant")

# The scenario keys a case overrides (sim_plant/config.py's names; the top-level `seed`
# is the one seed every process derives its random streams from).
KEY_SEED = "seed"
KEY_W_T0 = "plant.target.w_T0_deg_s"
KEY_Q_WT0 = "plant.target.q_WT0"
KEY_P_WC0 = "plant.chaser.p_WC0_m"
KEY_FLIGHT_P_WC0 = "flight.pipeline.p_WC0"  # flight's Chaser placement (SLAM's prior): flight/config.py

# The room a case's Chaser must start in: sim_plant/config.py's WorkspaceConfig.size_m (the JEM box,
# centred at the W origin; tests/ground/test_campaign.py checks they agree) and the Chaser sphere's
# radius (assets/target_envisat.yaml `chaser_radius_m`).
ROOM_SIZE_M = (2.8, 3.4, 1.4)  # [m] along W x, y, z
CHASER_RADIUS_M = 0.2  # [m]


@dataclass
class TumbleSpec:
    """Initial angular velocity of the Target, w_T0 (in T): a direction and a magnitude."""

    axis: Literal["sphere", "cone", "fixed"] = "sphere"  # direction uniform on the sphere / in a cap / axis_T
    axis_T: tuple[float, float, float] = (0.0, 0.7071067811865476, 0.7071067811865476)  # case study's direction
    cone_half_angle_deg: float = field(default=30.0, metadata=within(0.0, 180.0, "deg"))
    rate_deg_s: tuple[float, float] = field(default=(4.5, 5.5), metadata=nonneg("deg/s"))  # |w_T0|; the LUT's range

    def validate(self) -> None:
        if not np.linalg.norm(self.axis_T) > 1e-9:
            raise ConfigError(f"{PREFIX}.tumble.axis_T", "must be non-zero")
        if self.rate_deg_s[0] > self.rate_deg_s[1]:
            raise ConfigError(f"{PREFIX}.tumble.rate_deg_s", f"lower bound exceeds upper bound {self.rate_deg_s}")


@dataclass
class ChaserSpec:
    """Initial Chaser position (in W): a nominal start plus a uniform offset in a box.

    The nominal start is `p_WC0_nominal_m`, or, with `standoff_m` set, `p_WT0_m + d direction_W` with
    the standoff d uniform in `standoff_m` (the Chaser's distance from the Target's nominal position).
    `flight_prior: nominal` also sets flight's Chaser placement prior (flight.pipeline.p_WC0) to the
    case's nominal start: the Chaser's team knows where it put the Chaser, not the offset."""

    p_WC0_nominal_m: tuple[float, float, float] = (0.0, 0.75, 0.0)  # [m] the case study's start
    offset_half_width_m: tuple[float, float, float] = field(default=(0.1, 0.1, 0.1), metadata=nonneg("m"))
    standoff_m: tuple[float, float] | None = field(default=None, metadata=pos("m"))  # None: p_WC0_nominal_m
    direction_W: tuple[float, float, float] = (0.0, 1.0, 0.0)  # from the Target to the nominal start
    p_WT0_m: tuple[float, float, float] = (0.0, -0.75, 0.0)  # [m] the Target's nominal position (plant)
    flight_prior: Literal["scenario", "nominal"] = "scenario"  # flight.pipeline.p_WC0: as is / nominal start

    def validate(self) -> None:
        if not np.linalg.norm(self.direction_W) > 1e-9:
            raise ConfigError(f"{PREFIX}.chaser.direction_W", "must be non-zero")
        if self.standoff_m is None:
            return
        lo, hi = self.standoff_m
        if lo > hi:
            raise ConfigError(f"{PREFIX}.chaser.standoff_m", f"lower bound exceeds upper bound {self.standoff_m}")
        # every start the spec can draw: inside the room, and outside the Target's swept sphere
        u = np.asarray(self.direction_W, float) / np.linalg.norm(self.direction_W)
        h = np.asarray(self.offset_half_width_m, float)
        ends = np.asarray(self.p_WT0_m, float) + np.outer((lo, hi), u)
        room = np.asarray(ROOM_SIZE_M, float) / 2.0 - CHASER_RADIUS_M
        top, bottom = ends.max(axis=0) + h, ends.min(axis=0) - h
        if np.any(top > room + 1e-9) or np.any(bottom < -room - 1e-9):
            raise ConfigError(
                f"{PREFIX}.chaser.standoff_m",
                f"starts from {np.round(bottom, 3).tolist()} to "
                f"{np.round(top, 3).tolist()} m put the Chaser sphere ({CHASER_RADIUS_M} m) outside "
                f"the room {list(ROOM_SIZE_M)} m (centres within +-{np.round(room, 3).tolist()})",
            )
        from flight.planning.geometry import load_geometry  # the Target's nominal shape

        g = load_geometry()
        clear = g.bounding_radius_m + g.chaser_radius_m
        nearest = float(np.linalg.norm(np.maximum(np.abs(lo * u) - h, 0.0)))  # the box's point nearest p_WT0
        if nearest <= clear:
            raise ConfigError(
                f"{PREFIX}.chaser.standoff_m",
                f"a start {nearest:.3f} m from the Target is inside its swept sphere plus the Chaser's ({clear:.3f} m)",
            )


@dataclass
class QuickSpec:
    """What `--quick` changes: fewer cases, a shorter scenario (a smoke test of the machinery)."""

    n: int = field(default=2, metadata={"range": (1, 1_000_000)})
    overrides: list[str] = field(default_factory=lambda: ["duration_s=5"])


@dataclass
class CampaignSpec:
    scenario: str = "case_study.yaml"  # base scenario; relative paths are relative to the spec file
    n: int = field(default=20, metadata={"range": (1, 1_000_000)})
    seed: int = field(default=2026, metadata={"range": (0, 2**63 - 1)})  # master seed
    workers: int | None = field(default=None, metadata={"range": (0, 1024)})  # None: cores // 2; 0: serial
    case_timeout_s: float = field(default=3600.0, metadata=pos("s"))  # wall-clock limit of one case
    processes: list[str] = field(default_factory=lambda: list(PROCESS_NAMES))
    overrides: list[str] = field(default_factory=list)  # applied to every case before its own
    keep_sessions: Literal["all", "failed"] = "all"  # failed: delete session.mcap of passed cases
    tumble: TumbleSpec = field(default_factory=TumbleSpec)
    target_attitude: Literal["identity", "uniform"] = "identity"  # q_WT0; uniform: uniform on SO(3)
    chaser: ChaserSpec = field(default_factory=ChaserSpec)
    quick: QuickSpec = field(default_factory=QuickSpec)

    def validate(self) -> None:
        bad = sorted(set(self.processes) - set(PROCESS_NAMES))
        if bad or not self.processes:
            raise ConfigError(f"{PREFIX}.processes", f"unknown or empty {bad}; choose from {list(PROCESS_NAMES)}")
        for name, items in (("overrides", self.overrides), ("quick.overrides", self.quick.overrides)):
            for i, o in enumerate(items):
                if "=" not in o:
                    raise ConfigError(f"{PREFIX}.{name}[{i}]", f"{o!r} must look like key.path=value")
