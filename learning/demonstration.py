"""A recorded demonstration: time-stamped tool poses in tracker coordinates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class InvalidDemonstrationError(ValueError):
    """A demonstration's arrays are malformed (shape, non-finite values, time order)."""


@dataclass(frozen=True, eq=False)
class Demonstration:
    """Tool poses sampled by a tracker during one demonstration.

    Parameters
    ----------
    times : array, shape (n_steps,)
        Sample times in seconds, strictly increasing.
    positions : array, shape (n_steps, 3)
        Tool positions in metres, tracker frame.
    orientations : array, shape (n_steps, 4), optional
        Tool orientations as unit quaternions (x, y, z, w), tracker frame.
    name : str
        A label for messages (file name, database id).
    process_on : array, shape (n_steps,), optional
        The tool's process state per sample, 1 (on) or 0 (off); None: not recorded.
    process_level : array, shape (n_steps,), optional
        The process's analog level per sample, 0..1 (flow, pressure); needs ``process_on``.
    """

    times: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None = None
    name: str = ""
    process_on: np.ndarray | None = None
    process_level: np.ndarray | None = None

    def __post_init__(self) -> None:
        label = f"demonstration {self.name!r}" if self.name else "demonstration"
        times = np.asarray(self.times, dtype=float)
        positions = np.asarray(self.positions, dtype=float)
        if times.ndim != 1:
            raise InvalidDemonstrationError(f"{label}: times must be 1-D, got shape {times.shape}")
        n_steps = times.shape[0]
        if n_steps < 2:
            raise InvalidDemonstrationError(f"{label}: needs at least 2 samples, got {n_steps}")
        if positions.shape != (n_steps, 3):
            raise InvalidDemonstrationError(
                f"{label}: positions must have shape ({n_steps}, 3), got {positions.shape}"
            )
        _require_finite(label, "times", times)
        _require_finite(label, "positions", positions)
        steps = np.diff(times)
        if np.any(steps <= 0):
            first = int(np.argmax(steps <= 0)) + 1
            raise InvalidDemonstrationError(
                f"{label}: times must be strictly increasing; sample {first} at "
                f"t={times[first]:.6f} s follows t={times[first - 1]:.6f} s"
            )
        orientations = None
        if self.orientations is not None:
            orientations = np.asarray(self.orientations, dtype=float)
            if orientations.shape != (n_steps, 4):
                raise InvalidDemonstrationError(
                    f"{label}: orientations must have shape ({n_steps}, 4), "
                    f"got {orientations.shape}"
                )
            _require_finite(label, "orientations", orientations)
            norms = np.linalg.norm(orientations, axis=1)
            if np.any(norms < 1e-6):
                bad = int(np.argmax(norms < 1e-6))
                raise InvalidDemonstrationError(f"{label}: orientation {bad} is a zero quaternion")
            orientations = orientations / norms[:, None]
        process_on, process_level = _checked_process(
            label, n_steps, self.process_on, self.process_level
        )
        object.__setattr__(self, "process_on", process_on)
        object.__setattr__(self, "process_level", process_level)
        # Frozen dataclass: store the validated, converted arrays.
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "orientations", orientations)

    @property
    def n_steps(self) -> int:
        """Number of samples."""
        return int(self.times.shape[0])

    @property
    def duration(self) -> float:
        """Time from the first to the last sample, in seconds."""
        return float(self.times[-1] - self.times[0])

    @property
    def has_process(self) -> bool:
        """Whether the process signal was recorded."""
        return self.process_on is not None

    @property
    def sample_rate(self) -> float:
        """Median sampling rate in Hz."""
        return float(1.0 / np.median(np.diff(self.times)))


def _require_finite(label: str, what: str, values: np.ndarray) -> None:
    finite = np.isfinite(values)
    if not finite.all():
        row = int(np.argmax(~finite.reshape(finite.shape[0], -1).all(axis=1)))
        raise InvalidDemonstrationError(f"{label}: {what} has a non-finite value at sample {row}")


def _checked_process(
    label: str, n_steps: int, on: np.ndarray | None, level: np.ndarray | None
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The process signal as float arrays (on: 0/1, level: 0..1), or a clear error."""
    if on is None:
        if level is not None:
            raise InvalidDemonstrationError(f"{label}: process_level needs process_on")
        return None, None
    on = np.asarray(on, dtype=float)
    if on.shape != (n_steps,):
        raise InvalidDemonstrationError(
            f"{label}: process_on must have shape ({n_steps},), got {on.shape}"
        )
    bad = ~np.isin(on, (0.0, 1.0))
    if bad.any():
        row = int(np.argmax(bad))
        raise InvalidDemonstrationError(
            f"{label}: process_on must be 0 or 1, got {on[row]!r} at sample {row}"
        )
    if level is None:
        return on, None
    level = np.asarray(level, dtype=float)
    if level.shape != (n_steps,):
        raise InvalidDemonstrationError(
            f"{label}: process_level must have shape ({n_steps},), got {level.shape}"
        )
    _require_finite(label, "process_level", level)
    outside = (level < 0.0) | (level > 1.0)
    if outside.any():
        row = int(np.argmax(outside))
        raise InvalidDemonstrationError(
            f"{label}: process_level must be within 0..1, got {level[row]!r} at sample {row}"
        )
    return on, level
