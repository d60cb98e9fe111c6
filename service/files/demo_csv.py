"""A folder of CSV demonstrations, one file per demo:
``t,x,y,z[,qx,qy,qz,qw][,process_on[,process_level]]``.

Times in seconds, positions in metres, orientations as quaternions (x, y, z, w), the tool's
process state 0/1 and its level 0..1. Every problem is reported as a :class:`DemoFileError`
naming the file and, where it applies, the line.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from skillcell.learning.demonstration import Demonstration, InvalidDemonstrationError

POSITION_COLUMNS = ("t", "x", "y", "z")
ORIENTATION_COLUMNS = ("qx", "qy", "qz", "qw")
PROCESS_COLUMNS = ("process_on", "process_level")
MIN_ROWS = 20


class DemoFileError(ValueError):
    """A demonstration file (or folder) cannot be used; the message names the file and line."""


def load_demo_file(path: Path) -> Demonstration:
    """Read one CSV demonstration. Raises DemoFileError."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError) as exc:
        raise DemoFileError(f"{path}: cannot read: {exc}") from exc
    if not rows:
        raise DemoFileError(f"{path}: empty file")
    header = [cell.strip().lower() for cell in rows[0]]
    if tuple(header[:4]) != POSITION_COLUMNS:
        raise DemoFileError(
            f"{path}: line 1: header must start with t,x,y,z, got {','.join(rows[0])!r}"
        )
    with_orientation = tuple(header[4:8]) == ORIENTATION_COLUMNS
    rest = tuple(header[8 if with_orientation else 4 :])
    if rest not in ((), PROCESS_COLUMNS[:1], PROCESS_COLUMNS):
        raise DemoFileError(
            f"{path}: line 1: after t,x,y,z the only columns allowed are qx,qy,qz,qw then "
            f"process_on[,process_level], got {','.join(rows[0])!r}"
        )
    process_at = 8 if with_orientation else 4
    width = len(header)
    values = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != width:
            raise DemoFileError(f"{path}: line {line}: expected {width} values, got {len(row)}")
        parsed = []
        for name, cell in zip(header, row, strict=True):
            try:
                number = float(cell)
            except ValueError:
                raise DemoFileError(
                    f"{path}: line {line}: column {name}: {cell.strip()!r} is not a number"
                ) from None
            if not math.isfinite(number):
                raise DemoFileError(f"{path}: line {line}: column {name}: {cell.strip()} value")
            parsed.append(number)
        if values and parsed[0] <= values[-1][0]:
            raise DemoFileError(
                f"{path}: line {line}: time {parsed[0]:g} s does not increase "
                f"(previous {values[-1][0]:g} s)"
            )
        values.append(parsed)
    if len(values) < MIN_ROWS:
        raise DemoFileError(f"{path}: {len(values)} data rows; at least {MIN_ROWS} needed")
    data = np.array(values)
    try:
        return Demonstration(
            times=data[:, 0],
            positions=data[:, 1:4],
            orientations=data[:, 4:8] if with_orientation else None,
            name=path.name,
            process_on=data[:, process_at] if rest else None,
            process_level=data[:, process_at + 1] if len(rest) == 2 else None,
        )
    except InvalidDemonstrationError as exc:
        raise DemoFileError(f"{path}: {exc}") from exc


def load_demo_folder(folder: Path, *, min_demos: int = 3) -> list[Demonstration]:
    """Read every ``*.csv`` in ``folder`` (sorted by name). Raises DemoFileError."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DemoFileError(f"{folder}: not a folder")
    files = sorted(folder.glob("*.csv"))
    demos = [load_demo_file(path) for path in files]
    if len(demos) < min_demos:
        raise DemoFileError(
            f"{folder}: {len(demos)} CSV demonstrations; at least {min_demos} needed"
        )
    with_orientation = {d.orientations is not None for d in demos}
    if len(with_orientation) > 1:
        missing = [d.name for d in demos if d.orientations is None]
        raise DemoFileError(
            f"{folder}: some files have qx,qy,qz,qw and some do not "
            f"({', '.join(missing)} lack them)"
        )
    return demos


def save_demo_file(demo: Demonstration, path: Path) -> None:
    """Write a demonstration in the format :func:`load_demo_file` reads."""
    columns = [demo.times[:, None], demo.positions]
    header = list(POSITION_COLUMNS)
    if demo.orientations is not None:
        columns.append(demo.orientations)
        header += list(ORIENTATION_COLUMNS)
    if demo.process_on is not None:
        columns.append(demo.process_on[:, None])
        header.append(PROCESS_COLUMNS[0])
        if demo.process_level is not None:
            columns.append(demo.process_level[:, None])
            header.append(PROCESS_COLUMNS[1])
    np.savetxt(
        path, np.hstack(columns), delimiter=",", header=",".join(header), comments="", fmt="%.9g"
    )
