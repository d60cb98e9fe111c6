"""What a robot driver's tool saw of the process signal, and where on the path it acted.

The stand-in for the tool's I/O (a spray gun's valve): :class:`ProcessLog` records every
``ProcessCommand`` from ``<prefix>/robot/io`` with its arrival time and every setpoint's
arrival time and joints. Its :meth:`~ProcessLog.switches` then says, per command, where the TCP
was along the executed path (mm from the skill's first setpoint, by forward kinematics of the
setpoints) when the tool acted on it: on arrival plus the tool's own response time
(``response_s``, the gun's opening time that the executor's lead time is meant to cover); the
path position of the setpoint the command belongs to; and the lead measured, from the
command's arrival to that setpoint's.

The driver reads its channels once per cycle, so an arrival is known only to lie between the
previous poll and this one: a late driver cycle batches what arrived meanwhile. Each lead is
therefore reported with its bounds (``lead_bounds_s``), the window that the two arrivals'
polls leave it; a lead is exact to the bounds' width, not to the cycle period.

A lead at the driver also moves with the setpoint stream itself: a control cycle that ran late
(the machine's, see docs/execution.md) delays its setpoint, and the lead to it grows by as
much. So two more figures keep the executor's timing and the I/O channel apart: the lead on
the executor's clock (``lead_executor_s``: the stamped time of the command's setpoint minus the
command's), and how the command travelled beside the setpoint published in the same cycle
(``with_setpoint_bounds_s``: the window of its arrival minus that setpoint's; 0 in it when the
I/O channel adds nothing to the setpoints' own delivery).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from skillcell.proto import skillcell_pb2 as pb

MAX_SETPOINTS = 1 << 18  # ~8.7 min of motion at 500 Hz, 128 bytes each (6 joints): 34 MB
MAX_COMMANDS = 1 << 14


class ProcessLog:
    """Arrivals of setpoints and process commands, in the driver's cycle: each setpoint is
    written into preallocated arrays (grown by doubling), so no Python object per setpoint
    piles up for the garbage collector to walk while the driver runs.

    Bounded (issue 25: a driver runs for days): past ``max_setpoints`` setpoints or
    ``max_commands`` commands the newer ones are not logged, only counted (``n_dropped``); the
    report then covers the run's start. It was 128 bytes a setpoint for the driver's life
    (sim-robot's RSS +31 MB over 20 minutes of soak).
    """

    def __init__(
        self,
        n_joints: int,
        capacity: int = 1 << 15,
        max_setpoints: int = MAX_SETPOINTS,
        max_commands: int = MAX_COMMANDS,
    ) -> None:
        self.max_setpoints = max_setpoints
        self.max_commands = max_commands
        self.n_dropped = 0
        capacity = min(capacity, max_setpoints)
        self._sequences = np.zeros(capacity, dtype=np.int64)
        self._times = np.zeros(capacity)
        self._since = np.zeros(capacity)
        self._sent = np.zeros(capacity)
        self._q = np.zeros((capacity, n_joints))
        self._measured = np.full((capacity, n_joints), np.nan)
        self.n = 0
        self.commands: list[tuple] = []

    def take_setpoint(
        self,
        sequence: int,
        now: float,
        q: np.ndarray,
        since: float | None = None,
        sent: float = float("nan"),
        measured: np.ndarray | None = None,
    ) -> None:
        """A setpoint polled at ``now`` that arrived after ``since`` (the previous poll; None:
        at ``now`` exactly), stamped ``sent`` by the executor (its clock); ``measured``: the
        robot's joints read in the same cycle (a driver with dynamics lags its setpoints)."""
        if self.n == self._times.shape[0]:
            if self.n >= self.max_setpoints:
                self.n_dropped += 1
                return
            # Rows < n are all written; the measured joints of a driver that gives none stay NaN.
            grow = min(self.n, self.max_setpoints - self.n)
            self._sequences, self._times, self._since, self._sent, self._q = (
                np.concatenate([a, np.zeros_like(a[:grow])])
                for a in (self._sequences, self._times, self._since, self._sent, self._q)
            )
            self._measured = np.concatenate(
                [self._measured, np.full_like(self._measured[:grow], np.nan)]
            )
        n = self.n
        self._sequences[n] = sequence
        self._times[n] = now
        self._since[n] = now if since is None else since
        self._sent[n] = sent
        self._q[n] = q
        if measured is not None:
            self._measured[n] = measured
        self.n = n + 1

    def take_command(
        self, command: pb.ProcessCommand, now: float, since: float | None = None
    ) -> None:
        """A command polled at ``now`` that arrived after ``since`` (as for setpoints)."""
        if len(self.commands) >= self.max_commands:
            self.n_dropped += 1
            return
        last = int(self._sequences[self.n - 1]) if self.n else -1
        self.commands.append(
            (
                now,
                now if since is None else since,
                last,
                command.on,
                command.level,
                command.sequence,
                command.skill_start_sequence,
                command.lead_time,
                command.reason,
                command.time,
            )
        )

    def switches(
        self,
        tcp_positions: Callable[[np.ndarray], np.ndarray] | None,
        response_s: float = 0.0,
        origin: float = 0.0,
    ) -> list[dict[str, Any]]:
        """One entry per command received (after the run; not real-time).

        Parameters
        ----------
        tcp_positions : callable, optional
            Joints (n, n_joints) to TCP positions (n, 3), metres; None: no path positions.
        response_s : float
            The tool's response time: it acts this long after a command arrives.
        origin : float
            Clock value reported as 0 in ``received_s``.
        """
        if not self.commands:
            return []
        seqs = self._sequences[: self.n]
        times = self._times[: self.n]
        arc = measured_arc = None
        if tcp_positions is not None and seqs.size:
            arc = _arc_length(tcp_positions(self._q[: self.n]))
            measured = self._measured[: self.n]
            if np.isfinite(measured).all():
                measured_arc = _arc_length(tcp_positions(measured))
        out = []
        sent = self._sent[: self.n]
        for now, since, last, on, level, sequence, start, lead, reason, stamped in self.commands:
            entry: dict[str, Any] = {
                "on": bool(on),
                "level": round(float(level), 4),
                "sequence": int(sequence),
                "received_s": round(now - origin, 6),
                "last_setpoint_before": int(last),
                "lead_time_s": float(lead),
                "reason": reason,
                "lead_measured_s": None,
                "lead_bounds_s": None,
                "lead_executor_s": None,
                "with_setpoint_bounds_s": None,
                "path_mm": None,
                "planned_path_mm": None,
                "measured_path_mm": None,
            }
            at = np.flatnonzero(seqs == sequence)
            if at.size:
                entry["lead_measured_s"] = round(float(times[at[0]] - now), 6)
                entry["lead_bounds_s"] = [
                    round(float(self._since[at[0]] - now), 6),
                    round(float(times[at[0]] - since), 6),
                ]
                if np.isfinite(sent[at[0]]):
                    entry["lead_executor_s"] = round(float(sent[at[0]] - stamped), 9)
            beside = np.flatnonzero(sent == stamped)  # the setpoint of the command's own cycle
            if beside.size:
                entry["with_setpoint_bounds_s"] = [
                    round(float(since - times[beside[0]]), 6),
                    round(float(now - self._since[beside[0]]), 6),
                ]
            if arc is not None:
                first = np.flatnonzero(seqs >= start)
                base = arc[first[0]] if first.size else 0.0
                acted = now + response_s
                # Where the TCP was when the tool acted: the setpoints' arrivals, interpolated.
                entry["path_mm"] = round(float(np.interp(acted, times, arc) - base) * 1e3, 3)
                if at.size:
                    entry["planned_path_mm"] = round(float(arc[at[0]] - base) * 1e3, 3)
                if measured_arc is not None:
                    # Where the measured robot's TCP was then (the planned path's arc length
                    # and the measured one's differ by the tracking error only).
                    base = measured_arc[first[0]] if first.size else 0.0
                    entry["measured_path_mm"] = round(
                        float(np.interp(acted, times, measured_arc) - base) * 1e3, 3
                    )
            out.append(entry)
        return out

    def tcp_deviation_mm(
        self, tcp_positions: Callable[[np.ndarray], np.ndarray] | None
    ) -> dict[str, float] | None:
        """How far the measured TCP was from the path of the setpoints' TCP (after the run).

        The distance (mm) of each measured TCP position, read in the cycle its setpoint
        arrived, from the polyline of the setpoints' TCP positions: p50, p99 and max over the
        run. A lag along the path does not count, only a departure from it. None without
        measurements or a TCP.
        """
        measured = self._measured[: self.n]
        if tcp_positions is None or self.n < 2 or not np.isfinite(measured).all():
            return None
        distance = distance_to_polyline(tcp_positions(measured), tcp_positions(self._q[: self.n]))
        mm = distance * 1e3
        return {
            "p50": round(float(np.percentile(mm, 50)), 4),
            "p99": round(float(np.percentile(mm, 99)), 4),
            "max": round(float(mm.max()), 4),
        }


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point, shape (n, 3), to the polyline through ``line``, shape (m, 3)
    (the segments beside each point's nearest vertex); shape (n,)."""
    from scipy.spatial import cKDTree

    _, index = cKDTree(line).query(points)
    best = np.full(len(points), np.inf)
    for offset in (-1, 0):
        i = np.clip(index + offset, 0, max(len(line) - 2, 0))
        a, b = line[i], line[np.minimum(i + 1, len(line) - 1)]
        ab = b - a
        u = np.sum((points - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-30)
        u = np.clip(u, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + u[:, None] * ab), axis=1))
    return best


def _arc_length(tcp: np.ndarray) -> np.ndarray:
    """Cumulative path length (m) along TCP positions, shape (n, 3) → (n,)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tcp, axis=0), axis=1))])


def switching_errors(
    intended: list[tuple[bool, float]], executed: list[dict[str, Any]], at: str = "path_mm"
) -> list[float | None]:
    """Per intended switch (on, mm along the path), the executed one's error along the path
    (mm, executed minus intended), None where none was executed.

    The executed switches are the commands that changed the state along the path (no off
    ``reason``), from :meth:`ProcessLog.switches`; each intended switch takes the nearest
    executed one of the same direction. ``at``: which position of the entries counts,
    ``path_mm`` (the setpoints') or ``measured_path_mm`` (the measured robot's).
    """
    changes = []
    state = False
    for entry in executed:
        if entry["on"] != state and not entry["reason"] and entry[at] is not None:
            changes.append((entry["on"], float(entry[at])))
        state = entry["on"]
    errors: list[float | None] = []
    for on, path_mm in intended:
        same = [mm - path_mm for direction, mm in changes if direction == on]
        errors.append(min(same, key=abs) if same else None)
    return errors
