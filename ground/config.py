"""Ground process configuration (the `ground:` section of a scenario)."""

from __future__ import annotations

from dataclasses import dataclass, field

from interfaces.config import ConfigError, nonneg


@dataclass
class MissionScript:
    """Mission commands ground sends at given sim times (the operator's script)."""

    start_at_s: float = field(default=0.5, metadata=nonneg("s"))   # START; negative disables
    abort_at_s: float = field(default=-1.0, metadata={"units": "s"})  # ABORT when >= 0


@dataclass
class UcBoundServiceConfig:
    max_trials: int = field(default=200_000, metadata={"range": (1, 10_000_000)})
    cache_size: int = field(default=8, metadata={"range": (0, 1000)})


@dataclass
class GroundConfig:
    mission: MissionScript = field(default_factory=MissionScript)
    ucbound: UcBoundServiceConfig = field(default_factory=UcBoundServiceConfig)

    def validate(self) -> None:
        if 0 <= self.mission.abort_at_s < self.mission.start_at_s:
            raise ConfigError("ground.mission.abort_at_s", "is before start_at_s")
