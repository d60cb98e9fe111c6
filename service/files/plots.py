"""Figures like the paper's Fig. 2/3: demos thin, key points as dots, the generalized path red.

With a learned process signal the generalized path is drawn thick where the process is on, its
switching points marked, and a third panel shows the level along the path with each switch's
spread across the demonstrations.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on a robot cell's server

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.skill import Skill


def plot_skill(
    demos: Sequence[Demonstration],
    skill: Skill,
    path: Path,
    *,
    title: str = "",
    intended: Demonstration | None = None,
) -> Path:
    """Save a 3-D figure of the demos, their CRF key points and the generalized trajectory.

    Parameters
    ----------
    demos : sequence of Demonstration
        The demonstrations given to learning (those it excluded are drawn grey).
    skill : Skill
    path : Path
        Output image (format from the suffix, e.g. ``.png``, ``.svg``).
    title : str
    intended : Demonstration, optional
        The noise-free path (synthetic data), drawn dashed.

    Returns
    -------
    Path
    """
    process = skill.trajectory.process
    columns = 2 if process is None else 3
    figure = plt.figure(figsize=(6 * columns, 5.5))
    sample = figure.add_subplot(1, columns, 1, projection="3d")
    overview = figure.add_subplot(1, columns, 2, projection="3d")
    report = skill.report
    used = [demos[i] for i in report.learned_from]  # the per-demo fields follow these
    first = used[report.reference_demo]
    keypoint_times = np.asarray(report.keypoint_times[report.reference_demo])
    sample.plot(*first.positions.T, color="tab:blue", linewidth=0.8)
    kp = _positions_at(first, keypoint_times)
    sample.scatter(*kp.T, color="black", s=12, depthshade=False, label="key points")
    sample.set_title(f"reference demo {first.name or report.reference_demo} and its key points")
    for excluded in report.excluded_demos:
        overview.plot(*demos[excluded.index].positions.T, color="grey", linewidth=0.4, alpha=0.5)
    for demo, times in zip(used, report.keypoint_times, strict=True):
        overview.plot(*demo.positions.T, color="tab:blue", linewidth=0.4, alpha=0.6)
        overview.scatter(
            *_positions_at(demo, np.asarray(times)).T, color="black", s=3, depthshade=False
        )
    if intended is not None:
        overview.plot(*intended.positions.T, color="tab:green", linewidth=1.0, linestyle="--")
    if process is None:
        overview.plot(*skill.trajectory.positions.T, color="red", linewidth=2.5)
        overview.set_title("demonstrations (blue) and the generalized trajectory (red)")
    else:
        _plot_process(figure.add_subplot(1, columns, 3), overview, skill)
    everything = np.concatenate([d.positions for d in demos])
    for axes in (sample, overview):
        _true_scale(axes, everything)
        axes.set_xlabel("x [m]")
        axes.set_ylabel("y [m]")
        axes.set_zlabel("z [m]")
    sample.legend(loc="upper left")
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def _plot_process(panel: plt.Axes, overview: plt.Axes, skill: Skill) -> None:
    """The generalized path thick where on, thin where off, switches marked; the level along
    the path with the switches' spread across the demonstrations."""
    trajectory = skill.trajectory
    process = trajectory.process
    assert process is not None
    positions = trajectory.positions
    on = process.on_at(trajectory.times)
    overview.plot(*positions.T, color="red", linewidth=0.6)
    spells = np.split(np.arange(on.size), np.flatnonzero(np.diff(on.astype(int))) + 1)
    for spell in spells:
        if on[spell[0]]:
            overview.plot(*positions[spell].T, color="red", linewidth=2.5)
    at = np.column_stack(
        [np.interp(process.switch_times, trajectory.times, positions[:, c]) for c in range(3)]
    )
    for mask, marker in ((process.switch_on, "^"), (~process.switch_on, "v")):
        overview.scatter(*at[mask].T, marker=marker, color="black", s=18, depthshade=False)
    overview.set_title("generalized trajectory: thick where the process is on")
    path_mm = trajectory.path_length() * 1e3
    panel.plot(path_mm, process.level, color="red", linewidth=1.2, label="level")
    panel.errorbar(
        process.switch_path * 1e3,
        np.where(process.switch_on, 1.05, -0.05),
        xerr=process.spread * 1e3,
        fmt="o",
        color="black",
        markersize=3,
        capsize=2,
        label="switch ± spread across demos",
    )
    panel.set_xlabel("along the path [mm]")
    panel.set_ylabel("process level")
    panel.set_ylim(-0.15, 1.15)
    worst = float(process.spread.max() * 1e3) if process.spread.size else 0.0
    panel.set_title(
        f"process signal: {len(process.switch_times)} switches from {process.n_signal_demos} "
        f"demos, spread up to {worst:.1f} mm"
    )
    panel.legend(loc="lower right", fontsize=8)


def _positions_at(demo: Demonstration, times: np.ndarray) -> np.ndarray:
    own = demo.times - demo.times[0]
    return np.column_stack([np.interp(times, own, demo.positions[:, c]) for c in range(3)])


def _true_scale(axes: plt.Axes, points: np.ndarray) -> None:
    """Same scale on every axis: a flat panel looks flat, not like millimetre noise in a box."""
    span = np.ptp(points, axis=0)
    axes.set_box_aspect(np.maximum(span, 0.05 * span.max()))
    for axis, extent in zip((axes.xaxis, axes.yaxis, axes.zaxis), span, strict=True):
        axis.set_major_locator(MaxNLocator(max(2, int(6 * extent / span.max()))))
