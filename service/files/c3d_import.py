"""Import C3D recordings (Vicon, Qualisys, OptiTrack exports) as demonstrations.

Read with ``ezc3d`` (maintained, a C++ core returning numpy arrays, manylinux wheels; its writer
is what the tests write Vicon- and Qualisys-like files with; the pure-Python ``c3d`` package was
not evaluated here). What is taken from the file:

- markers: ``POINT:LABELS`` (a Vicon label ``Subject:Marker`` also answers to ``Marker``) and the
  point data; a marker is missing in a frame when its coordinates are NaN or its residual is
  negative (the C3D mark of an invalid point);
- units: ``POINT:UNITS`` (``mm``, ``cm``, ``m``); a file without it, or with another unit, is
  refused: a wrong unit would scale the whole demonstration silently;
- axes: ``POINT:X_SCREEN`` / ``POINT:Y_SCREEN``, the file's horizontal and vertical axis (``+X``
  / ``+Z`` in Vicon and Qualisys exports, ``+X`` / ``+Y`` in Motive's Y-up ones), mapped onto
  the tracker frame's Z up (:func:`skillcell.service.trackers.frames.axes_from_screen`); without
  them Z up is assumed and said so; ``axes`` overrides;
- time: frame ``first_frame + i`` (the header's, counted from 0) at ``POINT:RATE`` is at
  ``(first_frame + i) / rate`` seconds, the time base of ``EVENT:TIMES`` (minutes, seconds);
- demonstrations: by the file's events (``EVENT:LABELS`` with ``EVENT:CONTEXTS``; each event
  labelled ``start`` opens one, the next labelled ``stop`` closes it, or with one label each
  event runs to the next), or by given time ranges, or the whole file.

One marker gives positions only. Three or more give a rigid body: its frame is built once from
the first frame in which every marker is seen (origin at the markers' centroid, x toward the
first marker, z normal to the plane of the first three, y = z × x), and each frame's pose is the
least-squares fit of that marker pattern (Kabsch); a fit worse than :data:`MAX_FIT_RMS_M` (a
marker swapped or mislabelled) refuses the file. A missing marker inside a demonstration refuses
the file with the frames and times: a gap in a C3D trial is the capture software's to fill or
the user's to cut out (give ranges), never interpolated here. Every sample then goes through the
recorder's checks (:mod:`skillcell.service.files.pose_import`); nothing is stored unless every
demonstration passes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.files.pose_import import (
    ImportedDemo,
    ImportRefused,
    PoseChannel,
    import_channels,
)
from skillcell.service.node.config import RecorderSection
from skillcell.service.storage.store import Store
from skillcell.service.trackers.frames import (
    UNITS_M,
    FrameConvention,
    FrameError,
    axes_from_screen,
)

MAX_FIT_RMS_M = 0.003  # rigid-body fit residual (RMS over the markers) above which we refuse
MAX_LISTED = 3  # missing stretches named in the error


class C3dImportError(ImportRefused):
    """A C3D file that cannot become demonstrations (message for people)."""


@dataclass(frozen=True)
class C3dTrial:
    """What the file holds, in the tracker frame (Z up) and metres.

    ``points``: shape (n_frames, n_labels, 3); ``seen``: (n_frames, n_labels) bool;
    ``times``: (n_frames,) seconds; ``events``: (label, context, time) in time order.
    """

    labels: tuple[str, ...]
    times: np.ndarray
    points: np.ndarray
    seen: np.ndarray
    rate_hz: float
    units: str
    axes: str
    axes_source: str
    events: tuple[tuple[str, str, float], ...]


def _value(group: dict, name: str) -> list | None:
    entry = group.get(name)
    if entry is None:
        return None
    value = entry["value"]
    return list(value) if not isinstance(value, np.ndarray) else value.tolist()


def read_trial(path: str | Path, axes: str = "") -> C3dTrial:
    """Read the file's markers, units, axes, time base and events (C3dImportError if not)."""
    try:
        import ezc3d
    except ImportError as error:  # the trackers extra
        raise C3dImportError(
            "reading C3D needs ezc3d: pip install 'skillcell[trackers]'"
        ) from error
    if not Path(path).is_file():
        raise C3dImportError(f"{path}: no such file")
    try:
        c3d = ezc3d.c3d(str(path))
    except (RuntimeError, ValueError, OSError) as error:
        raise C3dImportError(f"{path} is not a readable C3D file: {error}") from error
    parameters = c3d["parameters"]
    point = parameters["POINT"]
    labels = tuple(str(label).strip() for label in (_value(point, "LABELS") or []))
    data = np.asarray(c3d["data"]["points"], dtype=float)  # (4, n_labels, n_frames)
    if not labels or data.ndim != 3 or data.shape[2] == 0:
        raise C3dImportError(f"{path}: no marker data (POINT:LABELS, points)")
    units = (_value(point, "UNITS") or [""])[0].strip().lower()
    if units not in UNITS_M:
        found = f"{units!r}" if units else "none"
        raise C3dImportError(
            f"{path}: POINT:UNITS is {found}; readable: {', '.join(UNITS_M)} (a wrong unit would "
            "scale every sample)"
        )
    rate = float((_value(point, "RATE") or [0.0])[0] or c3d["header"]["points"]["frame_rate"])
    if not rate > 0:
        raise C3dImportError(f"{path}: no frame rate (POINT:RATE)")
    if axes:
        axes_source = "given"
    else:
        x_screen, y_screen = _value(point, "X_SCREEN"), _value(point, "Y_SCREEN")
        if x_screen and y_screen:
            axes_source = f"POINT:X_SCREEN {x_screen[0]}, Y_SCREEN {y_screen[0]}"
            try:
                axes = axes_from_screen(str(x_screen[0]), str(y_screen[0]))
            except FrameError as error:
                raise C3dImportError(f"{path}: {error}") from error
        else:
            axes, axes_source = "x,y,z", "no POINT:X_SCREEN/Y_SCREEN: Z up assumed"
    try:
        convention = FrameConvention(axes, units)
    except FrameError as error:
        raise C3dImportError(f"{path}: {error}") from error
    xyz = data[:3].transpose(2, 1, 0)  # (n_frames, n_labels, 3)
    residuals = c3d["data"]["meta_points"]["residuals"]
    seen = np.isfinite(xyz).all(axis=2)
    if residuals is not None and np.size(residuals):
        seen &= ~(np.asarray(residuals)[0].T < 0)
    points = convention.positions(np.where(seen[..., None], xyz, 0.0).reshape(-1, 3))
    points = points.reshape(xyz.shape)
    points[~seen] = np.nan
    first = int(c3d["header"]["points"]["first_frame"])
    times = (first + np.arange(xyz.shape[0])) / rate
    return C3dTrial(
        labels, times, points, seen, rate, units, axes, axes_source, _events(parameters, path)
    )


def _events(parameters: dict, path: str | Path) -> tuple[tuple[str, str, float], ...]:
    group = parameters.get("EVENT")
    if not group:
        return ()
    labels = [str(v).strip() for v in (_value(group, "LABELS") or [])]
    contexts = [str(v).strip() for v in (_value(group, "CONTEXTS") or [])]
    times = np.asarray(_value(group, "TIMES") or [], dtype=float)
    if not labels:
        return ()
    if times.ndim != 2 or times.shape[0] != 2 or times.shape[1] < len(labels):
        raise C3dImportError(f"{path}: EVENT:TIMES is not a 2 x {len(labels)} table")
    contexts += [""] * (len(labels) - len(contexts))
    seconds = 60.0 * times[0] + times[1]
    found = [(labels[i], contexts[i], float(seconds[i])) for i in range(len(labels))]
    return tuple(sorted(found, key=lambda event: event[2]))


def marker_columns(trial: C3dTrial, markers: Sequence[str]) -> list[int]:
    """Columns of ``markers`` in the file (exact label, or the part after ``Subject:``)."""
    columns = []
    for marker in markers:
        exact = [i for i, label in enumerate(trial.labels) if label == marker]
        short = [i for i, label in enumerate(trial.labels) if label.split(":")[-1] == marker]
        found = exact or short
        if len(found) != 1:
            why = "no marker" if not found else "more than one marker"
            raise C3dImportError(
                f"{why} {marker!r} in the file; markers: {', '.join(trial.labels)}"
            )
        columns.append(found[0])
    if len(markers) == 2:
        raise C3dImportError(
            "two markers give no orientation: name one (its position) or three or more (a body)"
        )
    if len(set(columns)) != len(columns):
        raise C3dImportError(f"a marker is named twice: {', '.join(markers)}")
    return columns


def segments(
    trial: C3dTrial, ranges: Sequence[tuple[float, float]] = (), events: Sequence[str] = ()
) -> list[tuple[float, float, str]]:
    """The demonstrations' (start, end, description): the ranges, the events, or the file."""
    if ranges and events:
        raise C3dImportError("give time ranges or event labels, not both")
    if ranges:
        for start, end in ranges:
            if not start < end:
                raise C3dImportError(f"range {start:g}:{end:g}: the start must be before the end")
        return [(s, e, f"range {s:g}-{e:g} s") for s, e in ranges]
    if not events:
        return [(float(trial.times[0]), float(trial.times[-1]), "whole file")]
    wanted = [label.lower() for label in events]
    if len(wanted) > 2:
        raise C3dImportError("give one event label (each runs to the next) or START,STOP")
    found = [e for e in trial.events if e[0].lower() in wanted]
    if not found:
        listed = sorted({f"{label} ({context})" for label, context, _ in trial.events})
        raise C3dImportError(
            f"no event {' or '.join(events)} in the file; events: {', '.join(listed) or 'none'}"
        )
    out = []
    if len(wanted) == 1:
        # Up to the frame before the next event: that frame starts the next demonstration.
        ends = [e[2] - 1.0 / trial.rate_hz for e in found[1:]] + [float(trial.times[-1])]
        for (label, context, start), end in zip(found, ends, strict=True):
            out.append((start, end, f"{label} ({context}) at {start:.3f} s"))
        return out
    start_label = wanted[0]
    opened: tuple[str, str, float] | None = None
    for event in found:
        if event[0].lower() == start_label:
            if opened is not None:
                raise C3dImportError(f"two {events[0]} events without {events[1]} between: at "
                                     f"{opened[2]:.3f} s and {event[2]:.3f} s")  # fmt: skip
            opened = event
        elif opened is not None:
            out.append((opened[2], event[2], f"{events[0]}-{events[1]} at {opened[2]:.3f} s"))
            opened = None
    if opened is not None:
        raise C3dImportError(f"{events[0]} at {opened[2]:.3f} s has no {events[1]} after it")
    return out


def _missing_text(trial: C3dTrial, rows: np.ndarray, seen: np.ndarray, names: list[str]) -> str:
    parts = []
    for column, name in enumerate(names):
        lost = rows[~seen[:, column]]
        if lost.size == 0:
            continue
        breaks = np.flatnonzero(np.diff(lost) > 1)
        starts = np.r_[lost[0], lost[breaks + 1]]
        ends = np.r_[lost[breaks], lost[-1]]
        stretches = [
            f"{trial.times[a]:.3f}-{trial.times[b]:.3f} s ({b - a + 1} frames)"
            for a, b in zip(starts[:MAX_LISTED], ends[:MAX_LISTED], strict=True)
        ]
        more = f" and {len(starts) - MAX_LISTED} more" if len(starts) > MAX_LISTED else ""
        parts.append(f"{name} missing at " + ", ".join(stretches) + more)
    return "; ".join(parts)


def body_poses(
    trial: C3dTrial, columns: Sequence[int], rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions (n, 3) and, for three or more markers, orientations (n, 4, x y z w) of
    ``rows``; every marker must be seen in every row (checked by the caller)."""
    points = trial.points[rows][:, columns]  # (n, m, 3)
    if len(columns) == 1:
        return points[:, 0], None
    all_seen = np.flatnonzero(trial.seen[:, columns].all(axis=1))
    reference = trial.points[all_seen[0]][columns]  # the first frame with every marker
    center = reference.mean(axis=0)
    x = reference[0] - center
    z = np.cross(reference[0] - center, reference[1] - center)
    if np.linalg.norm(x) < 1e-6 or np.linalg.norm(z) < 1e-9:
        raise C3dImportError("the markers are (nearly) collinear: no orientation can be built")
    x, z = x / np.linalg.norm(x), z / np.linalg.norm(z)
    frame = np.column_stack([x, np.cross(z, x), z])  # tracker_R_body at the reference
    pattern = (reference - center) @ frame  # the markers in the body frame, (m, 3)
    centroids = points.mean(axis=1)
    centered = points - centroids[:, None, :]
    # Kabsch: the rotation taking the pattern onto each frame's markers.
    h = np.einsum("mi,nmj->nij", pattern, centered)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", vt, u)))
    correction = np.tile(np.eye(3), (len(rows), 1, 1))
    correction[:, 2, 2] = d
    rotations = np.einsum("nji,njk,nlk->nil", vt, correction, u)
    fitted = np.einsum("nij,mj->nmi", rotations, pattern) + centroids[:, None, :]
    rms = np.sqrt(np.mean(np.sum((fitted - points) ** 2, axis=2), axis=1))
    worst = int(np.argmax(rms))
    if rms[worst] > MAX_FIT_RMS_M:
        raise C3dImportError(
            f"the markers do not move as one rigid body: fit residual {rms[worst] * 1e3:.1f} mm "
            f"at {trial.times[rows[worst]]:.3f} s (at most {MAX_FIT_RMS_M * 1e3:g} mm; a marker "
            "swapped or mislabelled?)"
        )
    return centroids, Rotation.from_matrix(rotations).as_quat()


@dataclass(frozen=True)
class C3dSelection:
    """What to import: ``markers`` (one: a position; three or more: a rigid body), split by
    ``ranges`` (seconds) or ``events`` (labels), in ``axes`` ("" = the file's)."""

    markers: tuple[str, ...]
    ranges: tuple[tuple[float, float], ...] = ()
    events: tuple[str, ...] = ()
    axes: str = ""


def read_channels(path: str | Path, selection: C3dSelection) -> tuple[C3dTrial, list[PoseChannel]]:
    """The trial, and one channel of serialized TrackerSamples per demonstration
    (C3dImportError if not)."""
    if not selection.markers:
        raise C3dImportError("name the marker(s): --marker NAME (repeatable, or A,B,C)")
    trial = read_trial(path, selection.axes)
    columns = marker_columns(trial, selection.markers)
    channels = []
    for number, (start, end, description) in enumerate(
        segments(trial, selection.ranges, selection.events), start=1
    ):
        # Event times are single precision in the file: select by frame, half a frame wide.
        half = 0.5 / trial.rate_hz
        rows = np.flatnonzero((trial.times > start - half) & (trial.times < end + half))
        topic = f"demo {number} ({description})"
        if rows.size < 2:
            raise C3dImportError(
                f"{topic}: {rows.size} frame(s) in {start:.3f}-{end:.3f} s; the file has "
                f"{trial.times[0]:.3f}-{trial.times[-1]:.3f} s"
            )
        seen = trial.seen[rows][:, columns]
        if not seen.all():
            names = [trial.labels[c] for c in columns]
            raise C3dImportError(f"{topic}: {_missing_text(trial, rows, seen, names)}")
        positions, orientations = body_poses(trial, columns, rows)
        payloads = []
        for i, row in enumerate(rows):
            sample = pb.TrackerSample(time=float(trial.times[row]), sequence=int(row))
            sample.position.x, sample.position.y, sample.position.z = positions[i]
            if orientations is not None:
                o = sample.orientation
                o.x, o.y, o.z, o.w = orientations[i]
            payloads.append(sample.SerializeToString())
        channels.append(PoseChannel(topic, "c3d", payloads))
    return trial, channels


def import_file(
    store: Store,
    path: str | Path,
    limits: RecorderSection,
    selection: C3dSelection,
    *,
    skill: str,
    tool: str = "",
    note: str = "",
) -> list[ImportedDemo]:
    """Import the file's demonstrations; all or nothing (every one is checked first)."""
    trial, channels = read_channels(path, selection)
    name = Path(path).name
    # The default note says where the demo came from and how its frame was read.
    source = f"{name} ({trial.units}, axes {trial.axes} from {trial.axes_source})"
    try:
        return import_channels(
            store, channels, limits, source=source, skill=skill, tool=tool, note=note
        )
    except ImportRefused as error:
        raise C3dImportError(f"{name}: {error}") from error
