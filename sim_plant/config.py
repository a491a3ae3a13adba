"""Typed configuration of the plant (`plant:` section of a scenario).

Defaults are the paper's case study (Section 4.4.1) and Astrobee's values. Fields left `None`
take their value from the shared data files (assets/astrobee.yaml, assets/target_envisat.yaml),
so the numbers live in one place.

Case-study placement in the JEM box (W origin at the box centre, box 2.8 x 3.4 x 1.4 m along
W x, y, z): the Target at y = -0.75 m facing +x (q_WT0 = identity), the Chaser 1.5 m away along
+y at y = +0.75 m, at rest, facing port (C +x along W -y, towards the Target). That leaves
0.75 m between the Chaser's sphere and the +y wall and keeps the mating-point approach (0.60 m
from the Target centre, plus the Chaser radius) inside the 1.4 m height for this tumble.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from interfaces.config import ConfigError, build, nonneg, pos, within

ENVISAT_INERTIA_T = (
    (17023.3, 397.1, -2171.4),
    (397.1, 124825.7, 344.2),
    (-2171.4, 344.2, 129112.2),
)  # [kg m^2] paper Eq. 8, in the Envisat body frame T

PREFIX = "plant"


def _check_quat(q, path: str) -> None:
    n = float(np.linalg.norm(q))
    if not n > 1e-6:
        raise ConfigError(path, f"quaternion {list(q)} has (near) zero norm")


def _check_inertia(J, path: str) -> None:
    J = np.asarray(J, dtype=float)
    if J.shape != (3, 3):
        raise ConfigError(path, f"must be a 3 x 3 matrix, got shape {J.shape}")
    if not np.allclose(J, J.T, rtol=1e-9, atol=1e-12 * max(1.0, float(np.abs(J).max()))):
        raise ConfigError(path, "must be symmetric")
    ev = np.linalg.eigvalsh(J)
    if not np.all(ev > 0):
        raise ConfigError(path, f"not positive definite (eigenvalues {ev.tolist()})")
    I1, I2, I3 = ev
    if I1 + I2 < I3 * (1 - 1e-9):
        raise ConfigError(path, f"principal moments {ev.tolist()} violate the triangle inequality")


@dataclass
class ModelErrorConfig:
    """How the Target as built differs from the nominal model flight knows (sim_plant/model_error.py).
    Per-coordinate 1-sigma values, drawn once from the plant seed. All zero: the Target is the model."""

    geometry_sigma_m: float = field(default=0.01, metadata=within(0.0, 0.1, "m"))  # each dimension and centre
    com_sigma_m: float = field(default=0.01, metadata=within(0.0, 0.1, "m"))  # CoM offset, per axis
    moment_rel_sigma: float = field(default=0.05, metadata=within(0.0, 0.3, ""))  # each principal moment
    axes_sigma_deg: float = field(default=1.0, metadata=within(0.0, 30.0, "deg"))  # principal axes, per axis
    p_WT_sigma_m: float = field(default=0.05, metadata=within(0.0, 0.5, "m"))  # position vs the declared p_WT0_m


@dataclass
class TargetConfig:
    """The Target's nominal model and declared placement; `model_error` draws the truth from them."""

    inertia_T_kgm2: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] = (
        ENVISAT_INERTIA_T
    )
    q_WT0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # scalar last; facing +x
    w_T0_deg_s: tuple[float, float, float] = (0.0, 3.53, 3.53)  # [deg/s] in T, paper 4.4.1
    p_WT0_m: tuple[float, float, float] = (0.0, -0.75, 0.0)  # [m] declared placement (truth: + model_error)
    v_WT0_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s] (holds its position)
    max_step_s: float = field(default=0.016, metadata=within(1e-4, 1.0, "s"))  # attitude step
    model_error: ModelErrorConfig = field(default_factory=ModelErrorConfig)

    def validate(self) -> None:
        _check_inertia(self.inertia_T_kgm2, f"{PREFIX}.target.inertia_T_kgm2")
        _check_quat(self.q_WT0, f"{PREFIX}.target.q_WT0")


@dataclass
class ChaserConfig:
    p_WC0_m: tuple[float, float, float] = (0.0, 0.75, 0.0)  # [m] 1.5 m from the Target along +y
    v_WC0_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s]
    q_WC0: tuple[float, float, float, float] = (
        0.0,
        0.0,
        -0.7071067811865476,
        0.7071067811865476,
    )  # C +x = W -y
    w_C0_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [rad/s]
    mass_kg: float | None = field(default=None, metadata=pos("kg"))  # None: assets/astrobee.yaml
    inertia_C_kgm2: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] | None = (
        None
    )

    def validate(self) -> None:
        _check_quat(self.q_WC0, f"{PREFIX}.chaser.q_WC0")
        if self.inertia_C_kgm2 is not None:
            _check_inertia(self.inertia_C_kgm2, f"{PREFIX}.chaser.inertia_C_kgm2")


@dataclass
class PropulsionConfig:
    timeout_s: float | None = field(default=None, metadata=pos("s"))  # None: PMC max_timeout (2 s)
    spinup_time_constant_s: float = field(default=1.0, metadata=nonneg("s"))  # impeller speed loop
    initial_impeller_speed_rpm: float = field(default=2500.0, metadata=within(0.0, 2800.0, "rpm"))
    idle_impeller_speed_rpm: float = field(default=0.0, metadata=within(0.0, 2800.0, "rpm"))  # on timeout
    max_impeller_speed_rpm: float = field(default=2800.0, metadata=within(0.0, 3000.0, "rpm"))  # larger: rejected
    thrust_scale: tuple[float, float] = field(default=(1.0, 1.0), metadata=within(0.0, 2.0, ""))  # per PM
    set_points_only: bool = True  # speeds other than 0 and 2000/2500/2800 rpm are rejected


@dataclass
class ImuConfig:
    enabled: bool = True
    noise: bool = True
    # None: the Epson values of assets/astrobee.yaml
    accel_noise_density: float | None = field(default=None, metadata=nonneg("m/s^2/sqrt(Hz)"))
    accel_bias_random_walk: float | None = field(default=None, metadata=nonneg("m/s^(5/2)"))
    gyro_noise_density: float | None = field(default=None, metadata=nonneg("rad/s/sqrt(Hz)"))
    gyro_bias_random_walk: float | None = field(default=None, metadata=nonneg("rad/s^(3/2)"))
    # initial biases drawn N(0, std^2) per axis; None: the bias instability of the data sheet
    accel_bias0_std: float | None = field(default=None, metadata=nonneg("m/s^2"))
    gyro_bias0_std: float | None = field(default=None, metadata=nonneg("rad/s"))


@dataclass
class HazcamConfig:
    enabled: bool = True
    noise: bool = True
    rate_hz: float = field(default=5.0, metadata=within(0.1, 62.5, "Hz"))
    sigma_0_m: float = field(default=0.001, metadata=nonneg("m"))  # range noise at zero range
    sigma_k_per_m: float = field(default=0.004, metadata=nonneg("1/m"))  # sigma = s0 + k r^2: 1 cm at 1.5 m
    dropout: float = field(default=0.0, metadata=within(0.0, 1.0, ""))  # random missing returns
    max_incidence_deg: float = field(default=82.0, metadata=within(0.0, 90.0, "deg"))


@dataclass
class LocalizationConfig:
    """Astrobee's map-based localization stand-in (sim_plant/localization.py): white noise on a slowly
    drifting bias (first-order Gauss-Markov per axis), and dropouts in bursts. A sensor option: flight
    uses it only with `flight.pipeline.nav_source: localization` (or without the pipeline). The values
    are this model's declared ones (a few cm and tenths of a degree, the order Coltin et al. 2016 give
    for Astrobee's localization from visual landmarks), not a fit to flight data."""

    enabled: bool = True  # the SLAM benchmark scenario turns it off
    rate_hz: float = field(default=2.0, metadata=within(0.01, 62.5, "Hz"))
    sigma_p_m: float = field(default=0.005, metadata=nonneg("m"))  # white, per axis
    sigma_theta_rad: float = field(default=0.002, metadata=nonneg("rad"))  # white, per axis, in C
    bias_sigma_p_m: float = field(default=0.01, metadata=nonneg("m"))  # drifting bias, stationary sigma
    bias_sigma_theta_rad: float = field(default=0.005, metadata=nonneg("rad"))
    bias_tau_s: float = field(default=60.0, metadata=pos("s"))  # the biases' correlation time
    dropout_start_prob: float = field(default=0.02, metadata=within(0.0, 1.0, ""))  # per sample
    dropout_mean_s: float = field(default=1.5, metadata=pos("s"))  # mean burst length


@dataclass
class WorkspaceConfig:
    size_m: tuple[float, float, float] = field(default=(2.8, 3.4, 1.4), metadata=pos("m"))  # JEM box
    center_W_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    chaser_radius_m: float | None = field(default=None, metadata=pos("m"))  # None: target file


@dataclass
class DisturbanceConfig:
    enabled: bool = False
    constant_W_N: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N] e.g. air drift
    noise_std_N: float = field(default=0.0, metadata=nonneg("N"))  # white, per tick, per axis


@dataclass
class SegmentConfig:
    kind: Literal["hold", "lateral_arc", "vertical_arc", "radial"] = "hold"
    duration_s: float = field(default=10.0, metadata=pos("s"))
    amplitude: float = 0.0  # [rad] arcs, [m] radial


def _default_segments() -> list[SegmentConfig]:
    return [
        SegmentConfig("hold", 5.0, 0.0),
        SegmentConfig("lateral_arc", 40.0, 0.5),  # 0.5 rad out and back about W z
        SegmentConfig("vertical_arc", 40.0, 0.3),  # 0.3 rad up and back (stays 5 cm off the ceiling)
        SegmentConfig("radial", 30.0, -0.4),  # approach 0.4 m and recede
        SegmentConfig("hold", 5.0, 0.0),
    ]


@dataclass
class ScriptedMotionConfig:
    enabled: bool = False  # True: Chaser follows the path kinematically, propulsion ignored
    segments: list[SegmentConfig] = field(default_factory=_default_segments)
    z_ref_W: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def validate(self) -> None:
        zr = np.asarray(self.z_ref_W, dtype=float)
        if not np.linalg.norm(zr) > 0:
            raise ConfigError(f"{PREFIX}.scripted_motion.z_ref_W", "must be non-zero")
        el = sum(abs(s.amplitude) for s in self.segments if s.kind == "vertical_arc")
        if el >= np.radians(75):
            raise ConfigError(f"{PREFIX}.scripted_motion.segments", "vertical arcs must stay below 75 deg")


@dataclass
class FaultsConfig:
    """Sensor fault injection (sim_plant/faults.py, issue 9). Defaults: no faults."""

    hazcam_drop_p: float = field(default=0.0, metadata=within(0.0, 1.0, ""))  # probability a frame is lost
    drop_from_s: float = field(default=0.0, metadata=nonneg("s"))
    drop_until_s: float | None = field(default=None, metadata=nonneg("s"))  # None: to the end
    imu_stuck_at_s: float | None = field(default=None, metadata=nonneg("s"))  # None: never stuck
    imu_stuck_for_s: float = field(default=1.0, metadata=pos("s"))
    nan_burst_at_s: tuple[float, ...] = field(default=(), metadata=nonneg("s"))
    nan_burst_ticks: int = field(default=5, metadata={"range": (1, 100_000)})
    nan_sensors: tuple[Literal["imu", "hazcam", "localization"], ...] = ("imu",)
    delay_s: float = field(default=0.0, metadata=within(0.0, 10.0, "s"))  # e.g. 0.2
    delay_from_s: float = field(default=0.0, metadata=nonneg("s"))
    delay_until_s: float | None = field(default=None, metadata=nonneg("s"))
    delay_sensors: tuple[Literal["imu", "hazcam", "localization"], ...] = ("hazcam", "localization")

    def validate(self) -> None:
        for a, b in (("drop_from_s", "drop_until_s"), ("delay_from_s", "delay_until_s")):
            hi = getattr(self, b)
            if hi is not None and hi <= getattr(self, a):
                raise ConfigError(f"{PREFIX}.faults.{b}", f"must be after {a} ({getattr(self, a)} s)")


@dataclass
class PlantConfig:
    seed: int = field(default=0, metadata=nonneg(""))
    astrobee_file: str = "astrobee.yaml"  # in assets/ (or a path)
    target_file: str = "target_envisat.yaml"
    target: TargetConfig = field(default_factory=TargetConfig)
    chaser: ChaserConfig = field(default_factory=ChaserConfig)
    propulsion: PropulsionConfig = field(default_factory=PropulsionConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    hazcam: HazcamConfig = field(default_factory=HazcamConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    scripted_motion: ScriptedMotionConfig = field(default_factory=ScriptedMotionConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)

    def validate(self) -> None:
        from .assets import resolve_asset  # local: assets imports nothing from config

        for name in ("astrobee_file", "target_file"):
            path = resolve_asset(getattr(self, name))
            if not path.is_file():
                raise ConfigError(f"{PREFIX}.{name}", f"file not found: {path}")
        if self.propulsion.idle_impeller_speed_rpm > self.propulsion.max_impeller_speed_rpm:
            raise ConfigError(f"{PREFIX}.propulsion.idle_impeller_speed_rpm", "exceeds max_impeller_speed_rpm")
        if self.propulsion.initial_impeller_speed_rpm > self.propulsion.max_impeller_speed_rpm:
            raise ConfigError(f"{PREFIX}.propulsion.initial_impeller_speed_rpm", "exceeds max_impeller_speed_rpm")


def load_plant_config(data: dict[str, Any] | None = None, path: str = PREFIX) -> PlantConfig:
    """PlantConfig from the `plant:` mapping of a scenario; errors name `plant.<field>`."""
    return build(PlantConfig, data, path)
