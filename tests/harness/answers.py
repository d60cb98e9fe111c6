"""Raw Zenoh query replies as values: ok with payload, or the decoded ErrorReply."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb


@dataclass(frozen=True)
class Answer:
    """One reply to a raw query: ok payload, or the decoded ErrorReply (None if not one)."""

    ok: bool
    payload: bytes
    encoding: str
    error: pb.ErrorReply | None = None
    error_text: str = ""


def collect(replies: Iterator[zenoh.Reply]) -> list[Answer]:
    answers = []
    for reply in replies:
        if reply.ok is not None:
            sample = reply.ok
            answers.append(Answer(True, sample.payload.to_bytes(), str(sample.encoding)))
            continue
        err = reply.err
        payload, encoding = err.payload.to_bytes(), str(err.encoding)
        try:
            error = codec.decode(payload, encoding, pb.ErrorReply)
        except codec.CodecError:
            error = None
        answers.append(
            Answer(False, payload, encoding, error, payload.decode("utf-8", errors="replace"))
        )
    return answers
