"""The learning worker: a process lowered from its start, warmed once, then serving jobs.

A worker is a separate PROCESS (multiprocessing ``spawn`` by default) started by
:func:`~skillcell.service.runtime.scheduling.start_lowered`: niced by ``learner.nice`` and in the
SCHED_IDLE class (``learner.scheduler``) from its first instruction, on the CPUs the
:class:`~skillcell.service.runtime.scheduling.CpuReservation` allows. It imports the learning stack,
runs a small warm-up learn (:func:`warm_up`: numba compiles the kernels into its on-disk cache on
a fresh install, or loads them from it), announces ``("ready", timings)`` and then runs one job
after another from its queue, each ``(demo_ids, config)`` answered by ``("started", {})``,
``("progress", dict)`` … and ``("result", Skill)`` or ``("error", reason)``. ``None`` ends it.

Why a worker kept between requests (``learner.keep_worker``) and warmed when the service starts
(``learner.warm_up``): a worker started per request paid, before learning anything, the
interpreter start, the imports (2–7 s) and numba loading its cache (7–13 s for the 14-demo
painting set on the shared 2-core machine); on a fresh install it compiled for 50–100 s inside
the first request. Warmed at start, that happens while the demonstrations are being recorded,
at idle priority (benchmarks/learn_time.py, docs/service.md).
"""

from __future__ import annotations

import dataclasses
import json
import time
import traceback
from typing import TYPE_CHECKING, Any

from skillcell.service.runtime.lifetime import die_with_parent, exit_with_parent
from skillcell.service.runtime.scheduling import lower_priority

if TYPE_CHECKING:
    from skillcell.learning.config import LearnConfig
    from skillcell.learning.skill import Skill


def progress_details(progress: object) -> dict[str, str]:
    """A learning Progress record as flat string details for an Event."""
    if dataclasses.is_dataclass(progress) and not isinstance(progress, type):
        items = dataclasses.asdict(progress).items()
        return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in items}
    return {"message": str(progress)}


def warm_up() -> None:
    """Learn from four short synthetic demonstrations: every compiled kernel gets loaded.

    The CRF, the HMM baseline (Viterbi) and DTW run with the argument types real requests use,
    so numba compiles (fresh cache) or loads (warm cache) exactly the specializations a learn
    needs. Four demos, every second sample, three L-BFGS iterations: ~5 s with a warm cache.
    """
    from skillcell.learning.config import LearnConfig
    from skillcell.learning.demonstration import Demonstration
    from skillcell.learning.pipeline import learn_skill
    from skillcell.learning.synthetic import generate

    demos = [
        Demonstration(d.times[::2], d.positions[::2], None, name=d.name)
        for d in generate("painting", n_demos=4).demos
    ]
    learn_skill(demos, LearnConfig(crf_max_iter=3, n_jobs=1))


def learn_job(db_path: str, demo_ids: list[int], config: LearnConfig, results: Any) -> None:
    """One job: load the demos from the store, learn, send the Skill (or why not)."""
    try:
        from skillcell.learning.pipeline import learn_skill
        from skillcell.service.storage.store import Store

        t0, cpu0 = time.perf_counter(), time.process_time()
        store = Store(db_path)
        try:
            demos = [store.load_demonstration(demo_id) for demo_id in demo_ids]
        finally:
            store.close()
        load_s = time.perf_counter() - t0
        results.put(("progress", {"message": f"loaded {len(demos)} demos", "stage": "load"}))
        skill = learn_skill(
            demos, config, progress=lambda p: results.put(("progress", progress_details(p)))
        )
        # CPU seconds of every thread of the worker over the job: comparable on a loaded machine.
        cpu_s = time.process_time() - cpu0
        results.put(("result", with_seconds(skill, load=load_s, cpu=cpu_s)))
    except ValueError as exc:  # too few demos, bad settings: the user's problem
        results.put(("error", str(exc)))
    except Exception as exc:  # a bug in learning: say where
        last = traceback.extract_tb(exc.__traceback__)[-1]
        results.put(("error", f"{type(exc).__name__}: {exc} (at {last.filename}:{last.lineno})"))


def with_seconds(skill: Skill, **seconds: float) -> Skill:
    """The skill with steps added in front of its report's ``seconds``."""
    report = dataclasses.replace(skill.report, seconds={**seconds, **skill.report.seconds})
    return dataclasses.replace(skill, report=report)


def worker_main(
    db_path: str,
    jobs: Any,
    results: Any,
    niceness: int,
    parent_pid: int | None = None,
    scheduler: str = "idle",
    warm: bool = True,
) -> None:
    """Worker process body: lower, import, warm up, send ("ready", timings), then serve jobs."""
    if parent_pid is not None:
        die_with_parent(parent_pid)
    try:
        # First: every thread started from here on (the parent watch, numba's) inherits it.
        priority = lower_priority(niceness, scheduler)
    except OSError as exc:
        results.put(("error", f"cannot lower the learning worker's priority: {exc}"))
        return
    if parent_pid is not None:
        exit_with_parent(parent_pid)
    t0 = time.perf_counter()
    try:
        import skillcell.learning.pipeline  # noqa: F401  (numba, scipy: seconds)

        imports_s = time.perf_counter() - t0
        if warm:
            warm_up()
    except Exception as exc:  # a broken install: say so, the service reports it
        last = traceback.extract_tb(exc.__traceback__)[-1]
        results.put(
            (
                "error",
                f"learning worker start failed: {type(exc).__name__}: {exc} "
                f"(at {last.filename}:{last.lineno})",
            )
        )
        return
    ready = {
        "imports": imports_s,
        "warmup": time.perf_counter() - t0 - imports_s,
        "start_cpu": time.process_time(),
    }
    results.put(("ready", {**ready, "priority": priority}))
    while True:
        job = jobs.get()
        if job is None:
            return
        results.put(("started", {}))
        learn_job(db_path, *job, results)
