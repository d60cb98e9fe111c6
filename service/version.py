"""The installed skillcell's version, for the status reply and the files we write."""

from __future__ import annotations

from importlib import metadata


def package_version() -> str:
    """The distribution's version, or ``0+unknown`` when skillcell is not installed."""
    try:
        return metadata.version("skillcell")
    except metadata.PackageNotFoundError:
        return "0+unknown"
