"""Stores seeded through the real Store: small skills, complete and incomplete demos."""

from __future__ import annotations

from pathlib import Path


def small_skill(n: int = 40, scale: float = 1.0):
    """A short stored-skill stand-in (a real GeneralizedTrajectory and LearnReport)."""
    import numpy as np

    from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill

    times = np.linspace(0.0, 2.0, n)
    positions = scale * np.column_stack([times, np.sin(times), np.zeros(n)])
    trajectory = GeneralizedTrajectory(
        times=times,
        positions=positions,
        orientations=None,
        keypoint_times=times[[0, n // 2, n - 1]],
        keypoint_positions=positions[[0, n // 2, n - 1]],
    )
    report = LearnReport(
        features="pos,vel",
        n_demos=3,
        n_keypoints=3,
        n_states=2,
        crf=FeatureSetScore((0.8, 0.9, 1.0)),
        hmm=None,
        reference_demo=2,
        keypoint_times=((0.0, 1.0, 2.0),) * 3,
        seconds={"total": 1.5},
    )
    return Skill(trajectory=trajectory, report=report)


def seed_store(path: Path, skill: str = "paint", n_complete: int = 2) -> dict[str, list[int]]:
    """Skills (two versions) and demos (complete and incomplete) written through the Store."""
    from skillcell.service.storage.store import SampleBatch, Store

    store = Store(path)
    try:
        store.store_skill(skill, small_skill(40), demo_ids=[1, 2], task="painting")
        store.store_skill(skill, small_skill(60, 2.0), demo_ids=[1, 2], task="painting")
        ids: dict[str, list[int]] = {"complete": [], "incomplete": []}
        for i in range(n_complete + 1):
            demo_id = store.create_demo(skill, f"tool{i}")
            rows = [
                (demo_id, k, 0.01 * k, 0.1 * k, 0.2, 0.3, None, None, None, None, None)
                for k in range(30)
            ]
            store.write_batch(SampleBatch(rows=rows))
            state = "complete" if i < n_complete else "incomplete"
            store.finish_demo(demo_id, state, 30, 0.29, {"n_received": 30})
            ids[state].append(demo_id)
        return ids
    finally:
        store.close()


def seed_crash_store(db: Path) -> None:
    """Four short painting demos of skill "paint" (learnable) and a short skill "move"."""

    from harness.demo_sets import cut_alike
    from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
    from skillcell.learning.synthetic import generate
    from skillcell.service.storage.store import SampleBatch, Store

    store = Store(db)
    try:
        synthetic = generate("painting", n_demos=4, seed=1)
        for demo in cut_alike(synthetic.demos, 200):
            demo_id = store.create_demo("paint", "seed")
            rows = [
                (demo_id, k, float(t), *map(float, p), None, None, None, None, None)
                for k, (t, p) in enumerate(zip(demo.times, demo.positions, strict=True))
            ]
            store.write_batch(SampleBatch(rows=rows))
            store.finish_demo(demo_id, "complete", len(rows), rows[-1][2] - rows[0][2], {})
        intended = synthetic.intended
        times = intended.times[:600] - intended.times[0]
        positions = intended.positions[:600]
        trajectory = GeneralizedTrajectory.from_path(times, positions)
        report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
        store.store_skill("move", Skill(trajectory, report), demo_ids=[], task="painting")
    finally:
        store.close()


def store_painting_skill(
    store_path: Path, name: str, n_samples: int, offset: tuple[float, float, float] = (0, 0, 0)
) -> None:
    """A noise-free segment of the painting path (its first ``n_samples``, moved by ``offset``
    metres) stored as skill ``name``: an executable skill without learning."""
    import numpy as np

    from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
    from skillcell.learning.synthetic import generate
    from skillcell.service.storage.store import Store

    intended = generate("painting", n_demos=1).intended
    times = intended.times[:n_samples] - intended.times[0]
    positions = intended.positions[:n_samples] + np.asarray(offset)
    trajectory = GeneralizedTrajectory.from_path(times, positions)
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store = Store(store_path)
    try:
        store.store_skill(name, Skill(trajectory, report), demo_ids=[], task="painting")
    finally:
        store.close()
