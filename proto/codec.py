"""Encode and decode skillcell messages by Zenoh encoding string.

Protobuf payloads carry ``application/protobuf;<full message name>``; JSON payloads carry
``application/json`` and use protobuf's JSON mapping (``json_format``, proto field names).
A payload without encoding (Zenoh's default ``zenoh/bytes``) is read as protobuf.
Everything that can go wrong raises :class:`CodecError` with a message fit for an error reply.
"""

from __future__ import annotations

import enum
from typing import TypeVar

from google.protobuf import json_format
from google.protobuf.message import DecodeError, Message

PROTOBUF = "application/protobuf"
JSON = "application/json"
_DEFAULT_ENCODINGS = ("", "zenoh/bytes", "application/octet-stream")
_JSON_ALIASES = (JSON, "text/json", "application/json5")

M = TypeVar("M", bound=Message)


class CodecError(ValueError):
    """A payload that cannot be read as the expected message, or an unsupported encoding."""


class WireFormat(enum.Enum):
    PROTOBUF = "protobuf"
    JSON = "json"


def encoding_for(message: Message | type[Message], fmt: WireFormat = WireFormat.PROTOBUF) -> str:
    """The Zenoh encoding string for ``message`` in ``fmt``."""
    if fmt is WireFormat.JSON:
        return JSON
    return f"{PROTOBUF};{message.DESCRIPTOR.full_name}"


def split_encoding(encoding: str | None) -> tuple[str, str]:
    """``"type/subtype;schema"`` → ``("type/subtype", "schema")``."""
    text = (encoding or "").strip()
    mime, _, schema = text.partition(";")
    return mime.strip().lower(), schema.strip()


def is_unspecified(encoding: str | None) -> bool:
    """Whether an encoding names no format (none, ``zenoh/bytes``, ``application/octet-stream``):
    what generic Zenoh tools send."""
    return split_encoding(encoding)[0] in _DEFAULT_ENCODINGS


def wire_format(encoding: str | None) -> WireFormat:
    """Which format an encoding string names; raise CodecError for anything else."""
    mime, _ = split_encoding(encoding)
    if mime == PROTOBUF or mime in _DEFAULT_ENCODINGS:
        return WireFormat.PROTOBUF
    if mime in _JSON_ALIASES:
        return WireFormat.JSON
    raise CodecError(f"unsupported encoding {encoding!r}: use '{PROTOBUF};<message>' or '{JSON}'")


def parse_format_name(name: str) -> WireFormat:
    """A selector parameter value (``json``, ``protobuf``, or a full encoding) → WireFormat."""
    lowered = name.strip().lower()
    for fmt in WireFormat:
        if lowered == fmt.value:
            return fmt
    return wire_format(lowered)


def encode(message: Message, fmt: WireFormat = WireFormat.PROTOBUF) -> tuple[bytes, str]:
    """Serialize ``message``; return ``(payload, encoding)``."""
    if fmt is WireFormat.JSON:
        text = json_format.MessageToJson(
            message,
            preserving_proto_field_name=True,
            always_print_fields_with_no_presence=True,
            indent=None,
        )
        return text.encode("utf-8"), JSON
    return message.SerializeToString(), encoding_for(message)


def decode(payload: bytes | None, encoding: str | None, message_type: type[M]) -> M:
    """Parse ``payload`` as ``message_type`` according to ``encoding``.

    An empty payload is the message with default fields. A protobuf schema naming another
    message type is refused rather than misread.
    """
    fmt = wire_format(encoding)
    expected = message_type.DESCRIPTOR.full_name
    data = bytes(payload or b"")
    if fmt is WireFormat.JSON:
        try:
            text = data.decode("utf-8", errors="strict")
        except UnicodeDecodeError as exc:
            raise CodecError(f"payload is not UTF-8 JSON for {expected}: {exc}") from exc
        if not text.strip():
            return message_type()
        try:
            return json_format.Parse(text, message_type())
        except (json_format.ParseError, ValueError, TypeError) as exc:
            raise CodecError(f"payload is not a valid JSON {expected}: {exc}") from exc
    _, schema = split_encoding(encoding)
    if schema and schema != expected:
        raise CodecError(f"expected a {expected} payload, got encoding schema {schema!r}")
    message = message_type()
    try:
        message.ParseFromString(data)
    except (DecodeError, ValueError, TypeError) as exc:
        raise CodecError(f"payload is not a valid protobuf {expected}: {exc}") from exc
    return message


def to_json_dict(message: Message) -> dict:
    """The JSON mapping as a dict (for ``--json`` output)."""
    return json_format.MessageToDict(
        message, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
    )
