"""The folder of execution recordings: names, the latest, retention by age and size.

:mod:`skillcell.service.executor.recording` writes ``<UTC start>-e<execution>-<skill>.mcap`` files
here (``.part`` while written); ``skillcell export --execution`` and the ``export`` queryable read
them.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

SUFFIX = ".mcap"
PART = ".part"


class RecordingNotFound(ValueError):
    """No recording by that name (or none at all)."""


@dataclass(frozen=True)
class RecordingInfo:
    name: str  # file name without .mcap
    path: Path
    size: int  # bytes
    modified: float  # Unix time


def list_recordings(folder: Path) -> list[RecordingInfo]:
    """The finished recordings in ``folder``, oldest first (names start with the UTC time)."""
    if not folder.is_dir():
        return []
    found = []
    for path in folder.glob(f"*{SUFFIX}"):
        stat = path.stat()
        found.append(RecordingInfo(path.name[: -len(SUFFIX)], path, stat.st_size, stat.st_mtime))
    return sorted(found, key=lambda info: (info.name, info.modified))


def find_recording(folder: Path, name: str) -> Path:
    """A recording by name (``.mcap`` optional) or ``latest``; RecordingNotFound when absent."""
    recordings = list_recordings(folder)
    if name == "latest":
        if not recordings:
            raise RecordingNotFound(f"no execution recordings in {folder}")
        return recordings[-1].path
    stem = name[: -len(SUFFIX)] if name.endswith(SUFFIX) else name
    for info in recordings:
        if info.name == stem:
            return info.path
    known = ", ".join(info.name for info in recordings[-5:]) or "none"
    raise RecordingNotFound(f"no execution recording {name!r} in {folder} (latest: {known})")


def apply_retention(folder: Path, max_total_bytes: float, max_age_s: float) -> list[str]:
    """Delete recordings older than ``max_age_s``, then the oldest beyond
    ``max_total_bytes``; the names deleted."""
    deleted = []
    now = time.time()
    kept = []
    for info in list_recordings(folder):
        if now - info.modified > max_age_s:
            info.path.unlink(missing_ok=True)
            deleted.append(info.name)
        else:
            kept.append(info)
    total = sum(info.size for info in kept)
    for info in kept:
        if total <= max_total_bytes:
            break
        info.path.unlink(missing_ok=True)
        total -= info.size
        deleted.append(info.name)
    return deleted


def copy_recording(folder: Path, name: str, output: Path) -> str:
    """Copy a recording (by name or ``latest``) to ``output``; its name."""
    path = find_recording(folder, name)
    shutil.copyfile(path, output)
    return path.stem
