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
    """

    times: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None = None
    name: str = ""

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
    def sample_rate(self) -> float:
        """Median sampling rate in Hz."""
        return float(1.0 / np.median(np.diff(self.times)))


def _require_finite(label: str, what: str, values: np.ndarray) -> None:
    finite = np.isfinite(values)
    if not finite.all():
        row = int(np.argmax(~finite.reshape(finite.shape[0], -1).all(axis=1)))
        raise InvalidDemonstrationError(f"{label}: {what} has a non-finite value at sample {row}")
