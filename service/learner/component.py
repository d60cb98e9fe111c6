"""Learning on request: ``<prefix>/skills/<name>/learn`` runs ``learn_skill`` in a worker process.

A request runs in a worker PROCESS (:mod:`.worker`: niced by ``learner.nice`` and in the
SCHED_IDLE class, ``learner.scheduler``, from its first instruction), so the service keeps
answering queries, recording and streaming setpoints at 1 kHz while the CPU-heavy learning runs.
The learner keeps up to ``learner.max_jobs`` idle workers between requests
(``learner.keep_worker``) and starts and warms one when the service starts
(``learner.warm_up``): a request then starts learning at once instead of paying the interpreter
start, the imports and numba's cache load (or compile) first. The worker loads the skill's
complete demos from the store, sends progress messages (published as Events fold by fold) and
the learned Skill back through a queue; the service stores it as version n+1, replies with the
LearnReport and announces the demonstrations left out as outliers (a ``learn.excluded`` warning
Event). The query is answered in every case: success, learning error, worker crash, timeout,
shutdown; a worker that timed out or crashed is killed and replaced.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.learner.worker import with_seconds, worker_main
from skillcell.service.node.context import ServiceError, bad_request
from skillcell.service.node.events import cut
from skillcell.service.runtime.scheduling import start_lowered
from skillcell.service.storage.records import excluded_summary, report_message

if TYPE_CHECKING:
    from skillcell.learning.config import LearnConfig
    from skillcell.service.node.context import Request, ServiceContext

# ------------------------------------------------------------------------------------ service


MAX_OPTION_CHARS = 4096  # no LearnConfig value needs more; a 50 000-deep nesting is refused


def parse_options(options: dict[str, str]) -> dict[str, Any]:
    """LearnRequest.options values as JSON (``"16"`` → 16, ``"null"`` → None), else strings;
    ServiceError BAD_REQUEST for a value too long or nested too deep to parse."""
    parsed: dict[str, Any] = {}
    for key, text in options.items():
        if len(text) > MAX_OPTION_CHARS:
            raise bad_request(
                f"learn option {cut(key)}: value of {len(text)} characters (at most "
                f"{MAX_OPTION_CHARS})"
            )
        try:
            parsed[key] = json.loads(text)
        except RecursionError as exc:
            raise bad_request(f"learn option {cut(key)}: value nested too deep") from exc
        except ValueError:
            parsed[key] = text
    return parsed


def build_learn_config(task: str, features: str, options: dict[str, str]) -> LearnConfig:
    """The LearnConfig for a request; ServiceError BAD_REQUEST if it is not valid.

    ``task`` names a preset (the paper's LBG sizes); empty: ``LearnConfig()``, whose key-point
    cluster count is chosen from the data.
    """
    from skillcell.learning.config import LearnConfig

    changes = parse_options(options)
    known = {f.name for f in dataclasses.fields(LearnConfig)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise bad_request(
            f"unknown learn option(s) {cut(', '.join(unknown))}; known: {', '.join(sorted(known))}"
        )
    if features:
        changes["features"] = features
    try:
        return LearnConfig.for_task(task, **changes) if task else LearnConfig(**changes)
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
    worker: Worker | None = None

    @property
    def holder(self) -> str:
        """What holds the job's demos, as a refusal names it."""
        return f"the running learn of skill {self.skill}"


class Worker:
    """The service's handle on one worker process: its queues, a reader thread, its state.

    The reader moves the worker's messages to :attr:`inbox` (read by the job that holds the
    worker) and calls ``on_ready(worker, timings)`` once the worker has warmed up, or
    ``on_failure(worker, reason)`` when it fails while no job holds it.
    """

    def __init__(
        self,
        ctx: ServiceContext,
        mp: Any,
        warm: bool,
        on_ready: Callable[[Worker, dict[str, Any]], None],
        on_failure: Callable[[Worker, str], None],
    ) -> None:
        settings = ctx.config.learner
        self.jobs = mp.Queue()
        self.results = mp.Queue()
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.niceness = min(19, os.getpriority(os.PRIO_PROCESS, 0) + settings.nice)
        self.ready: dict[str, Any] | None = None  # the worker's start timings, once ready
        self.busy = False  # a job holds it
        self.started = time.monotonic()
        self._on_ready, self._on_failure = on_ready, on_failure
        self._stopping = threading.Event()
        self.process = mp.Process(
            target=worker_main,
            args=(
                str(ctx.store.path),
                self.jobs,
                self.results,
                self.niceness,
                os.getpid(),
                settings.scheduler,
                warm,
            ),
            name="skillcell-learner",
            daemon=True,
        )
        self._reservation = ctx.cpu_reservation
        start_lowered(
            self.process, self.niceness, settings.scheduler, self._reservation.background_cpus()
        )
        self._reservation.add_worker(self.process.pid)
        self._reader = threading.Thread(target=self._read, name="learn-worker-reader", daemon=True)
        self._reader.start()

    def alive(self) -> bool:
        return self.process.is_alive() and self._reader.is_alive()

    def _read(self) -> None:
        while not self._stopping.is_set():
            try:
                message = self.results.get(timeout=0.1)
            except queue.Empty:
                if self.process.is_alive():
                    continue
                try:  # a last message may still be in the pipe
                    message = self.results.get(timeout=0.5)
                except queue.Empty:
                    message = ("crash", f"worker exited with code {self.process.exitcode}")
            except (OSError, ValueError, EOFError):  # the queue was closed: stopping
                return
            kind, value = message
            if self._stopping.is_set():
                return  # killed on purpose: nothing to announce
            if kind == "ready":
                self.ready = value
                self._on_ready(self, value)
            elif kind in ("error", "crash") and not self.busy:
                self._on_failure(self, str(value))
            self.inbox.put(message)
            if kind == "crash":
                return

    def stop(self) -> None:
        """Kill the process (an idle worker has nothing to lose) and release its queues."""
        self._stopping.set()
        self._reservation.remove_worker(self.process.pid)
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=1.0)
        if self._reader is not threading.current_thread():
            self._reader.join(timeout=1.0)
        self.jobs.close()
        self.results.close()


class Learner:
    """Component: the learn queryable and the worker processes that run the jobs."""

    name = "learner"

    def __init__(self) -> None:
        self._jobs: dict[str, LearnJob] = {}
        self._idle: list[Worker] = []
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._closing = threading.Event()

    def start(self, ctx: ServiceContext) -> None:
        # Only the settings: the learning stack (numba, scipy; seconds) is imported by the
        # worker processes, never here, where it slowed every service start by ~1 s of CPU.
        from skillcell.learning.config import MIN_DEMOS

        self._min_demos = MIN_DEMOS
        self._ctx = ctx
        self._settings = ctx.config.learner
        self._mp = multiprocessing.get_context(self._settings.start_method)
        ctx.declare_queryable(ctx.keys.learn_any, self._on_learn, source=self.name)
        if self._settings.warm_up and self._settings.keep_worker:
            self._start_warm_worker()  # announced by a learn.warmup Event when ready

    def close(self) -> None:
        self._closing.set()
        with self._lock:
            workers = [job.worker for job in self._jobs.values() if job.worker is not None]
            workers += self._idle
            self._idle = []
        for worker in workers:
            worker.stop()
        for thread in self._threads:
            thread.join(timeout=1.0)

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        with self._lock:
            for job in self._jobs.values():
                status.learning.add(skill=job.skill, started=job.started, stage=job.stage)
            idle = len(self._idle)
            ready = sum(worker.ready is not None for worker in self._idle)
        status.components.add(
            name=self.name, details={"idle_workers": str(idle), "ready_workers": str(ready)}
        )

    # --- workers ----------------------------------------------------------------------------
    def _new_worker(self, warm: bool) -> Worker:
        return Worker(self._ctx, self._mp, warm, self._worker_ready, self._worker_failed)

    def _start_warm_worker(self) -> None:
        """Start a worker that warms up now, then waits for the next job."""
        worker = self._new_worker(warm=True)
        with self._lock:
            self._idle.append(worker)

    def _worker_ready(self, worker: Worker, timings: dict[str, Any]) -> None:
        self._ctx.events.info(
            self.name,
            "learn.warmup",
            f"learning worker ready in {time.monotonic() - worker.started:.1f} s (imports "
            f"{timings['imports']:.1f} s, warm-up {timings['warmup']:.1f} s)",
            {k: f"{v:.2f}" if isinstance(v, float) else str(v) for k, v in timings.items()},
        )

    def _worker_failed(self, worker: Worker, reason: str) -> None:
        """An idle worker failed (at start, or died): drop it; say why."""
        with self._lock:
            if worker in self._idle:
                self._idle.remove(worker)
        self._ctx.events.warning(
            self.name, "learn.worker_failed", f"an idle learning worker failed: {reason}"
        )

    def _take_worker(self) -> Worker:
        with self._lock:
            while self._idle:
                worker = self._idle.pop()
                if worker.alive():
                    worker.busy = True
                    return worker
                worker.stop()
        worker = self._new_worker(warm=False)
        worker.busy = True
        return worker

    def _give_back(self, worker: Worker, healthy: bool) -> None:
        """Keep a healthy worker for the next job; replace one that timed out or crashed."""
        worker.busy = False
        keep = healthy and self._settings.keep_worker and not self._closing.is_set()
        with self._lock:
            if keep and worker.alive() and len(self._idle) < self._settings.max_jobs:
                self._idle.append(worker)
                return
        worker.stop()
        replace = not healthy and worker.ready is not None and self._settings.warm_up
        if replace and self._settings.keep_worker and not self._closing.is_set():
            self._start_warm_worker()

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
            for demo_id in demo_ids:  # not deleted while they are learned from
                self._ctx.demos_in_use.hold(demo_id, job.holder)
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
                self._announce_exclusions(job.skill, reply)
                events.info(
                    self.name,
                    "learn.finished",
                    f"learned {job.skill} version {version}: CR "
                    f"{100 * record.crf_mean:.1f} ± {100 * record.crf_std:.1f} % from "
                    f"{len(reply.used_demo_ids)} of {len(reply.demo_ids)} demos",
                    skill=job.skill,
                    version=version,
                    elapsed=f"{reply.elapsed:.2f}",
                    used_demo_ids=",".join(map(str, reply.used_demo_ids)),
                    excluded_demo_ids=",".join(str(e.demo_id) for e in reply.excluded_demos),
                )
                self._end_job(job)
                job.request.reply(reply)
                return
            code = pb.ErrorReply.UNAVAILABLE if outcome == "shutdown" else pb.ErrorReply.FAILED
            events.error(
                self.name, "learn.failed", f"learning {job.skill} failed: {value}", skill=job.skill
            )
            self._end_job(job)
            job.request.error(code, f"learning {job.skill} failed: {value}", skill=job.skill)
        except Exception as exc:  # the reply must go out whatever happens
            events.error(self.name, "learn.failed", f"{type(exc).__name__}: {exc}")
            self._end_job(job)
            job.request.error(pb.ErrorReply.INTERNAL, f"{type(exc).__name__}: {exc}")
        finally:
            self._end_job(job)

    def _end_job(self, job: LearnJob) -> None:
        """The skill free for its next learn and the job's demos for deletion, once: before
        the reply goes, since a client answered may ask again at once (a learn asked right
        after a timeout's reply was refused as "already being learned")."""
        with self._lock:
            if self._jobs.get(job.skill) is not job:
                return
            del self._jobs[job.skill]
        for demo_id in job.demo_ids:
            self._ctx.demos_in_use.release(demo_id, job.holder)

    def _announce_exclusions(self, skill: str, reply: pb.LearnReport) -> None:
        if not reply.excluded_demos:
            return
        self._ctx.events.warning(
            self.name,
            "learn.excluded",
            f"{skill}: learned without {excluded_summary(reply)}",
            skill=skill,
            version=reply.version,
            excluded_demo_ids=",".join(str(e.demo_id) for e in reply.excluded_demos),
            reasons=json.dumps({str(e.demo_id): e.reason for e in reply.excluded_demos}),
        )

    def _run_worker(self, job: LearnJob) -> tuple[str, Any]:
        """Run the job on a worker; ("result", Skill) or (failure kind, reason)."""
        submitted = time.monotonic()
        worker = self._take_worker()
        job.worker = worker
        waited_for_start = worker.ready is None
        worker.jobs.put((job.demo_ids, job.config))
        seconds: dict[str, float] = {}
        outcome: tuple[str, Any] = ("crash", "no reply from the worker")
        deadline = submitted + self._settings.timeout_s
        try:
            while True:
                if self._closing.is_set():
                    outcome = ("shutdown", "the service is shutting down")
                    return outcome
                if time.monotonic() > deadline:
                    outcome = ("timeout", f"timed out after {self._settings.timeout_s:g} s")
                    return outcome
                self._ctx.cpu_reservation.refresh()  # threads started since (numba's, folds)
                try:
                    kind, value = worker.inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                if kind == "ready":
                    if waited_for_start:
                        seconds.update(
                            imports=value["imports"],
                            warmup=value["warmup"],
                            start_cpu=value["start_cpu"],
                        )
                    continue
                if kind == "started":
                    seconds["worker_start"] = time.monotonic() - submitted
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
                if kind == "result":
                    value = with_seconds(value, **seconds)
                outcome = (kind, value)
                return outcome
        finally:
            job.worker = None
            self._give_back(worker, healthy=outcome[0] in ("result", "error") and bool(seconds))
