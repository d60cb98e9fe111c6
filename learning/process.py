"""The tool's process signal (spray gun trigger, peening valve) generalized with the trajectory.

Each demonstration carries its process state per sample (on/off, and an analog level 0..1).
:func:`skillcell.learning.generalization.generalize` averages every demo onto one time line by DTW
barycenter averaging; the same alignment carries each demo's process state along, so that every
demo's on-state is known at every sample of the average (the mean of its samples matched there:
a fraction where a switch falls inside a matched stretch). :class:`ProcessSignalGeneralizer`
takes those matched states:

1. Each demo's switching points are the crossings of 0.5 by its matched on-state, linearly
   interpolated on the average time line (and an "on" at the first sample when it starts on).
2. The consensus on-state is the majority over the demos that carry a signal (fraction > 0.5);
   on or off spells shorter than ``min_spell_s`` are merged into their neighbours (a demo's
   stutter on the trigger does not become a switch). Its crossings are the consensus switches.
3. Each consensus switch is matched with the nearest switch of the same direction of each demo
   (within half the time to the neighbouring consensus switches); the consensus time is the
   median of those, and the spread is their standard deviation in millimetres along the
   generalized path. A demo that lacks the switch (it blurred two strokes into one) does not
   count towards it.
4. The level profile is, where the consensus is on, the mean level of the demos on there
   (weighted by their on-state), and 0 where it is off.

The median is what a majority threshold gives when every demo has the switch (the fraction
crosses 0.5 at the median demo's time); matching per demo gives the spread and keeps one demo's
missing switch from moving the others'.
"""

from __future__ import annotations

import numpy as np

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.skill import ProcessProfile


class ProcessSignalGeneralizer:
    """Consensus switching points and level profile of demos aligned onto one time line.

    Parameters
    ----------
    min_spell_s : float
        On or off spells of the consensus shorter than this (s) are merged into their
        neighbours.

    Attributes
    ----------
    switch_times_ : array, shape (n_switches,)
        Consensus switching times on the common time line (s).
    switch_on_ : array of bool, shape (n_switches,)
        True where the process switches on.
    switch_path_ : array, shape (n_switches,)
        Their positions along the path (m from its start).
    spread_ : array, shape (n_switches,)
        Standard deviation of the demos' matched switches along the path (m).
    n_demos_ : array of int, shape (n_switches,)
        Demonstrations that have each switch.
    demo_switch_times_ : list of array, shape (n_switches,)
        Per demo carrying a signal, its matched switch time per consensus switch (NaN: none).
    times_ : array, shape (m,)
        The common time line the level profile is on.
    level_ : array, shape (m,)
        The consensus level at each of ``times_``.
    n_signal_demos_ : int
        Demonstrations that carried a process signal.
    """

    def __init__(self, min_spell_s: float = 0.05) -> None:
        self.min_spell_s = min_spell_s

    def fit(
        self,
        on: np.ndarray,
        times: np.ndarray,
        path: np.ndarray,
        level: np.ndarray | None = None,
    ) -> ProcessSignalGeneralizer:
        """Choose the consensus.

        Parameters
        ----------
        on : array, shape (n_demos, m)
            Each demo's on-state (0..1) matched to each sample of the common time line; rows
            of NaN for demos without a process signal.
        times : array, shape (m,)
            The common time line (s), strictly increasing.
        path : array, shape (m,)
            Distance along the generalized path at each of ``times`` (m), non-decreasing.
        level : array, shape (n_demos, m), optional
            Each demo's matched level (0..1); NaN rows for demos without one. Absent: the
            level is 1 where the process is on.

        Returns
        -------
        self
        """
        on, times, path, level = self._check(on, times, path, level)
        carries = ~np.isnan(on).any(axis=1)
        if not carries.any():
            raise ValueError("no demonstration carries a process signal")
        on = on[carries]
        self.n_signal_demos_ = int(carries.sum())
        consensus = self._merge_short_spells(on.mean(axis=0) > 0.5, times)
        index, rising = _edges(consensus.astype(float))
        candidates = np.array([_crossing(on.mean(axis=0), times, i) for i in index])
        if consensus[0]:  # on from the start: a switch on at the first sample
            index = np.concatenate([[-1], index])
            rising = np.concatenate([[True], rising])
            candidates = np.concatenate([[times[0]], candidates])
        demo_switches = [_switches(row, times) for row in on]
        matched = np.full((on.shape[0], len(index)), np.nan)
        for k, (t_k, up) in enumerate(zip(candidates, rising, strict=True)):
            lo = -np.inf if k == 0 else 0.5 * (candidates[k - 1] + t_k)
            hi = np.inf if k == len(index) - 1 else 0.5 * (candidates[k + 1] + t_k)
            for d, (t_demo, up_demo) in enumerate(demo_switches):
                near = (up_demo == up) & (t_demo > lo) & (t_demo < hi)
                if near.any():
                    matched[d, k] = t_demo[near][np.argmin(np.abs(t_demo[near] - t_k))]
        n_demos = np.sum(~np.isnan(matched), axis=0)
        self.switch_times_ = np.array(
            [
                np.nanmedian(matched[:, k]) if n_demos[k] else candidates[k]
                for k in range(len(index))
            ]
        )
        self.switch_on_ = np.asarray(rising, dtype=bool)
        self.switch_path_ = np.interp(self.switch_times_, times, path)
        matched_path = np.where(np.isnan(matched), np.nan, np.interp(matched, times, path))
        self.spread_ = np.array(
            [np.nanstd(matched_path[:, k]) if n_demos[k] > 1 else 0.0 for k in range(len(index))]
        )
        self.n_demos_ = n_demos.astype(int)
        self.demo_switch_times_ = list(matched)
        self.times_ = times
        self.level_ = self._level_profile(on, level, carries, times)
        return self

    def profile(self, out_times: np.ndarray) -> ProcessProfile:
        """The fitted consensus for a trajectory sampled at ``out_times``.

        Parameters
        ----------
        out_times : array, shape (n_steps,)

        Returns
        -------
        ProcessProfile
        """
        return ProcessProfile(
            switch_times=self.switch_times_.copy(),
            switch_on=self.switch_on_.copy(),
            level=np.interp(np.asarray(out_times, dtype=float), self.times_, self.level_),
            switch_path=self.switch_path_.copy(),
            spread=self.spread_.copy(),
            n_demos=self.n_demos_.copy(),
            n_signal_demos=self.n_signal_demos_,
        )

    # --- internals ----------------------------------------------------------------------------

    @staticmethod
    def _check(
        on: np.ndarray, times: np.ndarray, path: np.ndarray, level: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        on = np.asarray(on, dtype=float)
        times = np.asarray(times, dtype=float)
        path = np.asarray(path, dtype=float)
        if on.ndim != 2 or times.shape != (on.shape[1],) or path.shape != times.shape:
            raise ValueError(
                f"need on (n_demos, m), times (m,) and path (m,), got {on.shape}, "
                f"{times.shape} and {path.shape}"
            )
        if times.shape[0] < 2 or np.any(np.diff(times) <= 0):
            raise ValueError("times must have at least 2 samples and increase strictly")
        if level is not None:
            level = np.asarray(level, dtype=float)
            if level.shape != on.shape:
                raise ValueError(f"level must have the shape of on {on.shape}, got {level.shape}")
        return on, times, path, level

    def _merge_short_spells(self, state: np.ndarray, times: np.ndarray) -> np.ndarray:
        """``state`` with spells shorter than ``min_spell_s`` flipped, shortest first."""
        state = state.copy()
        while True:
            bounds = np.concatenate([[0], np.flatnonzero(np.diff(state)) + 1, [state.size]])
            if bounds.size <= 2:
                return state
            starts, ends = bounds[:-1], bounds[1:]
            # Spells at the ends may be short (the motion starts or ends there): kept.
            inner = np.arange(1, starts.size - 1)
            if not inner.size:
                return state
            lengths = times[ends[inner] - 1] - times[starts[inner]]
            shortest = int(np.argmin(lengths))
            if lengths[shortest] >= self.min_spell_s:
                return state
            k = inner[shortest]
            state[starts[k] : ends[k]] = ~state[starts[k]]

    @staticmethod
    def _level_profile(
        on: np.ndarray, level: np.ndarray | None, carries: np.ndarray, times: np.ndarray
    ) -> np.ndarray:
        del times
        majority = on.mean(axis=0) > 0.5
        if level is None:
            return majority.astype(float)
        level = level[carries]
        has = ~np.isnan(level).any(axis=1)
        if not has.any():
            return majority.astype(float)
        weights = on[has]
        total = weights.sum(axis=0)
        mean = np.divide(
            (weights * level[has]).sum(axis=0), total, out=np.ones_like(total), where=total > 0
        )
        return np.where(majority, np.clip(mean, 0.0, 1.0), 0.0)


def _edges(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices i where ``state`` changes between samples i and i + 1, and whether it rises."""
    change = np.flatnonzero(np.diff(state) != 0)
    return change, state[change + 1] > state[change]


def _crossing(values: np.ndarray, times: np.ndarray, i: int) -> float:
    """Where ``values`` crosses 0.5 between samples i and i + 1 (linear)."""
    a, b = values[i], values[i + 1]
    fraction = 0.5 if a == b else float(np.clip((0.5 - a) / (b - a), 0.0, 1.0))
    return float(times[i] + fraction * (times[i + 1] - times[i]))


def _switches(row: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One demo's switches: crossing times of 0.5 and whether each rises."""
    above = (row > 0.5).astype(float)
    index, rising = _edges(above)
    crossings = np.array([_crossing(row, times, i) for i in index])
    if above[0]:  # on from its first sample
        return np.concatenate([[times[0]], crossings]), np.concatenate([[True], rising])
    return crossings, rising


def demonstration_profile(demo: Demonstration) -> ProcessProfile:
    """One demonstration's own process signal as a profile (a synthetic task's intended one, a
    single demo replayed): each switch at its demo's first sample in the new state.

    Parameters
    ----------
    demo : Demonstration
        With ``process_on`` (and optionally ``process_level``).

    Returns
    -------
    ProcessProfile
        Times from the demo's first sample; spread 0, one demo per switch.
    """
    if demo.process_on is None:
        raise ValueError(f"{demo.name or 'the demonstration'} has no process signal")
    on = demo.process_on > 0.5
    change = np.flatnonzero(np.diff(on.astype(int))) + 1
    times = demo.times - demo.times[0]
    steps = np.linalg.norm(np.diff(demo.positions, axis=0), axis=1)
    path = np.concatenate([[0.0], np.cumsum(steps)])
    level = on.astype(float) if demo.process_level is None else demo.process_level
    return ProcessProfile(
        switch_times=times[change],
        switch_on=on[change],
        level=np.where(on, level, 0.0),
        switch_path=path[change],
        spread=np.zeros(change.size),
        n_demos=np.ones(change.size, dtype=int),
        n_signal_demos=1,
    )
