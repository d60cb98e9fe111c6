"""Frame rate, lost frames and arrival jitter of a tracker stream, from the frames' arrivals.

motioncapture 1.1's Python binding gives a frame's rigid bodies and nothing else (no frame
number, no time stamp, no latency: checked on its ``dir()``), so what the bridge can say about
the stream it measures from the arrival times:

- ``rate_hz``: frames over the last window;
- ``lost_frames``: an interval of ``k`` periods (k ≥ 1.5, rounded) counts ``k - 1`` frames lost,
  the period being the configured ``rate_hz`` or the median of the first intervals (the library
  keeps only the newest datagram when several wait, so a bridge that falls behind shows here);
- ``lost_<tool>``: frames in which the body was absent (occluded, too few markers) or invalid;
- ``jitter_ms``: the standard deviation of the intervals over the window.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

WINDOW = 200  # intervals kept for the rate, the jitter and the measured period
PERIOD_FROM = 20  # intervals measured before the period is taken from the stream


@dataclass
class FrameStats:
    """Counts of one stream. ``frame(arrival, missing)`` per frame; ``details()`` for status."""

    tools: tuple[str, ...]
    rate_hz: float = 0.0  # configured; 0: measured
    frames: int = 0
    lost_frames: int = 0
    lost_by_tool: dict[str, int] = field(default_factory=dict)
    _intervals: deque = field(default_factory=lambda: deque(maxlen=WINDOW))
    _last: float = math.nan
    _period: float = 0.0

    def __post_init__(self) -> None:
        self.lost_by_tool = {tool: 0 for tool in self.tools}
        if self.rate_hz > 0:
            self._period = 1.0 / self.rate_hz

    def frame(self, arrival: float, missing: tuple[str, ...] = ()) -> None:
        """A frame arrived at ``arrival`` (monotonic seconds) without the ``missing`` tools."""
        if self.frames:
            interval = arrival - self._last
            self._intervals.append(interval)
            if not self._period and len(self._intervals) >= PERIOD_FROM:
                self._period = float(np.median(self._intervals))
            if self._period and interval >= 1.5 * self._period:
                self.lost_frames += round(interval / self._period) - 1
        self.frames += 1
        self._last = arrival
        for tool in missing:
            self.lost_by_tool[tool] += 1

    @property
    def measured_rate_hz(self) -> float:
        if not self._intervals:
            return 0.0
        mean = float(np.mean(self._intervals))
        return 1.0 / mean if mean > 0 else 0.0

    @property
    def jitter_s(self) -> float:
        return float(np.std(self._intervals)) if len(self._intervals) > 1 else 0.0

    def details(self, now: float) -> dict[str, str]:
        """Status details (strings, as ``ComponentStatus.details``) at monotonic ``now``."""
        out = {
            "frames": str(self.frames),
            "rate_hz": f"{self.measured_rate_hz:.1f}",
            "period_ms": f"{self._period * 1e3:.2f}" if self._period else "-",
            "lost_frames": str(self.lost_frames),
            "jitter_ms": f"{self.jitter_s * 1e3:.2f}",
            "last_frame_age_s": f"{now - self._last:.3f}" if self.frames else "-",
        }
        for tool, lost in self.lost_by_tool.items():
            out[f"lost_{tool}"] = str(lost)
        return out
