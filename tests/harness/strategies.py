"""Hypothesis strategies: any protobuf message of the wire format, odd text, hostile JSON."""

from __future__ import annotations

import json

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message
from hypothesis import strategies as st

_INT_RANGES = {
    FieldDescriptor.TYPE_INT32: (-(2**31), 2**31 - 1),
    FieldDescriptor.TYPE_SINT32: (-(2**31), 2**31 - 1),
    FieldDescriptor.TYPE_UINT32: (0, 2**32 - 1),
    FieldDescriptor.TYPE_INT64: (-(2**63), 2**63 - 1),
    FieldDescriptor.TYPE_UINT64: (0, 2**64 - 1),
}
ODD_TEXT = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=40)


def scalar(fd: FieldDescriptor) -> st.SearchStrategy:
    """Any value of a scalar field's type, NaN/inf and odd strings included."""
    if fd.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        if fd.type == FieldDescriptor.TYPE_FLOAT:
            return st.floats(width=32, allow_nan=True, allow_infinity=True)
        return st.floats(allow_nan=True, allow_infinity=True)
    if fd.type in _INT_RANGES:
        low, high = _INT_RANGES[fd.type]
        return st.integers(low, high)
    if fd.type == FieldDescriptor.TYPE_BOOL:
        return st.booleans()
    if fd.type == FieldDescriptor.TYPE_STRING:
        return ODD_TEXT
    if fd.type == FieldDescriptor.TYPE_BYTES:
        return st.binary(max_size=40)
    if fd.type == FieldDescriptor.TYPE_ENUM:
        return st.sampled_from([v.number for v in fd.enum_type.values])
    raise NotImplementedError(fd.type)


def messages(message_type: type[Message], depth: int = 0) -> st.SearchStrategy[Message]:
    """Valid messages of ``message_type`` with arbitrary field values (nested up to 2 deep)."""

    @st.composite
    def build(draw: st.DrawFn) -> Message:
        message = message_type()
        for fd in message_type.DESCRIPTOR.fields:
            if not draw(st.booleans()):
                continue
            is_map = fd.message_type is not None and fd.message_type.GetOptions().map_entry
            if is_map:
                key_field = fd.message_type.fields_by_name["key"]
                value_field = fd.message_type.fields_by_name["value"]
                entries = draw(st.dictionaries(scalar(key_field), scalar(value_field), max_size=3))
                getattr(message, fd.name).update(entries)
            elif fd.type == FieldDescriptor.TYPE_MESSAGE:
                if depth >= 2:
                    continue
                nested = messages(_child_class(message_type, fd), depth + 1)
                if fd.is_repeated:
                    for child in draw(st.lists(nested, max_size=3)):
                        getattr(message, fd.name).add().CopyFrom(child)
                else:
                    getattr(message, fd.name).CopyFrom(draw(nested))
            elif fd.is_repeated:
                getattr(message, fd.name).extend(draw(st.lists(scalar(fd), max_size=5)))
            else:
                setattr(message, fd.name, draw(scalar(fd)))
        return message

    return build()


def _child_class(message_type: type[Message], fd: FieldDescriptor) -> type[Message]:
    holder = getattr(message_type(), fd.name)
    return type(holder.add()) if fd.is_repeated else type(holder)


def json_values() -> st.SearchStrategy[object]:
    """JSON documents of any shape: wrong types, huge numbers, NaN spellings."""
    leaves = st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**70), 2**70),
        st.floats(allow_nan=True, allow_infinity=True),
        ODD_TEXT,
        st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1", "START", "0x10"]),
    )
    return st.recursive(
        leaves,
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(ODD_TEXT, inner, max_size=3),
        max_leaves=8,
    )


@st.composite
def hostile_json(draw: st.DrawFn, message_type: type[Message]) -> bytes:
    """A JSON object using the message's own field names with values of any type."""
    names = [f.name for f in message_type.DESCRIPTOR.fields] + ["unknown_field"]
    keys = draw(st.lists(st.sampled_from(names), max_size=5, unique=True))
    document = {key: draw(json_values()) for key in keys}
    text = json.dumps(document, allow_nan=True)
    cut = draw(st.integers(0, len(text)))
    return (text if draw(st.booleans()) else text[:cut]).encode("utf-8")
