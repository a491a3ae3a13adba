"""Ground process configuration (the `ground:` section of a scenario)."""

from __future__ import annotations

from dataclasses import dataclass, field

from interfaces.config import ConfigError, nonneg, pos, within


@dataclass
class MissionScript:
    """Mission commands ground sends at given sim times (the operator's script)."""

    start_at_s: float = field(default=0.5, metadata=nonneg("s"))   # START at this sim time
    abort_at_s: float = field(default=-1.0, metadata={"units": "s"})  # ABORT when >= 0
    # Until flight's status shows a command taken, it is sent again (same id: executed at most
    # once) at this period, for at most `resend_for_s` (below flight's 30 s command age limit).
    resend_period_s: float = field(default=1.0, metadata=pos("s"))
    resend_for_s: float = field(default=20.0, metadata=within(0.0, 29.0, "s"))  # 0: send once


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
