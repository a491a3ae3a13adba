"""The topology as data: every stream, its message type, QoS class and the one process that publishes it.

Key expressions are `rdv/@v<major>/<source>/<subject>`; `@v1` is a verbatim chunk, so a
wildcard such as `rdv/*/plant/imu` never matches another major version.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from google.protobuf.message import Message

from interfaces import msgs

PREFIX = "rdv"


class Qos(Enum):
    """QoS classes (README, Processes and topics): (priority, express, reliable, congestion drop)."""

    CONTROL = "control"      # real-time priority, express, reliable, block on congestion
    HEARTBEAT = "heartbeat"  # as CONTROL
    SENSOR = "sensor"        # interactive-high priority, reliable, block (lockstep must not lose it)
    TELEMETRY = "telemetry"  # data priority, reliable, block
    BULK = "bulk"            # point clouds: data-low priority, drop on congestion


@dataclass(frozen=True)
class Topic:
    subject: str            # "<source>/<subject>", e.g. "plant/imu"
    msg: type[Message]
    qos: Qos
    publisher: str          # the only process that may publish it
    doc: str = ""
    kind: str = "pubsub"    # "pubsub" or "query" (queryable served by `publisher`)

    @property
    def key(self) -> str:
        return key_of(self.subject, msgs.spec_of(self.msg).major)


def key_of(subject: str, major: int = msgs.MAJOR) -> str:
    return f"{PREFIX}/@v{major}/{subject}"


PROCESSES = ("plant", "flight", "ground", "recorder", "replay")

_TOPICS = [
    # plant: sensors, clock, truth
    Topic("plant/clock", msgs.ClockTick, Qos.CONTROL, "plant", "sim clock, one message per LLP tick"),
    Topic("plant/imu", msgs.ImuSample, Qos.SENSOR, "plant", "IMU, 62.5 Hz"),
    Topic("plant/hazcam", msgs.HazCamFrame, Qos.BULK, "plant", "HazCam ToF cloud in H, 5 Hz"),
    Topic("plant/localization", msgs.LocalizationPose, Qos.SENSOR, "plant", "localization stand-in, ~2 Hz"),
    Topic("plant/pmc_telemetry", msgs.PmcTelemetry, Qos.TELEMETRY, "plant", "propulsion state"),
    Topic("plant/truth", msgs.TruthState, Qos.TELEMETRY, "plant", "exact states, evaluation only"),
    Topic("plant/events", msgs.Event, Qos.TELEMETRY, "plant", "plant events"),
    Topic("plant/heartbeat", msgs.Heartbeat, Qos.HEARTBEAT, "plant", "application heartbeat"),
    # flight: command, acknowledgement, estimates, plan, control, timing
    Topic("flight/pmc_cmd", msgs.PmcCommand, Qos.CONTROL, "flight", "PMC command, 62.5 Hz"),
    Topic("flight/tick_ack", msgs.TickAck, Qos.CONTROL, "flight", "lockstep acknowledgement of a tick"),
    Topic("flight/nav", msgs.ChaserNav, Qos.TELEMETRY, "flight", "Chaser navigation state"),
    Topic("flight/target_estimate", msgs.TargetEstimate, Qos.TELEMETRY, "flight", "Target estimate"),
    Topic("flight/plan", msgs.MotionPlan, Qos.TELEMETRY, "flight", "motion plan"),
    Topic("flight/tube", msgs.TubeStatus, Qos.TELEMETRY, "flight", "tube MPC status, 5 Hz"),
    Topic("flight/ft_cmd", msgs.ForceTorqueCommand, Qos.TELEMETRY, "flight", "force/torque command"),
    Topic("flight/timing", msgs.TimingReport, Qos.TELEMETRY, "flight", "rate-group timing report"),
    Topic("flight/status", msgs.MissionStatus, Qos.TELEMETRY, "flight", "coordinator status"),
    Topic("flight/events", msgs.Event, Qos.TELEMETRY, "flight", "flight events"),
    Topic("flight/heartbeat", msgs.Heartbeat, Qos.HEARTBEAT, "flight", "application heartbeat"),
    # ground: mission commands, uncertainty bound service
    Topic("ground/mission_cmd", msgs.MissionCommand, Qos.CONTROL, "ground", "mission commands"),
    Topic("ground/ucbound", msgs.UcBoundRequest, Qos.TELEMETRY, "ground", "uncertainty bound (query)", "query"),
    Topic("ground/events", msgs.Event, Qos.TELEMETRY, "ground", "ground events"),
    Topic("ground/heartbeat", msgs.Heartbeat, Qos.HEARTBEAT, "ground", "application heartbeat"),
    # recorder
    Topic("recorder/heartbeat", msgs.Heartbeat, Qos.HEARTBEAT, "recorder", "application heartbeat"),
    Topic("replay/clock", msgs.ClockTick, Qos.CONTROL, "replay", "replay clock"),
]

TOPICS: dict[str, Topic] = {t.subject: t for t in _TOPICS}
BY_KEY: dict[str, Topic] = {t.key: t for t in _TOPICS}

# Reply type of each query topic.
QUERY_REPLIES: dict[str, type[Message]] = {"ground/ucbound": msgs.UcBoundReply}


def topic(subject: str) -> Topic:
    try:
        return TOPICS[subject]
    except KeyError:
        raise KeyError(f"unknown topic {subject!r}; known: {sorted(TOPICS)}") from None


def topic_for_key(key: str) -> Topic | None:
    return BY_KEY.get(str(key))
