"""Ground-side configuration of the offline LUT build (and the planner bench's scenario).

YAML layout (every key optional; defaults are the paper's case study):

    lut:
      n_entries: 200
      planner: {t_f_s: 60.0, ...}      # flight.planning.config.PlannerConfig
"""

from __future__ import annotations

from dataclasses import dataclass, field

from flight.planning.config import PlannerConfig
from interfaces.config import ConfigError, nonneg, pos, within

ENVISAT_J_T = (
    (17023.3, 397.1, -2171.4),
    (397.1, 124825.7, 344.2),
    (-2171.4, 344.2, 129112.2),
)  # [kg m^2] paper Eq. 8 (the LUT depends on it only up to scale)


@dataclass
class LutBuildConfig:
    """What the LUT covers and how it is built on Dask."""

    n_entries: int = field(default=200, metadata=within(1, 10_000_000, "1"))
    seed: int = field(default=0, metadata=nonneg("1"))
    chunk_size: int = field(default=4, metadata=within(1, 100_000, "1"))  # entries per Dask task
    n_workers: int = field(default=2, metadata=within(1, 4096, "1"))  # embedded LocalCluster workers
    rate_min_deg_s: float = field(default=1.0, metadata=nonneg("deg/s"))  # sampled |w_T0|
    rate_max_deg_s: float = field(default=5.0, metadata=pos("deg/s"))
    J_T: tuple[tuple[float, float, float], ...] = ENVISAT_J_T  # [kg m^2]
    # The case-study placement in the JEM (sim_plant/config.py): the plan's box is the JEM walls.
    p_WT: tuple[float, float, float] = (0.0, -0.75, 0.0)  # [m] Target CoM
    p_WC0: tuple[float, float, float] = (0.0, 0.75, 0.0)  # [m] nominal Chaser start (1.5 m along +y)
    detour_m: float = field(default=0.4, metadata=nonneg("m"))  # multi-start mid-course offsets
    build_delays_s: list[float] | None = None  # start delays tried per entry (default: the planner's)
    out: str = "artifacts/lut/envisat_lut.npz"  # relative to the working directory
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def validate(self) -> None:
        if self.rate_min_deg_s > self.rate_max_deg_s:
            raise ConfigError("lut.rate_min_deg_s", "larger than lut.rate_max_deg_s")
        if len(self.J_T) != 3 or any(len(r) != 3 for r in self.J_T):
            raise ConfigError("lut.J_T", "must be a 3x3 matrix")
