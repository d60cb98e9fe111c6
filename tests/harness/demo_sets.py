"""Short demonstration sets cut from the synthetic tasks at one place along the task."""

from __future__ import annotations

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.dtw import dtw
from skillcell.learning.synthetic import generate


def cut_alike(demos: list[Demonstration], n_samples: int) -> list[Demonstration]:
    """Each demo cut where it is as far along the task as the first one is at ``n_samples``
    (DTW on positions). Cut at one sample count, demos drawn at different speeds end at
    different places, and learning names one that ends far from the others as stopped early."""
    first = demos[0].positions
    out = []
    for demo in demos:
        path = dtw(first, demo.positions, band=None).path
        n = int(path[path[:, 0] == n_samples - 1, 1].max()) + 1
        orientations = demo.orientations[:n] if demo.orientations is not None else None
        out.append(Demonstration(demo.times[:n], demo.positions[:n], orientations, demo.name))
    return out


def short_task(task: str, n_demos: int, seed: int, n_samples: int) -> list[Demonstration]:
    """The first ``n_samples`` of the first of ``generate(task)``'s demos, the others cut at
    the same place along the task (:func:`cut_alike`)."""
    return cut_alike(generate(task, n_demos=n_demos, seed=seed).demos, n_samples)
