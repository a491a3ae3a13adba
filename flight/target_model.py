"""The a-priori Target model: what the Chaser's team knows of the Target before flight.

One place. Every flight consumer of Target knowledge (SLAM and its model ties, the map search,
the model refinement, the polhode labelling, the tumble filter, the planner's collision
geometry, the mating point) takes it from the `TargetModel` built here from `flight.target`:

- the geometry file (primitives in T, the mating point, the Chaser's collision radius), by
  default `assets/target_envisat.yaml`;
- the inertia tensor J_T about the centre of mass, in T (paper Eq. 8), and how well it is known;
- the prior on the Target's centre of mass in W: where the team believes it was placed, and
  how well they know it.

This is a belief. The plant's Target is drawn from the same nominal values with errors that
flight never sees (`plant.target.model_error`); flight cannot import the plant, and its config
holds no path to the plant's section (tests/flight/test_target_model.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from flight.planning.geometry import TargetGeometry, load_geometry
from interfaces.config import ConfigError, nonneg, within

REPO_ROOT = Path(__file__).resolve().parents[1]
ASSETS = REPO_ROOT / "assets"
J_ENVISAT_T = (17023.3, 397.1, -2171.4, 397.1, 124825.7, 344.2, -2171.4, 344.2, 129112.2)  # [kg m^2] Eq. 8, in T


@dataclass
class TargetModelConfig:
    """`flight.target`: the a-priori Target model (see the module docstring)."""

    geometry_file: str = "target_envisat.yaml"  # in assets/, or a path relative to the repository root
    J_T: tuple[float, ...] = J_ENVISAT_T  # [kg m^2] 9 entries, row-major, in T
    p_WT_prior_m: tuple[float, float, float] = (0.0, -0.75, 0.0)  # [m] where the Target was placed
    p_WT_prior_sigma_m: float = field(default=0.3, metadata=nonneg("m"))  # 1-sigma per axis of that belief
    # How well the team knows J_T (1-sigma): each principal moment, relative, and the principal axes. The
    # tumble filter starts from J_T with these and learns the rest from the motion; 0 and 0: J_T is exact.
    J_moment_rel_sigma: float = field(default=0.05, metadata=within(0.0, 0.5, ""))
    J_axes_sigma_deg: float = field(default=1.0, metadata=within(0.0, 30.0, "deg"))
    # How well the team knows where the CoM is in the geometry (1-sigma per axis): the tumble filter
    # estimates the model origin's offset from the CoM it turns about, from this prior. 0: exact.
    com_sigma_m: float = field(default=0.01, metadata=within(0.0, 0.5, "m"))

    def validate(self) -> None:
        if len(self.J_T) != 9:
            raise ConfigError("flight.target.J_T", f"needs 9 entries, got {len(self.J_T)}")
        J = np.asarray(self.J_T, float).reshape(3, 3)
        if not np.allclose(J, J.T) or np.any(np.linalg.eigvalsh(J) <= 0):
            raise ConfigError("flight.target.J_T", "not symmetric positive definite")
        if not geometry_path(self.geometry_file).is_file():
            raise ConfigError("flight.target.geometry_file", f"file not found: {geometry_path(self.geometry_file)}")


@dataclass(frozen=True)
class TargetModel:
    """The a-priori model. `geometry` or `J_T` None: not known (a SLAM-only study)."""

    geometry: TargetGeometry | None
    J_T: np.ndarray | None  # (3, 3) [kg m^2] in T
    p_WT_prior: np.ndarray  # (3,) [m] in W
    p_WT_prior_sigma_m: float  # [m]
    J_moment_rel_sigma: float = 0.0  # [1] 1-sigma of each principal moment, relative (0: J_T exact)
    J_axes_sigma_rad: float = 0.0  # [rad] 1-sigma of the principal axes' orientation
    com_sigma_m: float = 0.0  # [m] 1-sigma per axis of the CoM's place in the geometry (0: exact)

    @property
    def p_T_MP(self) -> np.ndarray:
        """[m] the mating point in T, as the model has it."""
        if self.geometry is None:
            raise ValueError("the a-priori Target model has no geometry, hence no mating point")
        return np.asarray(self.geometry.p_T_MP, float)


UNKNOWN_TARGET = TargetModel(None, None, np.zeros(3), 0.3)  # nothing known: CoM near the W origin


def geometry_path(name: str) -> Path:
    """A geometry file name in assets/, or a path relative to the repository root (or absolute)."""
    p = Path(name)
    if p.is_absolute():
        return p
    return ASSETS / p if (ASSETS / p).is_file() or len(p.parts) == 1 else REPO_ROOT / p


@lru_cache(maxsize=8)
def _geometry(path: str) -> TargetGeometry:
    return load_geometry(path)


def load_target_model(cfg: TargetModelConfig | None = None) -> TargetModel:
    """The `TargetModel` of `flight.target` (defaults: the nominal Envisat-like Target)."""
    cfg = cfg or TargetModelConfig()
    return TargetModel(
        geometry=_geometry(str(geometry_path(cfg.geometry_file))),
        J_T=np.asarray(cfg.J_T, float).reshape(3, 3),
        p_WT_prior=np.asarray(cfg.p_WT_prior_m, float),
        p_WT_prior_sigma_m=float(cfg.p_WT_prior_sigma_m),
        J_moment_rel_sigma=float(cfg.J_moment_rel_sigma),
        J_axes_sigma_rad=float(np.radians(cfg.J_axes_sigma_deg)),
        com_sigma_m=float(cfg.com_sigma_m),
    )
