"""The message contract: every message type, its version, the wire envelope and the one decode error.

Wire format of every payload on the bus (little endian):

    b"RDV" | major (u8) | minor (u8) | type id (u32, CRC-32 of the full message name) | protobuf bytes

The major version is also in the key expression (`rdv/@v1/...`). A payload of a newer major
version, of another type, or that does not parse raises `DecodeError` (and only that), without
touching the protobuf bytes when the envelope already says no. A newer *minor* version decodes:
proto3 ignores unknown fields. MCAP recordings store the bare protobuf bytes with the schema,
so Foxglove and other readers open them without this code.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass

from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

from interfaces.proto.v1 import common_pb2, flight_pb2, ground_pb2, options_pb2, plant_pb2, system_pb2

# Re-exported message classes (the names every package uses).
Header = common_pb2.Header
Vec3 = common_pb2.Vec3
Quat = common_pb2.Quat
Matrix = common_pb2.Matrix
Health = common_pb2.Health
ClockTick = plant_pb2.ClockTick
TickAck = plant_pb2.TickAck
ImuSample = plant_pb2.ImuSample
HazCamFrame = plant_pb2.HazCamFrame
PmcCommand = plant_pb2.PmcCommand
PmcTelemetry = plant_pb2.PmcTelemetry
LocalizationPose = plant_pb2.LocalizationPose
TruthState = plant_pb2.TruthState
ChaserNav = flight_pb2.ChaserNav
TargetEstimate = flight_pb2.TargetEstimate
SolverReport = flight_pb2.SolverReport
MotionPlan = flight_pb2.MotionPlan
TubeStatus = flight_pb2.TubeStatus
ForceTorqueCommand = flight_pb2.ForceTorqueCommand
TaskTiming = flight_pb2.TaskTiming
TimingReport = flight_pb2.TimingReport
UcBoundRequest = ground_pb2.UcBoundRequest
UcBoundReply = ground_pb2.UcBoundReply
ProcessState = system_pb2.ProcessState
Heartbeat = system_pb2.Heartbeat
Severity = system_pb2.Severity
Event = system_pb2.Event
MissionCommandKind = system_pb2.MissionCommandKind
MissionCommand = system_pb2.MissionCommand
MissionState = system_pb2.MissionState
MissionStatus = system_pb2.MissionStatus

# Enum values at module level too (msgs.MISSION_CMD_START, msgs.SEVERITY_WARNING, ...).
for _module in (common_pb2, system_pb2):
    for _enum in _module.DESCRIPTOR.enum_types_by_name.values():
        for _value in _enum.values:
            globals()[_value.name] = _value.number

MAGIC = b"RDV"
_ENVELOPE = struct.Struct("<3sBBI")
ENVELOPE_SIZE = _ENVELOPE.size  # [bytes]
MAJOR = 1  # major version this build speaks; also the `@v1` chunk of every key expression


@dataclass(frozen=True)
class MessageSpec:
    """A message type on the bus: its class and (major, minor) version."""

    cls: type[Message]
    major: int = MAJOR
    minor: int = 0

    @property
    def name(self) -> str:
        return self.cls.DESCRIPTOR.full_name

    @property
    def type_id(self) -> int:
        return zlib.crc32(self.name.encode())


# Top-level stream messages (those with a Header). Bump `minor` for additive changes; a
# breaking change is a new major version in interfaces/proto/v2 with v1 kept and a translation.
SPECS: dict[str, MessageSpec] = {
    spec.name: spec
    for spec in (
        MessageSpec(ClockTick),
        MessageSpec(TickAck),
        MessageSpec(ImuSample),
        MessageSpec(HazCamFrame),
        MessageSpec(PmcCommand),
        MessageSpec(PmcTelemetry),
        MessageSpec(LocalizationPose),
        MessageSpec(TruthState, minor=1),  # 1.1: p_T_MP
        MessageSpec(ChaserNav),
        MessageSpec(TargetEstimate),
        MessageSpec(MotionPlan),
        MessageSpec(TubeStatus, minor=1),  # 1.1: margin's unit 1 (v1.0 labelled it N; the same fraction)
        MessageSpec(ForceTorqueCommand),
        MessageSpec(TimingReport, minor=1),  # 1.1: per-task releases, p50/p95, degrade entries, deadline; cores
        MessageSpec(UcBoundRequest),
        MessageSpec(UcBoundReply),
        MessageSpec(Heartbeat),
        MessageSpec(Event),
        MessageSpec(MissionCommand),
        MessageSpec(MissionStatus),
    )
}
_BY_TYPE_ID = {spec.type_id: spec for spec in SPECS.values()}
assert len(_BY_TYPE_ID) == len(SPECS), "CRC-32 type id collision"


class DecodeError(ValueError):
    """The one error any decoder raises: bad envelope, wrong type, unsupported version, bad bytes."""


class VersionError(DecodeError):
    """The payload's major version is not the one this build speaks (refused without decoding)."""

    def __init__(self, type_name: str, got: int, supported: int):
        self.type_name = type_name
        self.got = got
        self.supported = supported
        newer = "newer" if got > supported else "older"
        super().__init__(
            f"{type_name}: {newer} major version v{got} refused; this build speaks v{supported}"
        )


def spec_of(cls_or_msg) -> MessageSpec:
    name = cls_or_msg.DESCRIPTOR.full_name
    try:
        return SPECS[name]
    except KeyError:
        raise KeyError(f"{name} is not a bus message type") from None


def envelope(spec: MessageSpec) -> bytes:
    """The 9-byte envelope that precedes a message's protobuf bytes on the bus."""
    return _ENVELOPE.pack(MAGIC, spec.major, spec.minor, spec.type_id)


def encode(msg: Message) -> bytes:
    """Envelope + protobuf bytes of a bus message."""
    return envelope(spec_of(msg)) + msg.SerializeToString()


def peek(data: bytes) -> tuple[MessageSpec, int, int]:
    """Read the envelope only: (spec, major, minor). Raises DecodeError / VersionError."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"payload must be bytes, got {type(data).__name__}")
    if len(data) < ENVELOPE_SIZE:
        raise DecodeError(f"payload of {len(data)} bytes is shorter than the {ENVELOPE_SIZE}-byte envelope")
    magic, major, minor, type_id = _ENVELOPE.unpack_from(data)
    if magic != MAGIC:
        raise DecodeError(f"bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    spec = _BY_TYPE_ID.get(type_id)
    if spec is None:
        raise DecodeError(f"unknown message type id 0x{type_id:08x}")
    if major != spec.major:
        raise VersionError(spec.name, major, spec.major)
    return spec, major, minor


def decode(data: bytes, expected: type[Message] | None = None) -> Message:
    """Decode an enveloped payload, optionally insisting on one type. Only DecodeError escapes."""
    spec, _major, _minor = peek(data)
    if expected is not None and spec.cls is not expected:
        raise DecodeError(f"expected {expected.DESCRIPTOR.full_name}, got {spec.name}")
    msg = spec.cls()
    try:
        msg.ParseFromString(memoryview(data)[ENVELOPE_SIZE:])  # no copy (a cloud is 460 kB)
    except Exception as exc:  # protobuf raises DecodeError of its own, RuntimeWarning, ValueError...
        raise DecodeError(f"{spec.name}: protobuf bytes do not parse: {exc}") from None
    return msg


def file_descriptor_set(cls: type[Message]) -> bytes:
    """Serialized FileDescriptorSet of a message's file and its dependencies (MCAP schema data)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        for dep in fd.dependencies:
            add(dep)
        seen.add(fd.name)
        proto = fds.file.add()
        fd.CopyToProto(proto)

    add(cls.DESCRIPTOR.file)
    return fds.SerializeToString(deterministic=True)


def _compute_digest() -> str:
    h = hashlib.sha256()
    for name in sorted(SPECS):
        spec = SPECS[name]
        h.update(f"{name}:{spec.major}.{spec.minor}\n".encode())
        h.update(file_descriptor_set(spec.cls))
    return h.hexdigest()[:16]


SCHEMA_DIGEST = _compute_digest()  # exchanged at start-up; a mismatch refuses to arm


def field_annotations(cls: type[Message]) -> dict[str, tuple[str, str, str]]:
    """{field name: (units, frame, invalid)} from the schema's field options."""
    out = {}
    for f in cls.DESCRIPTOR.fields:
        opts = f.GetOptions()
        out[f.name] = (
            opts.Extensions[options_pb2.units],
            opts.Extensions[options_pb2.frame],
            opts.Extensions[options_pb2.invalid],
        )
    return out


_LENGTH = re.compile(r"^length != (\d+)(.*)$")
_NUMBER = re.compile(r"^(<=|<)? ?(-?\d+)(?: = .*| \(.*\))?$")


def _rule(invalid: str, f) -> Callable[[object], bool] | None:
    """A test `value -> is invalid` for a field's declared invalid value, None if it states no rule."""
    base = invalid.split(" (v1.")[0]  # "(v1.0: ...)": how an older version reads, not the rule
    is_msg = f.type == FieldDescriptor.TYPE_MESSAGE
    if base == "-" or (f.is_repeated and is_msg and base != "absent"):
        return None
    if base == "absent" and is_msg and not f.is_repeated:
        return lambda v: v is None
    if base.startswith("empty"):
        return lambda v: len(v) == 0
    if base.startswith("NaN") and f.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        if f.is_repeated:
            return lambda v: len(v) == 0 or any(math.isnan(x) for x in v)
        return lambda v: math.isnan(v)
    if base in ("NaN", "all zero") and is_msg:
        comps = ("x", "y", "z", "w")
        if base == "NaN":
            return lambda v: v is None or any(math.isnan(getattr(v, c)) for c in comps if hasattr(v, c))
        return lambda v: v is None or not any(getattr(v, c) for c in comps if hasattr(v, c))
    if base == "rows == 0" and is_msg and not f.is_repeated:
        return lambda v: v is None or v.rows == 0
    m = _LENGTH.match(base)
    if m and f.is_repeated:
        n, rest = int(m.group(1)), m.group(2).strip()
        if not rest or rest.startswith("or "):  # "length != 9 or not PSD": the length judged
            return lambda v: len(v) != n
        return lambda v: len(v) == 0 or len(v) % n != 0
    m = _NUMBER.match(base)
    if m and not is_msg and not f.is_repeated:
        op, x = m.group(1), int(m.group(2))
        return {"<=": lambda v: v <= x, "<": lambda v: v < x}.get(op, lambda v: v == x)
    if f.enum_type is not None and base in f.enum_type.values_by_name:
        number = f.enum_type.values_by_name[base].number
        return lambda v: v == number
    if base == "false" and f.type == FieldDescriptor.TYPE_BOOL:
        return lambda v: v is False
    return None


def _value(msg: Message, f):
    if f.type == FieldDescriptor.TYPE_MESSAGE and not f.is_repeated:
        return getattr(msg, f.name) if msg.HasField(f.name) else None
    return getattr(msg, f.name)


def invalid_fields(msg: Message) -> dict[str, str]:
    """{field: its declared invalid} of the fields of `msg` that carry their declared invalid value.

    Judged where the annotation states a rule: "absent", "empty", "NaN", "all zero", "rows == 0",
    "length != k" ("length != k n_steps" and the like: not a non-empty multiple of k), "<= 0", "< 0",
    a number, an enum value's name, "false"; a "(v1.0: ...)" note is not part of it. "-" and free
    text are not judged (`unjudged_fields`). proto3 does not tell an unset double from 0.0: a
    producer check also needs every field set (`Message.ListFields`)."""
    out = {}
    for f in msg.DESCRIPTOR.fields:
        invalid = f.GetOptions().Extensions[options_pb2.invalid]
        rule = _rule(invalid, f)
        if rule is not None and rule(_value(msg, f)):
            out[f.name] = invalid
    return out


def unjudged_fields(cls: type[Message]) -> list[str]:
    """Fields whose declared invalid `invalid_fields` cannot judge (free text; "-" is not listed)."""
    return [f.name for f in cls.DESCRIPTOR.fields
            if f.GetOptions().Extensions[options_pb2.invalid].split(" (v1.")[0] != "-"
            and _rule(f.GetOptions().Extensions[options_pb2.invalid], f) is None]  # fmt: skip
