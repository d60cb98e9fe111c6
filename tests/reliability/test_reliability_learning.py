"""Hostile input to learning/ entry points: a clear ValueError or a sensible result.

``learn_skill`` on demo sets of wildly different lengths, 1-2 samples, constant positions,
duplicated time stamps, a single demo, 500 tiny demos; the estimators' fit/predict on random
sequences. Never an exception other than ValueError, never a hang (a watchdog dumps the stacks
and fails), never NaN in an output.
"""

from __future__ import annotations

import faulthandler
from collections import Counter
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from harness.cases import PROPERTY_SETTINGS, report_cases
from skillcell.learning.config import LearnConfig
from skillcell.learning.crf import LinearChainCRF
from skillcell.learning.demonstration import Demonstration, InvalidDemonstrationError
from skillcell.learning.dtw import dtw
from skillcell.learning.hmm import MultidimensionalHMM
from skillcell.learning.pipeline import learn_skill
from skillcell.learning.quantization import LBGQuantizer
from skillcell.learning.skill import Skill
from skillcell.learning.synthetic import generate

# Small models: the point is the input, not the accuracy.
CONFIG = LearnConfig.for_task(
    "painting", n_symbols=8, n_keypoint_clusters=8, crf_max_iter=15, n_jobs=1
)
WATCHDOG_S = 240.0


@pytest.fixture(autouse=True)
def watchdog() -> Iterator[None]:
    """A hang fails loudly (stacks on stderr, process exits) instead of stalling CI."""
    faulthandler.dump_traceback_later(WATCHDOG_S, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


@pytest.fixture(scope="module")
def painting() -> list[Demonstration]:
    return generate("painting", n_demos=4, seed=1).demos


def head(demo: Demonstration, n: int, name: str = "") -> Demonstration:
    return Demonstration(demo.times[:n], demo.positions[:n], demo.orientations[:n], name)


def resampled(demo: Demonstration, n: int, name: str) -> Demonstration:
    """The whole demo squeezed or stretched into ``n`` samples at 100 Hz."""
    source = np.linspace(0.0, 1.0, demo.n_steps)
    target = np.linspace(0.0, 1.0, n)
    positions = np.column_stack([np.interp(target, source, demo.positions[:, k]) for k in range(3)])
    return Demonstration(np.arange(n) * 0.01, positions, None, name)


def assert_sensible(skill: Skill) -> None:
    trajectory = skill.trajectory
    for name in ("times", "positions", "keypoint_times", "keypoint_positions"):
        values = np.asarray(getattr(trajectory, name))
        assert values.size > 0 and np.isfinite(values).all(), f"{name} has NaN/inf or is empty"
    if trajectory.orientations is not None:
        assert np.isfinite(trajectory.orientations).all()
    assert np.all(np.diff(trajectory.times) > 0)
    report = skill.report
    assert all(0.0 <= cr <= 1.0 for cr in report.crf.per_demo)
    assert np.isfinite(report.crf.mean) and np.isfinite(report.crf.std)


def learn_or_refuse(demos: list[Demonstration], config: LearnConfig = CONFIG) -> str:
    """ "learned" (and checked) or "refused: <message>"; any other exception fails the test."""
    try:
        skill = learn_skill(demos, config)
    except ValueError as exc:
        assert str(exc), "a ValueError must say why"
        return f"refused: {exc}"
    assert_sensible(skill)
    return "learned"


def test_a_small_normal_set_learns(painting):
    assert learn_or_refuse([head(d, 200, f"d{i}") for i, d in enumerate(painting)]) == "learned"


@pytest.mark.parametrize("n_demos", [0, 1, 2])
def test_too_few_demos_are_refused(painting, n_demos):
    outcome = learn_or_refuse([head(d, 200) for d in painting[:n_demos]])
    assert outcome.startswith("refused") and "at least 3" in outcome


def test_demos_of_one_or_two_samples_are_refused(painting):
    with pytest.raises(InvalidDemonstrationError, match="at least 2 samples"):
        head(painting[0], 1)
    two = [head(d, 2, f"d{i}") for i, d in enumerate(painting)]
    outcome = learn_or_refuse(two)
    assert outcome.startswith("refused") and "samples" in outcome


def test_constant_positions_are_refused_clearly():
    still = [Demonstration(np.arange(60) * 0.01, np.ones((60, 3)), None, f"c{i}") for i in range(3)]
    outcome = learn_or_refuse(still)
    assert outcome.startswith("refused") and "constant" in outcome


def test_planar_motion_with_one_constant_coordinate_learns(painting):
    flat = []
    for i, demo in enumerate(painting[:3]):
        positions = demo.positions[:250].copy()
        positions[:, 2] = 0.5
        flat.append(Demonstration(demo.times[:250], positions, None, f"flat{i}"))
    assert learn_or_refuse(flat) == "learned"


def test_duplicated_time_stamps_are_refused_at_construction(painting):
    times = painting[0].times[:100].copy()
    times[50] = times[49]
    with pytest.raises(InvalidDemonstrationError, match="strictly increasing"):
        Demonstration(times, painting[0].positions[:100])


def test_wildly_different_lengths_learn_or_are_refused_clearly(painting):
    outcomes = Counter()
    for lengths in ((60, 600, 3000), (25, 2500, 250), (3000, 3000, 30)):
        demos = [resampled(d, n, f"n{n}") for d, n in zip(painting, lengths, strict=False)]
        outcome = learn_or_refuse(demos)
        outcomes[outcome.split(":")[0]] += 1
    report_cases("learning.lengths", sum(outcomes.values()), **dict(outcomes))


def test_five_hundred_tiny_demos_of_one_path_learn(painting):
    # 500 noisy 30-sample demos of one path: one task, so learned (key points from the
    # transitions most demos share, none left out), in about 20 s on the 2-core machine.
    base = Demonstration(
        painting[0].times[:300:10] - painting[0].times[0], painting[0].positions[:300:10]
    )
    rng = np.random.default_rng(0)
    demos = [
        Demonstration(base.times, base.positions + rng.normal(0.0, 0.03, (30, 3)), None, f"t{i}")
        for i in range(500)
    ]
    config = CONFIG.with_options(
        n_symbols=4, n_keypoint_clusters=4, crf_max_iter=3, run_hmm=False, min_dwell_s=0.0
    )
    outcome = learn_or_refuse(demos, config)
    assert outcome == "learned"
    report_cases("learning.500_demos", 1, outcome=outcome)


# ------------------------------------------------------------------------------------ estimators


def test_demonstration_construction_accepts_or_refuses_any_arrays():
    outcomes = Counter()
    floats = st.floats(allow_nan=True, allow_infinity=True, width=64)

    @st.composite
    def timelines(draw: st.DrawFn) -> np.ndarray:
        """Mostly plausible time lines (positive steps) with injected duplicates, reversals,
        NaN; sometimes anything at all."""
        if draw(st.booleans()):
            return draw(hnp.arrays(float, st.integers(0, 8), elements=floats))
        steps = draw(hnp.arrays(float, st.integers(0, 8), elements=st.floats(1e-4, 1.0)))
        times = np.cumsum(steps)
        if times.size > 1 and draw(st.booleans()):
            i = draw(st.integers(1, times.size - 1))
            times[i] = draw(st.sampled_from([times[i - 1], times[i - 1] - 0.5, np.nan, np.inf]))
        return times

    @PROPERTY_SETTINGS
    @given(
        times=timelines(),
        positions=hnp.arrays(
            float,
            st.tuples(st.integers(0, 8), st.sampled_from([3, 3, 2])),
            elements=st.floats(-1e3, 1e3),
        ),
        with_orientation=st.booleans(),
        poison=st.sampled_from([None, None, np.nan, np.inf]),
    )
    def prop(times: np.ndarray, positions: np.ndarray, with_orientation: bool, poison) -> None:
        if poison is not None and positions.size:
            positions = positions.copy()
            positions.flat[-1] = poison
        if positions.shape[0] >= times.shape[0]:  # the length usually matches
            positions = positions[: times.shape[0]]
        orientations = np.ones((times.shape[0], 4)) if with_orientation else None
        try:
            demo = Demonstration(times, positions, orientations)
        except InvalidDemonstrationError as exc:
            outcomes["refused"] += 1
            assert str(exc)
            return
        outcomes["accepted"] += 1
        assert demo.n_steps >= 2 and np.all(np.diff(demo.times) > 0)
        assert np.isfinite(demo.positions).all()

    prop()
    report_cases("learning.demonstration_arrays", sum(outcomes.values()), **dict(outcomes))


def test_lbg_fits_any_finite_data_or_refuses():
    outcomes = Counter()

    @PROPERTY_SETTINGS
    @given(
        data=hnp.arrays(
            float,
            st.tuples(st.integers(0, 40), st.integers(1, 3)),
            elements=st.floats(-1e6, 1e6) | st.sampled_from([0.0, 1.0, np.nan, np.inf]),
        ),
        n_symbols=st.integers(1, 16),
    )
    def prop(data: np.ndarray, n_symbols: int) -> None:
        try:
            quantizer = LBGQuantizer(n_symbols).fit(data)
        except ValueError as exc:
            outcomes["refused"] += 1
            assert str(exc)
            return
        assert np.isfinite(data).all(), "non-finite data must be refused"
        outcomes["fitted"] += 1
        centers = quantizer.cluster_centers_
        assert np.isfinite(centers).all() and 1 <= quantizer.n_symbols_ <= n_symbols
        labels = quantizer.predict(data)
        assert labels.min() >= 0 and labels.max() < quantizer.n_symbols_

    prop()
    report_cases("learning.lbg", sum(outcomes.values()), **dict(outcomes))


@st.composite
def labeled_chains(draw: st.DrawFn) -> tuple[list[np.ndarray], list[np.ndarray], int, int]:
    n_states = draw(st.integers(1, 5))
    n_symbols = draw(st.integers(1, 4))
    symbols, labels = [], []
    for _ in range(draw(st.integers(1, 4))):
        n = draw(st.integers(1, 25))
        symbols.append(
            np.array(draw(st.lists(st.integers(0, n_symbols - 1), min_size=n, max_size=n))).reshape(
                n, 1
            )
        )
        # Mostly left-right label runs, sometimes arbitrary (backward moves, out of range).
        if draw(st.booleans()):
            cuts = sorted(
                draw(st.lists(st.integers(0, n), min_size=n_states - 1, max_size=n_states - 1))
            )
            labels.append(np.searchsorted(np.array(cuts), np.arange(n), side="right"))
        else:
            labels.append(
                np.array(draw(st.lists(st.integers(-1, n_states), min_size=n, max_size=n)))
            )
    return symbols, labels, n_states, n_symbols


def test_crf_and_hmm_fit_and_predict_any_small_chain_or_refuse():
    outcomes = Counter()

    @PROPERTY_SETTINGS
    @given(chains=labeled_chains(), viterbi=st.booleans())
    def prop(chains, viterbi: bool) -> None:
        symbols, labels, n_states, n_symbols = chains
        for name, make in (
            ("crf", lambda: LinearChainCRF(n_states, n_symbols, max_iter=5)),
            ("hmm", lambda: MultidimensionalHMM(n_states, n_symbols, n_iter=3)),
        ):
            try:
                model = make()
                model.fit(symbols, labels) if name == "crf" else model.fit(symbols)
                predicted = (
                    model.predict(symbols, method="viterbi" if viterbi else "marginal")
                    if name == "crf"
                    else model.predict(symbols)
                )
                marginals = model.predict_marginals(symbols)
            except ValueError as exc:
                outcomes[f"{name}_refused"] += 1
                assert str(exc)
                continue
            outcomes[f"{name}_fitted"] += 1
            for seq, pred, marg in zip(symbols, predicted, marginals, strict=True):
                assert pred.shape == (seq.shape[0],)
                assert pred.min() >= 0 and pred.max() < n_states
                assert np.isfinite(marg).all()
                np.testing.assert_allclose(marg.sum(axis=1), 1.0, atol=1e-6)

    prop()
    report_cases("learning.crf_hmm", sum(outcomes.values()), **dict(outcomes))


def test_dtw_aligns_any_finite_pair_or_refuses():
    outcomes = Counter()
    arrays = hnp.arrays(
        float, st.tuples(st.integers(0, 30), st.just(2)), elements=st.floats(-1e3, 1e3)
    )

    @PROPERTY_SETTINGS
    @given(
        query=arrays,
        reference=arrays,
        band=st.sampled_from([None, 0.05, 0.2, 1.0]),
        poison=st.sampled_from([None, np.nan, np.inf]),
    )
    def prop(query: np.ndarray, reference: np.ndarray, band: float | None, poison) -> None:
        if poison is not None and query.size:
            query = query.copy()
            query.flat[query.size // 2] = poison
        try:
            alignment = dtw(query, reference, band=band)
        except ValueError as exc:
            outcomes["refused"] += 1
            assert str(exc)
            return
        assert np.isfinite(query).all() and np.isfinite(reference).all()
        outcomes["aligned"] += 1
        index = alignment.reference_index(query.shape[0])
        assert index.shape == (query.shape[0],)
        assert np.isfinite(index).all() and index.min() >= 0
        assert index.max() <= reference.shape[0] - 1

    prop()
    report_cases("learning.dtw", sum(outcomes.values()), **dict(outcomes))
