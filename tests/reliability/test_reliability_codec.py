"""Property tests of every wire-message decoder in proto/codec.py.

Whatever arrives (random bytes, truncated protobuf, another message type, any encoding string,
JSON with wrong types, NaN/inf, odd strings), ``codec.decode`` returns the expected message type
or raises ``CodecError`` with a message; nothing else escapes. Valid messages of every type,
with extreme values, survive a protobuf and a JSON round trip bit for bit.
"""

from __future__ import annotations

import json
import math

from google.protobuf import json_format
from google.protobuf.message import Message
from hypothesis import given
from hypothesis import strategies as st

from harness.cases import PROPERTY_SETTINGS, report_cases
from harness.strategies import ODD_TEXT, hostile_json, messages
from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb

MESSAGE_TYPES: list[type[Message]] = sorted(
    (getattr(pb, name) for name in pb.DESCRIPTOR.message_types_by_name),
    key=lambda t: t.DESCRIPTOR.name,
)
ENCODINGS = [
    "",
    "zenoh/bytes",
    "application/octet-stream",
    codec.JSON,
    "text/json",
    "application/json5",
    "text/plain",
    "application/xml",
    "APPLICATION/JSON",
    " application/protobuf ; x ",
    *(codec.encoding_for(t) for t in MESSAGE_TYPES),
]


def assert_decodes_or_refuses(payload: bytes, encoding: str, message_type: type[Message]) -> bool:
    """True when decoded, False when refused with CodecError; anything else fails the test."""
    try:
        message = codec.decode(payload, encoding, message_type)
    except codec.CodecError as exc:
        assert str(exc), "a CodecError must say why"
        return False
    assert isinstance(message, message_type)
    return True


def test_random_bytes_and_encodings_decode_or_are_refused():
    seen = {"decoded": 0, "refused": 0}

    @PROPERTY_SETTINGS
    @given(
        payload=st.binary(max_size=200),
        encoding=st.sampled_from(ENCODINGS) | ODD_TEXT,
        message_type=st.sampled_from(MESSAGE_TYPES),
    )
    def prop(payload: bytes, encoding: str, message_type: type[Message]) -> None:
        ok = assert_decodes_or_refuses(payload, encoding, message_type)
        seen["decoded" if ok else "refused"] += 1

    prop()
    report_cases("codec.random_bytes", sum(seen.values()), **seen)
    assert seen["refused"] > 0 and sum(seen.values()) >= 100


def test_truncated_and_foreign_protobuf_decode_or_are_refused():
    seen = {"decoded": 0, "refused": 0}

    @PROPERTY_SETTINGS
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        source_type = data.draw(st.sampled_from(MESSAGE_TYPES))
        target_type = data.draw(st.sampled_from(MESSAGE_TYPES))
        wire = data.draw(messages(source_type)).SerializeToString()
        cut = data.draw(st.integers(0, len(wire)))
        encoding = data.draw(
            st.sampled_from(["", codec.encoding_for(source_type), codec.encoding_for(target_type)])
        )
        ok = assert_decodes_or_refuses(wire[:cut], encoding, target_type)
        seen["decoded" if ok else "refused"] += 1
        if encoding == codec.encoding_for(source_type) and source_type is not target_type:
            assert not ok, "a payload labelled as another message type must be refused"

    prop()
    report_cases("codec.truncated_foreign", sum(seen.values()), **seen)
    assert seen["refused"] > 0


def test_json_with_wrong_types_decodes_or_is_refused():
    seen = {"decoded": 0, "refused": 0}

    @PROPERTY_SETTINGS
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        message_type = data.draw(st.sampled_from(MESSAGE_TYPES))
        payload = data.draw(hostile_json(message_type) | st.binary(max_size=60))
        ok = assert_decodes_or_refuses(payload, codec.JSON, message_type)
        seen["decoded" if ok else "refused"] += 1

    prop()
    report_cases("codec.hostile_json", sum(seen.values()), **seen)
    assert seen["refused"] > seen["decoded"] / 10


def canonical_nans(message: Message) -> Message:
    """A copy of ``message`` with every NaN in a float or double field the canonical NaN."""
    copy = type(message)()
    copy.CopyFrom(message)
    for field, value in copy.ListFields():
        if field.type in (field.TYPE_DOUBLE, field.TYPE_FLOAT):
            values = list(value) if field.is_repeated else [value]
            fixed = [math.nan if math.isnan(v) else v for v in values]
            if field.is_repeated:
                value[:] = fixed
            else:
                setattr(copy, field.name, fixed[0])
        elif field.type == field.TYPE_MESSAGE:
            if field.message_type.GetOptions().map_entry:
                continue  # map values of message type are not used with floats here
            for nested in value if field.is_repeated else [value]:
                nested.CopyFrom(canonical_nans(nested))
    return copy


def test_canonical_nans_keep_everything_but_the_nan_bits():
    import struct

    odd_nan = struct.unpack("<d", struct.pack("<Q", 0x7FF8000000000001))[0]
    message = pb.KeyPoints(times=[1.0, odd_nan])
    fixed = canonical_nans(message)
    assert fixed.times[0] == 1.0 and math.isnan(fixed.times[1])
    assert struct.pack("<d", fixed.times[1]) == struct.pack("<d", math.nan)
    assert struct.pack("<d", message.times[1]) != struct.pack("<d", math.nan)  # untouched


def test_every_message_round_trips_through_protobuf_and_json():
    count = [0]

    @PROPERTY_SETTINGS
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        message_type = data.draw(st.sampled_from(MESSAGE_TYPES))
        message = data.draw(messages(message_type))
        exact = message.SerializeToString(deterministic=True)
        # JSON has one NaN: a NaN's sign and payload bits come back as the canonical NaN.
        canonical = canonical_nans(message).SerializeToString(deterministic=True)
        for fmt in codec.WireFormat:
            payload, encoding = codec.encode(message, fmt)
            back = codec.decode(payload, encoding, message_type)
            expected = canonical if fmt is codec.WireFormat.JSON else exact
            assert back.SerializeToString(deterministic=True) == expected, fmt
        count[0] += 1

    prop()
    report_cases("codec.round_trip", count[0])


def test_format_names_parse_or_are_refused():
    count = [0]

    @PROPERTY_SETTINGS
    @given(name=st.sampled_from(["json", "protobuf", "JSON", " json ", "xml", ""]) | ODD_TEXT)
    def prop(name: str) -> None:
        try:
            fmt = codec.parse_format_name(name)
        except codec.CodecError as exc:
            assert "unsupported encoding" in str(exc)
        else:
            assert fmt in codec.WireFormat
        count[0] += 1

    prop()
    report_cases("codec.format_names", count[0])


def test_non_finite_values_survive_json_as_the_mapping_spells_them():
    message = pb.TrackerSample(time=math.nan, position=pb.Vector3(x=math.inf, y=-math.inf))
    payload, encoding = codec.encode(message, codec.WireFormat.JSON)
    document = json.loads(payload)
    assert document["time"] == "NaN" and document["position"]["x"] == "Infinity"
    back = codec.decode(payload, encoding, pb.TrackerSample)
    assert math.isnan(back.time) and back.position.y == -math.inf
    # Valid JSON mapping syntax is all it takes: the JSON parser never sees bare NaN tokens.
    assert json_format.MessageToDict(back)["position"]["y"] == "-Infinity"


def test_deeply_nested_payloads_are_refused_not_a_recursion_crash():
    nested_json = [b"[" * 100_000, b'{"details": {"a": ' + b"[" * 5000 + b"]" * 5000 + b"}}"]
    for payload in nested_json:
        assert not assert_decodes_or_refuses(payload, codec.JSON, pb.Event)
    # Start-group tags nested 10 000 deep exceed protobuf's recursion limit.
    assert not assert_decodes_or_refuses(b"\x0b" * 10_000, "", pb.Event)
