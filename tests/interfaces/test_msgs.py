"""The message contract: round trips, the one decode error, versions, annotations."""

import struct
import zlib

import pytest
from google.protobuf.descriptor import FieldDescriptor
from hypothesis import given, settings
from hypothesis import strategies as st

from interfaces import msgs


def _fill(msg, depth=0):
    """Set every field of a message to a non-default value (recursively)."""
    for f in msg.DESCRIPTOR.fields:
        if f.message_type is not None and f.message_type.GetOptions().map_entry:
            getattr(msg, f.name)["k"] = "v"
        elif f.type == FieldDescriptor.TYPE_MESSAGE:
            if f.is_repeated:
                _fill(getattr(msg, f.name).add(), depth + 1)
            else:
                _fill(getattr(msg, f.name), depth + 1)
        else:
            value = {
                FieldDescriptor.TYPE_DOUBLE: 1.25, FieldDescriptor.TYPE_FLOAT: 0.5,
                FieldDescriptor.TYPE_INT64: -7, FieldDescriptor.TYPE_UINT64: 7,
                FieldDescriptor.TYPE_INT32: -3, FieldDescriptor.TYPE_UINT32: 3,
                FieldDescriptor.TYPE_BOOL: True, FieldDescriptor.TYPE_STRING: "abc",
                FieldDescriptor.TYPE_BYTES: b"\x00\x01", FieldDescriptor.TYPE_ENUM: 1,
            }[f.type]
            if f.is_repeated:
                getattr(msg, f.name).extend([value, value])
            else:
                setattr(msg, f.name, value)
    return msg


ALL = sorted(msgs.SPECS)


@pytest.mark.parametrize("name", ALL)
def test_every_message_round_trips(name):
    spec = msgs.SPECS[name]
    m = _fill(spec.cls())
    back = msgs.decode(msgs.encode(m), spec.cls)
    assert back == m
    assert back.header.source == "abc"


@pytest.mark.parametrize("name", ALL)
def test_every_field_has_units_frame_and_invalid(name):
    def walk(cls, seen):
        if cls.DESCRIPTOR.full_name in seen:
            return
        seen.add(cls.DESCRIPTOR.full_name)
        for fname, (units, frame, invalid) in msgs.field_annotations(cls).items():
            assert units and frame and invalid, f"{cls.DESCRIPTOR.full_name}.{fname} lacks units/frame/invalid"
        for f in cls.DESCRIPTOR.fields:
            if f.message_type is not None and not f.message_type.GetOptions().map_entry:
                walk(f.message_type._concrete_class, seen)

    walk(msgs.SPECS[name].cls, set())


@pytest.mark.parametrize("name", ALL)
def test_every_stream_message_has_a_header(name):
    assert msgs.SPECS[name].cls.DESCRIPTOR.fields_by_name["header"].number == 1


def test_newer_major_version_is_refused_without_decoding():
    good = msgs.encode(msgs.ImuSample())
    spec = msgs.spec_of(msgs.ImuSample)
    newer = struct.pack("<3sBBI", b"RDV", spec.major + 1, 0, spec.type_id) + b"\xff\xff garbage"
    with pytest.raises(msgs.VersionError) as err:
        msgs.decode(newer, msgs.ImuSample)
    assert "newer major version v2" in str(err.value) and "rdv.v1.ImuSample" in str(err.value)
    assert isinstance(err.value, msgs.DecodeError)
    assert msgs.decode(good, msgs.ImuSample) == msgs.ImuSample()


def test_newer_minor_version_decodes_and_ignores_unknown_fields():
    spec = msgs.spec_of(msgs.TickAck)
    m = msgs.TickAck(tick=5)
    unknown_field = bytes([0x98, 0x06, 0x01])  # tag of field 99 as varint (99 << 3 = 0x318), value 1
    envelope = struct.pack("<3sBBI", b"RDV", spec.major, spec.minor + 3, spec.type_id)
    data = envelope + m.SerializeToString() + unknown_field
    assert msgs.decode(data, msgs.TickAck).tick == 5


def test_wrong_type_and_unknown_type_are_decode_errors():
    data = msgs.encode(msgs.TickAck(tick=1))
    with pytest.raises(msgs.DecodeError, match="expected rdv.v1.ImuSample"):
        msgs.decode(data, msgs.ImuSample)
    bogus = struct.pack("<3sBBI", b"RDV", 1, 0, zlib.crc32(b"rdv.v1.Nope")) + b""
    with pytest.raises(msgs.DecodeError, match="unknown message type"):
        msgs.decode(bogus)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256), st.sampled_from(ALL))
def test_random_bytes_raise_only_decode_error(data, name):
    cls = msgs.SPECS[name].cls
    try:
        msgs.decode(data, cls)
    except msgs.DecodeError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256), st.sampled_from(ALL))
def test_random_bodies_behind_a_valid_envelope_raise_only_decode_error(body, name):
    spec = msgs.SPECS[name]
    try:
        msgs.decode(msgs.envelope(spec) + body, spec.cls)
    except msgs.DecodeError:
        pass


def test_schema_digest_is_stable_and_short():
    assert len(msgs.SCHEMA_DIGEST) == 16
    assert msgs.SCHEMA_DIGEST == msgs._compute_digest()


def test_generated_code_is_fresh():
    pytest.importorskip("grpc_tools")
    from interfaces.proto import generate

    assert generate.main(["--check"]) == 0, "run: python -m interfaces.proto.generate"


def test_message_docs_are_fresh():
    from interfaces import docgen

    assert docgen.main(["--check"]) == 0, "run: python -m interfaces.docgen"


def test_invalid_fields_reads_each_declared_invalid_value():
    """`invalid_fields` judges a field by its `invalid` annotation: an empty ChaserNav is all invalid, a
    filled one has none; a NaN component, a wrong length and a "(v1.0: ...)" note are read."""
    assert set(msgs.invalid_fields(msgs.ChaserNav())) == set(msgs.field_annotations(msgs.ChaserNav))
    nav = msgs.ChaserNav(health=msgs.HEALTH_VALID, source_estimator="slam")
    nav.header.seq = 1
    for name in ("p_WC", "v_WC", "w_C", "b_acc_C", "b_gyro_C", "sigma_p_W", "sigma_v_W", "sigma_att_C"):
        getattr(nav, name).x = 0.0
    nav.q_WC.w = 1.0
    assert msgs.invalid_fields(nav) == {}
    nav.p_WC.y = float("nan")
    assert msgs.invalid_fields(nav) == {"p_WC": "NaN"}
    tube = msgs.TubeStatus(z_W=[0.0] * 6, z_horizon_W=[0.0] * 12, x_tightened=[1.0] * 11, solve_ms=float("nan"))
    bad = msgs.invalid_fields(tube)
    assert "z_W" not in bad and "z_horizon_W" not in bad  # 6 and a multiple of 6 (N+1)
    assert bad["x_tightened"] == "length != 12 (v1.0: never set, empty)" and "solve_ms" in bad
    assert "feasible" not in bad and "margin" not in bad  # "-"; an unset double reads 0.0, not NaN
    assert msgs.invalid_fields(msgs.TimingReport(llp_cores=1))["mlp_cores"] == "0 (v1.0: one core)"


def test_every_declared_invalid_value_but_two_free_texts_is_judged():
    """A new field whose invalid value `invalid_fields` cannot read shows up here."""
    unjudged = {n: msgs.unjudged_fields(s.cls) for n, s in msgs.SPECS.items() if msgs.unjudged_fields(s.cls)}
    assert unjudged == {"rdv.v1.HazCamFrame": ["xyz_H"], "rdv.v1.PmcCommand": ["nozzle_open"]}
