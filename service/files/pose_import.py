"""Checked pose channels into the store: the path every imported recording takes.

A channel (one tool's poses, as serialized ``TrackerSample``) from a file — MCAP
(:mod:`skillcell.service.files.mcap_import`) or C3D (:mod:`skillcell.service.files.c3d_import`) —
goes through :func:`skillcell.service.ingest.batches.check_batch`, the live recorder's decoding
and per-sample rules, and becomes a complete demonstration with the recorder's counts and quality
(gaps included). Any rejected sample refuses the channel with the message index, time and
reason; :func:`import_channels` checks every channel before it stores one (all or nothing).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from skillcell.service.ingest import tracker_batch as tb
from skillcell.service.ingest.batches import OpenDemo, PendingSamples, check_batch, record_batch
from skillcell.service.node.config import RecorderSection
from skillcell.service.storage.store import SampleBatch, SampleBlock, Store

MAX_LISTED = 5  # rejected samples named in the error


class ImportRefused(ValueError):
    """A file or channel that cannot become a demonstration (message for people)."""


@dataclass
class PoseChannel:
    """One channel's poses as serialized TrackerSamples, in the file's log-time order."""

    topic: str
    schema: str
    payloads: list[bytes] = field(default_factory=list)
    tool: str = ""
    skill: str = ""  # from our own Demo record, when the file has one
    note: str = ""


@dataclass(frozen=True)
class CheckedChannel:
    channel: PoseChannel
    recording: OpenDemo  # counts and quality, as the recorder keeps them
    blocks: list[SampleBlock]


def check_channel(channel: PoseChannel, limits: RecorderSection) -> CheckedChannel:
    """Run the recorder's checks on a channel; ImportRefused naming rejected samples."""
    n = len(channel.payloads)
    if n < 2:
        raise ImportRefused(f"{channel.topic}: {n} sample(s); a demonstration needs at least 2")
    pending = PendingSamples(slots=[0] * n, payloads=list(channel.payloads))
    recording = OpenDemo(0, channel.skill, channel.tool, limits)
    checked = check_batch(pending, [recording], limits)
    rejected = np.flatnonzero(checked.reasons).tolist()
    if rejected:
        lines = []
        for i in rejected[:MAX_LISTED]:
            code = int(checked.reasons[i])
            reason = tb.reason_text(code, limits.max_position_m)
            if code == tb.UNDECODED:
                reason += f": {checked.errors[i]}"
            lines.append(f"message {i} (t={checked.values[i, 0]!r}): {reason}")
        more = f" (and {len(rejected) - MAX_LISTED} more)" if len(rejected) > MAX_LISTED else ""
        raise ImportRefused(
            f"{channel.topic}: {len(rejected)} of {n} samples rejected by the recorder's "
            f"checks{more}: " + "; ".join(lines)
        )
    blocks, _ = record_batch(pending, checked, [recording], limits)
    return CheckedChannel(channel, recording, blocks)


def store_channel(store: Store, checked: CheckedChannel, skill: str, tool: str, note: str) -> int:
    """A checked channel as a complete demonstration; its id."""
    demo_id = store.create_demo(skill, tool, note)
    recording = checked.recording
    blocks = [SampleBlock(demo_id, b.first_seq, b.data) for b in checked.blocks]
    store.write_batch(SampleBatch(blocks=blocks))
    store.finish_demo(
        demo_id, "complete", recording.n_valid, recording.duration, recording.quality(note)
    )
    return demo_id


@dataclass(frozen=True)
class ImportedDemo:
    demo_id: int
    topic: str
    skill: str
    tool: str
    n_samples: int
    duration: float


def import_channels(
    store: Store,
    channels: Sequence[PoseChannel],
    limits: RecorderSection,
    *,
    source: str,
    skill: str = "",
    tool: str = "",
    note: str = "",
) -> list[ImportedDemo]:
    """Check every channel, then store each as a demonstration (``source`` names the file in
    the default note); nothing is stored when one is refused."""
    from skillcell.proto.keys import InvalidNameError, check_name, check_skill_name

    checked = [check_channel(channel, limits) for channel in channels]
    plans = []
    for item in checked:
        channel = item.channel
        demo_skill = skill or channel.skill
        if not demo_skill:
            raise ImportRefused(f"{channel.topic}: no skill in the file: name one (--skill)")
        demo_tool = tool or channel.tool or "imported"
        try:
            check_skill_name(demo_skill)
            check_name("tool", demo_tool)
        except InvalidNameError as error:
            raise ImportRefused(f"{channel.topic}: {error}") from error
        demo_note = note or f"imported from {source} {channel.topic}"
        plans.append((item, demo_skill, demo_tool, demo_note))
    imported = []
    for item, demo_skill, demo_tool, demo_note in plans:
        demo_id = store_channel(store, item, demo_skill, demo_tool, demo_note)
        imported.append(
            ImportedDemo(
                demo_id,
                item.channel.topic,
                demo_skill,
                demo_tool,
                item.recording.n_valid,
                item.recording.duration,
            )
        )
    return imported
