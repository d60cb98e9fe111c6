"""Learning on request: ``<prefix>/skills/<name>/learn`` runs ``learn_skill`` in a worker process.

Each request gets its own worker PROCESS (multiprocessing ``spawn`` by default), niced by
``learner.nice`` and in the SCHED_IDLE class (``learner.scheduler``) from its first
instruction, so the service keeps answering queries, recording and streaming setpoints at 1 kHz
while the CPU-heavy learning runs. The worker loads the skill's complete demos from the store,
sends progress messages (published as Events fold by fold) and the learned Skill back through a
queue; the service stores it as version n+1 and replies with the LearnReport. The query is
answered in every case: success, learning error, worker crash, timeout, shutdown.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.context import ServiceError, bad_request
from skillcell.service.lifetime import die_with_parent, exit_with_parent
from skillcell.service.messages import report_message
from skillcell.service.scheduling import lower_priority, start_lowered

if TYPE_CHECKING:
    from skillcell.learning.config import LearnConfig
    from skillcell.service.context import Request, ServiceContext

# ------------------------------------------------------------------------------------ worker


def progress_details(progress: object) -> dict[str, str]:
    """A learning Progress record as flat string details for an Event."""
    if dataclasses.is_dataclass(progress) and not isinstance(progress, type):
        items = dataclasses.asdict(progress).items()
        return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in items}
    return {"message": str(progress)}


def learn_worker(
    db_path: str,
    demo_ids: list[int],
    config: LearnConfig,
    niceness: int,
    results: Any,
    parent_pid: int | None = None,
    scheduler: str = "idle",
) -> None:
    """Worker process body: load demos, learn, send ("progress", dict) … ("result", Skill)."""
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
    try:
        from skillcell.learning.pipeline import learn_skill
        from skillcell.service.store import Store

        store = Store(db_path)
        try:
            demos = [store.load_demonstration(demo_id) for demo_id in demo_ids]
        finally:
            store.close()
        results.put(
            (
                "progress",
                {"message": f"loaded {len(demos)} demos", "stage": "load", "priority": priority},
            )
        )
        skill = learn_skill(
            demos, config, progress=lambda p: results.put(("progress", progress_details(p)))
        )
        results.put(("result", skill))
    except ValueError as exc:  # too few demos, bad settings: the user's problem
        results.put(("error", str(exc)))
    except Exception as exc:  # a bug in learning: say where
        last = traceback.extract_tb(exc.__traceback__)[-1]
        results.put(("error", f"{type(exc).__name__}: {exc} (at {last.filename}:{last.lineno})"))


# ------------------------------------------------------------------------------------ service


def parse_options(options: dict[str, str]) -> dict[str, Any]:
    """LearnRequest.options values as JSON (``"16"`` → 16, ``"null"`` → None), else strings."""
    parsed: dict[str, Any] = {}
    for key, text in options.items():
        try:
            parsed[key] = json.loads(text)
        except ValueError:
            parsed[key] = text
    return parsed


def build_learn_config(task: str, features: str, options: dict[str, str]) -> LearnConfig:
    """The LearnConfig for a request; ServiceError BAD_REQUEST if it is not valid."""
    from skillcell.learning.config import LearnConfig

    changes = parse_options(options)
    known = {f.name for f in dataclasses.fields(LearnConfig)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise bad_request(
            f"unknown learn option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
        )
    if features:
        changes["features"] = features
    try:
        return LearnConfig.for_task(task, **changes)
    except (ValueError, TypeError) as exc:
        raise bad_request(f"invalid learn settings: {exc}") from exc


@dataclass
class LearnJob:
    skill: str
    request: Request
    demo_ids: list[int]
    config: LearnConfig
    task: str
    started: float = field(default_factory=time.time)
    stage: str = "starting worker"
    process: Any = None


class Learner:
    """Component: the learn queryable and one worker process per running job."""

    name = "learner"

    def __init__(self) -> None:
        self._jobs: dict[str, LearnJob] = {}
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._closing = threading.Event()

    def start(self, ctx: ServiceContext) -> None:
        # Import the learning stack (numba; seconds on a cold cache) now, never inside a query
        # callback: there the first learn request stalls a Zenoh callback thread for ~6 s.
        from skillcell.learning.pipeline import MIN_DEMOS

        self._min_demos = MIN_DEMOS
        self._ctx = ctx
        self._settings = ctx.config.learner
        self._mp = multiprocessing.get_context(self._settings.start_method)
        ctx.declare_queryable(ctx.keys.learn_any, self._on_learn, source=self.name)

    def close(self) -> None:
        self._closing.set()
        with self._lock:
            jobs = list(self._jobs.values())
        for job in jobs:
            if job.process is not None and job.process.is_alive():
                job.process.kill()
        for thread in self._threads:
            thread.join(timeout=1.0)

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        with self._lock:
            for job in self._jobs.values():
                status.learning.add(skill=job.skill, started=job.started, stage=job.stage)
        status.components.add(name=self.name)

    # --- query ------------------------------------------------------------------------------
    def _on_learn(self, request: Request) -> None:
        keys = self._ctx.keys
        skill = keys.skill_of_key(request.key, "learn")
        if skill is None or not request.is_concrete:
            raise bad_request("learn requests need the concrete key <prefix>/skills/<name>/learn")
        message = request.message(pb.LearnRequest)
        task = message.task or self._settings.task
        config = build_learn_config(task, message.features, dict(message.options))
        demo_ids = self._select_demos(skill, list(message.demo_ids))
        with self._lock:
            if skill in self._jobs:
                running = self._jobs[skill]
                raise ServiceError(
                    pb.ErrorReply.BUSY,
                    f"skill {skill} is already being learned (since "
                    f"{time.time() - running.started:.1f} s, {running.stage})",
                )
            if len(self._jobs) >= self._settings.max_jobs:
                others = ", ".join(sorted(self._jobs))
                raise ServiceError(
                    pb.ErrorReply.BUSY,
                    f"the learner is busy with {others} (learner.max_jobs = "
                    f"{self._settings.max_jobs}); retry later",
                )
            job = LearnJob(skill, request.defer(), demo_ids, config, task)
            self._jobs[skill] = job
        thread = threading.Thread(target=self._run_job, args=(job,), name=f"learn-{skill}")
        thread.daemon = True
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]
        thread.start()

    def _select_demos(self, skill: str, wanted: list[int]) -> list[int]:
        complete = [d.id for d in self._ctx.store.list_demos(skill=skill, state="complete")]
        if wanted:
            missing = sorted(set(wanted) - set(complete))
            if missing:
                raise bad_request(
                    f"demo(s) {', '.join(map(str, missing))} are not complete demos of {skill}"
                )
            complete = sorted(set(wanted))
        if len(complete) < self._min_demos:
            raise ServiceError(
                pb.ErrorReply.FAILED,
                f"skill {skill} has {len(complete)} complete demo(s); learning needs at least "
                f"{self._min_demos} (leave-one-out)",
                n_demos=len(complete),
            )
        return complete

    # --- job thread -------------------------------------------------------------------------
    def _run_job(self, job: LearnJob) -> None:
        events = self._ctx.events
        t0 = time.monotonic()
        try:
            events.info(
                self.name,
                "learn.started",
                f"learning {job.skill} from {len(job.demo_ids)} demos ({job.config.features})",
                skill=job.skill,
                n_demos=len(job.demo_ids),
                features=job.config.features,
            )
            outcome, value = self._run_worker(job)
            if outcome == "result":
                version = self._ctx.store.store_skill(
                    job.skill, value, demo_ids=job.demo_ids, task=job.task
                )
                record = self._ctx.store.get_skill(job.skill, version)
                reply = report_message(record)
                reply.elapsed = time.monotonic() - t0
                events.info(
                    self.name,
                    "learn.finished",
                    f"learned {job.skill} version {version}: CR "
                    f"{100 * record.crf_mean:.1f} ± {100 * record.crf_std:.1f} %",
                    skill=job.skill,
                    version=version,
                    elapsed=f"{reply.elapsed:.2f}",
                )
                job.request.reply(reply)
                return
            code = pb.ErrorReply.UNAVAILABLE if outcome == "shutdown" else pb.ErrorReply.FAILED
            events.error(
                self.name, "learn.failed", f"learning {job.skill} failed: {value}", skill=job.skill
            )
            job.request.error(code, f"learning {job.skill} failed: {value}", skill=job.skill)
        except Exception as exc:  # the reply must go out whatever happens
            events.error(self.name, "learn.failed", f"{type(exc).__name__}: {exc}")
            job.request.error(pb.ErrorReply.INTERNAL, f"{type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                self._jobs.pop(job.skill, None)

    def _run_worker(self, job: LearnJob) -> tuple[str, Any]:
        """Run the worker; ("result", Skill) or (failure kind, reason)."""
        results = self._mp.Queue()
        niceness = min(19, os.getpriority(os.PRIO_PROCESS, 0) + self._settings.nice)
        process = self._mp.Process(
            target=learn_worker,
            args=(
                str(self._ctx.store.path),
                job.demo_ids,
                job.config,
                niceness,
                results,
                os.getpid(),
                self._settings.scheduler,
            ),
            name=f"skillcell-learn-{job.skill}",
            daemon=True,
        )
        job.process = process
        reservation = self._ctx.cpu_reservation
        start_lowered(process, niceness, self._settings.scheduler, reservation.background_cpus())
        reservation.add_worker(process.pid)
        deadline = time.monotonic() + self._settings.timeout_s
        try:
            while True:
                if self._closing.is_set():
                    return "shutdown", "the service is shutting down"
                if time.monotonic() > deadline:
                    return "timeout", f"timed out after {self._settings.timeout_s:g} s"
                reservation.refresh()  # threads the worker started since (numba's, folds)
                try:
                    kind, value = results.get(timeout=0.1)
                except queue.Empty:
                    if not process.is_alive():
                        try:  # a last message may still be in the pipe
                            kind, value = results.get(timeout=0.5)
                        except queue.Empty:
                            return "crash", f"worker exited with code {process.exitcode}"
                    else:
                        continue
                if kind == "progress":
                    job.stage = str(value.get("message", value.get("stage", "")))
                    self._ctx.events.info(
                        self.name,
                        "learn.progress",
                        f"{job.skill}: {job.stage}",
                        {**value, "skill": job.skill},
                    )
                    continue
                return kind, value
        finally:
            reservation.remove_worker(process.pid)
            if process.is_alive():
                process.kill()
            process.join(timeout=1.0)
            results.close()
