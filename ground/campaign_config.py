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
    """Initial Chaser position: a nominal start plus a uniform offset in a box (in W)."""

    p_WC0_nominal_m: tuple[float, float, float] = (0.0, 0.75, 0.0)  # [m] the case study's start
    offset_half_width_m: tuple[float, float, float] = field(default=(0.1, 0.1, 0.1), metadata=nonneg("m"))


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
