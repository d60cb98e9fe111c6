"""Short demonstration sets cut from the synthetic tasks at one place along the task."""

from __future__ import annotations

import numpy as np

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.dtw import dtw
from skillcell.learning.synthetic import generate
from skillcell.service.storage.samples import N_COLUMNS
from skillcell.service.storage.store import SampleBatch, SampleBlock, Store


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


def store_short_demos(store: Store, skill: str, n: int = 4) -> list[int]:
    """``n`` complete demos of ``skill`` (600 samples of peening, positions only) in ``store``,
    as a recording leaves them; returns their ids."""
    ids = []
    for demo in short_task("peening", n_demos=n, seed=3, n_samples=600):
        demo_id = store.create_demo(skill, "pen")
        data = np.full((demo.n_steps, N_COLUMNS), np.nan)
        data[:, 0], data[:, 1:4] = demo.times, demo.positions
        store.write_batch(SampleBatch(blocks=[SampleBlock(demo_id, 0, data)]))
        store.finish_demo(demo_id, "complete", demo.n_steps, float(data[-1, 0]), {})
        ids.append(demo_id)
    return ids
