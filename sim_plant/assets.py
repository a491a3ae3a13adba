"""Readers for the shared data files in `assets/`: Astrobee facts and the Target's virtual geometry.

The files are the contract shared with flight (which reads them with its own code); this module
only turns them into typed, validated objects for the plant. Errors name the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from interfaces.config import ConfigError, load_yaml

from .rotations import quat_normalize, quat_to_matrix

ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
ASTROBEE_YAML = ASSETS_DIR / "astrobee.yaml"
TARGET_YAML = ASSETS_DIR / "target_envisat.yaml"


def resolve_asset(path: str | Path) -> Path:
    """A path as given if absolute or existing, else relative to the repository's assets/."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return ASSETS_DIR / p


def _arr(d: dict[str, Any], key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    if key not in d:
        raise ConfigError(f"{where}.{key}", "is required")
    try:
        a = np.asarray(d[key], dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key}", f"must be numbers of shape {shape}") from None
    if a.shape != shape:
        raise ConfigError(f"{where}.{key}", f"must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{where}.{key}", "must be finite")
    return a


def _num(d: dict[str, Any], key: str, where: str, positive: bool = True) -> float:
    if key not in d:
        raise ConfigError(f"{where}.{key}", "is required")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ConfigError(f"{where}.{key}", f"must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise ConfigError(f"{where}.{key}", f"must be > 0, got {v}")
    return float(v)


# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PropulsionFacts:
    """Propulsion geometry and aerodynamic constants, in SI, nozzle arrays in command order (12)."""

    rho: float  # [kg/m^3]
    command_timeout_s: float  # [s]
    control_rate_hz: float  # [Hz]
    impeller_speeds_rpm: tuple[float, ...]  # [rpm]
    nominal_speed_rpm: float  # [rpm]
    impeller_diameter: float  # [m]
    impeller_height: float  # [m]
    cq2cp_poly: np.ndarray  # [-] highest power first
    max_cq: float  # [-]
    zero_thrust_area: np.ndarray  # (2,) [m^2]
    rotor_inertia: float  # [kg m^2]
    motor_torque: float  # [N m]
    flap_count: float  # [-]
    flap_length: float  # [m]
    intake_height: float  # [m]
    min_angle: float  # [rad]
    max_angle: float  # [rad]
    max_flap_rate: float  # [rad/s]
    names: tuple[str, ...]
    module: np.ndarray  # (12,) int, 0 or 1
    p_C: np.ndarray  # (12, 3) [m]
    exhaust_C: np.ndarray  # (12, 3) unit
    width: np.ndarray  # (12,) [m]
    cd: np.ndarray  # (12,) [-]


@dataclass(frozen=True)
class ImuFacts:
    rate_hz: float
    gyro_noise_density: float  # [rad/s/sqrt(Hz)]
    gyro_bias_random_walk: float  # [rad/s^(3/2)]
    gyro_bias_instability: float  # [rad/s]
    gyro_saturation: float  # [rad/s]
    accel_noise_density: float  # [m/s^2/sqrt(Hz)]
    accel_bias_random_walk: float  # [m/s^(5/2)]
    accel_bias_instability: float  # [m/s^2]
    accel_saturation: float  # [m/s^2]


@dataclass(frozen=True)
class HazCamFacts:
    width_px: int
    height_px: int
    hfov_rad: float
    vfov_rad: float
    range_min_m: float
    range_max_m: float
    frame_rate_hz: float
    p_CH: np.ndarray  # (3,) [m]
    q_CH: np.ndarray  # (4,) scalar last


@dataclass(frozen=True)
class AstrobeeFacts:
    mass: float  # [kg]
    inertia_C: np.ndarray  # (3, 3) [kg m^2]
    paper_force_limits_C: np.ndarray  # (3,) [N]
    propulsion: PropulsionFacts
    imu: ImuFacts
    hazcam: HazCamFacts


def load_astrobee(path: str | Path = ASTROBEE_YAML) -> AstrobeeFacts:
    """Parse assets/astrobee.yaml (see the comments there for every quantity's meaning)."""
    p = resolve_asset(path)
    d = load_yaml(p)
    w = p.name
    pr = d.get("propulsion")
    if not isinstance(pr, dict):
        raise ConfigError(f"{w}.propulsion", "is required (a mapping)")
    wp = f"{w}.propulsion"
    imp = pr.get("impeller", {})
    geo = pr.get("nozzle_geometry", {})
    noz = pr.get("nozzles")
    if not isinstance(noz, list) or len(noz) != 12:
        raise ConfigError(f"{wp}.nozzles", "must list 12 nozzles (2 modules x 6)")
    p_C = np.array([_arr(n, "p_C_m", (3,), f"{wp}.nozzles[{i}]") for i, n in enumerate(noz)])
    ex = np.array([_arr(n, "exhaust_dir_C", (3,), f"{wp}.nozzles[{i}]") for i, n in enumerate(noz)])
    if not np.allclose(np.linalg.norm(ex, axis=1), 1.0, atol=1e-9):
        raise ConfigError(f"{wp}.nozzles.exhaust_dir_C", "must be unit vectors")
    module = np.array([int(n.get("module", -1)) for n in noz])
    if sorted(module.tolist()) != [0] * 6 + [1] * 6:
        raise ConfigError(f"{wp}.nozzles.module", "must be 0 for six nozzles and 1 for six")
    prop = PropulsionFacts(
        rho=_num(pr, "air_density_kgm3", wp),
        command_timeout_s=_num(pr, "command_timeout_s", wp),
        control_rate_hz=_num(pr, "control_rate_hz", wp),
        impeller_speeds_rpm=tuple(float(s) for s in pr["impeller_speeds_rpm"]),
        nominal_speed_rpm=_num(pr, "nominal_impeller_speed_rpm", wp),
        impeller_diameter=_num(imp, "diameter_m", f"{wp}.impeller"),
        impeller_height=_num(imp, "height_m", f"{wp}.impeller"),
        cq2cp_poly=_arr(imp, "cq2cp_poly", (6,), f"{wp}.impeller"),
        max_cq=_num(imp, "max_cq", f"{wp}.impeller"),
        zero_thrust_area=_arr(imp, "zero_thrust_area_m2", (2,), f"{wp}.impeller"),
        rotor_inertia=_num(imp, "rotor_inertia_kgm2", f"{wp}.impeller"),
        motor_torque=_num(imp, "motor_nominal_torque_Nm", f"{wp}.impeller"),
        flap_count=_num(geo, "flap_count", f"{wp}.nozzle_geometry"),
        flap_length=_num(geo, "flap_length_m", f"{wp}.nozzle_geometry"),
        intake_height=_num(geo, "intake_height_m", f"{wp}.nozzle_geometry"),
        min_angle=_num(geo, "min_open_angle_rad", f"{wp}.nozzle_geometry"),
        max_angle=_num(geo, "max_open_angle_rad", f"{wp}.nozzle_geometry"),
        max_flap_rate=_num(geo, "max_flap_rate_rad_s", f"{wp}.nozzle_geometry"),
        names=tuple(str(n.get("name", i)) for i, n in enumerate(noz)),
        module=module,
        p_C=p_C,
        exhaust_C=ex,
        width=np.array([_num(n, "width_m", f"{wp}.nozzles[{i}]") for i, n in enumerate(noz)]),
        cd=np.array([_num(n, "discharge_coeff", f"{wp}.nozzles[{i}]") for i, n in enumerate(noz)]),
    )
    if not prop.max_angle > prop.min_angle:
        raise ConfigError(f"{wp}.nozzle_geometry.max_open_angle_rad", "must exceed min_open_angle_rad")
    im = d.get("imu", {})
    wi = f"{w}.imu"
    imu = ImuFacts(
        rate_hz=_num(im, "rate_hz", wi),
        gyro_noise_density=_num(im, "gyro_noise_density", wi),
        gyro_bias_random_walk=_num(im, "gyro_bias_random_walk", wi),
        gyro_bias_instability=_num(im, "gyro_bias_instability", wi),
        gyro_saturation=_num(im, "gyro_saturation", wi),
        accel_noise_density=_num(im, "accel_noise_density", wi),
        accel_bias_random_walk=_num(im, "accel_bias_random_walk", wi),
        accel_bias_instability=_num(im, "accel_bias_instability", wi),
        accel_saturation=_num(im, "accel_saturation", wi),
    )
    hc = d.get("hazcam", {})
    wh = f"{w}.hazcam"
    haz = HazCamFacts(
        width_px=int(_num(hc, "width_px", wh)),
        height_px=int(_num(hc, "height_px", wh)),
        hfov_rad=_num(hc, "hfov_rad", wh),
        vfov_rad=_num(hc, "vfov_rad", wh),
        range_min_m=_num(hc, "range_min_m", wh),
        range_max_m=_num(hc, "range_max_m", wh),
        frame_rate_hz=_num(hc, "frame_rate_hz", wh),
        p_CH=_arr(hc, "p_CH_m", (3,), wh),
        q_CH=quat_normalize(_arr(hc, "q_CH", (4,), wh)),
    )
    return AstrobeeFacts(
        mass=_num(d, "mass_kg", w),
        inertia_C=_arr(d, "inertia_C_kgm2", (3, 3), w),
        paper_force_limits_C=_arr(d, "paper_force_limits_C_N", (3,), w),
        propulsion=prop,
        imu=imu,
        hazcam=haz,
    )


# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Primitive:
    """One shape of the Target geometry, placed in T: a box (`size` = full edges) or a cylinder
    (`radius`, `length` along the primitive's local z, centred on its origin)."""

    name: str
    kind: str  # "box" | "cylinder"
    p_T: np.ndarray  # (3,) [m] centre in T
    q_T: np.ndarray  # (4,) orientation of the primitive frame in T, scalar last
    size: np.ndarray | None = None  # (3,) [m] box edges
    radius: float = 0.0  # [m] cylinder
    length: float = 0.0  # [m] cylinder

    @property
    def R_T(self) -> np.ndarray:
        return quat_to_matrix(self.q_T)


@dataclass(frozen=True)
class TargetGeometry:
    primitives: tuple[Primitive, ...]
    p_T_MP: np.ndarray  # (3,) [m] mating point in T
    chaser_radius: float  # [m]

    def bounding_radius(self) -> float:
        """Radius [m] of a sphere about the T origin enclosing every primitive."""
        r = 0.0
        for pr in self.primitives:
            if pr.kind == "box":
                ext = 0.5 * float(np.linalg.norm(pr.size))
            else:
                ext = math.hypot(pr.radius, 0.5 * pr.length)
            r = max(r, float(np.linalg.norm(pr.p_T)) + ext)
        return r


def load_target_geometry(path: str | Path = TARGET_YAML) -> TargetGeometry:
    """Parse assets/target_envisat.yaml (format_version 1)."""
    p = resolve_asset(path)
    d = load_yaml(p)
    w = p.name
    if d.get("format_version") != 1:
        raise ConfigError(f"{w}.format_version", f"unsupported format version {d.get('format_version')!r}")
    prims = d.get("primitives")
    if not isinstance(prims, list) or not prims:
        raise ConfigError(f"{w}.primitives", "must be a non-empty list")
    out = []
    for i, pr in enumerate(prims):
        wp = f"{w}.primitives[{i}]"
        kind = pr.get("type")
        p_T = _arr(pr, "p_T_m", (3,), wp)
        q_T = quat_normalize(_arr(pr, "q_T", (4,), wp))
        name = str(pr.get("name", f"primitive{i}"))
        if kind == "box":
            size = _arr(pr, "size_m", (3,), wp)
            if np.any(size <= 0):
                raise ConfigError(f"{wp}.size_m", "edges must be > 0")
            out.append(Primitive(name, "box", p_T, q_T, size=size))
        elif kind == "cylinder":
            out.append(
                Primitive(
                    name,
                    "cylinder",
                    p_T,
                    q_T,
                    radius=_num(pr, "radius_m", wp),
                    length=_num(pr, "length_m", wp),
                )
            )
        else:
            raise ConfigError(f"{wp}.type", f"must be 'box' or 'cylinder', got {kind!r}")
    return TargetGeometry(
        primitives=tuple(out),
        p_T_MP=_arr(d, "p_T_MP_m", (3,), w),
        chaser_radius=_num(d, "chaser_radius_m", w),
    )
