"""The ``<prefix>/export`` queryable: an MCAP file made on the service, sent as the reply.

``skillcell export --remote`` (and any Zenoh client: docs/recording.md) gets what ``skillcell
export`` writes from the data folder, without access to it. The request is the selector's
parameters (no payload): ``demo=<id>[,<id>...]``, ``demos=<skill>`` (``state=<state>``,
default complete), ``skill=<name>`` (``version=<n>``; ``with_demos=false`` leaves out the
demos it was learned from), ``execution=<recording name>|latest`` (:data:`PARAMS`). The reply's
payload is the file, encoding ``application/mcap``; errors are ErrorReply as everywhere.

The file is built in memory on a thread of its own (a skill with its demos takes about a
second: not on a Zenoh callback thread) and refused when larger than
``[recording] max_export_mb`` (FAILED, with the size): Zenoh carries large payloads in
fragments, but a reply is held whole in memory on both sides. At most ``[recording]
max_parallel_exports`` are built at once; another is refused BUSY: unbounded, a flood of export
queries (issue 25's hostile suite) ran up to 11 at once and starved the service's robot-state
subscriber of the interpreter for seconds.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import InvalidNameError, check_skill_name
from skillcell.service.files.foxglove import CellScene
from skillcell.service.files.mcap_export import MEDIA_TYPE, ExportError, ExportRequest, export_bytes
from skillcell.service.files.mcap_writer import McapFileError
from skillcell.service.files.recordings import RecordingNotFound, find_recording
from skillcell.service.node.context import ServiceError, bad_request, not_found
from skillcell.service.storage.store import DEMO_STATES, NotFoundError

if TYPE_CHECKING:
    from skillcell.service.node.context import Request, ServiceContext

log = logging.getLogger("skillcell")

# Selector parameters of <prefix>/export.
PARAMS = {
    "demo": "demo ids, comma-separated",
    "demos": "a skill name: its demos in `state`",
    "state": "with `demos`: recording, complete (default), incomplete or discarded",
    "skill": "a skill name: its learned trajectory, key points and the demos it was learned from",
    "version": "with `skill`: the version (default the latest)",
    "with_demos": "with `skill`: false leaves out its demos",
    "execution": "an execution recording's name, or latest",
}


def request_from_parameters(request: Request) -> ExportRequest:
    """The ExportRequest a query's selector names; ServiceError for a bad one."""
    unknown = set(request.parameters) - set(PARAMS) - {"encoding"}
    if unknown:
        raise bad_request(
            f"unknown export parameter(s) {', '.join(sorted(unknown))}; known: " + ", ".join(PARAMS)
        )
    p = request.parameters
    ids: list[int] = []
    for text in filter(None, p.get("demo", "").split(",")):
        if not (text.isascii() and text.isdigit()):
            raise bad_request(f"demo={p['demo']!r}: demo ids are non-negative integers")
        ids.append(int(text))
    state = p.get("state", "complete")
    if state not in DEMO_STATES:
        raise bad_request(f"state={state!r}: one of {', '.join(DEMO_STATES)}")
    try:
        for name in (p.get("demos", ""), p.get("skill", "")):
            if name:
                check_skill_name(name)
    except InvalidNameError as error:
        raise bad_request(str(error)) from error
    return ExportRequest(
        demo_ids=tuple(ids),
        demos_of=p.get("demos", ""),
        state=state,
        skill=p.get("skill", ""),
        version=request.integer("version"),
        with_demos=request.flag("with_demos") if "with_demos" in p else True,
        execution=p.get("execution", ""),
    )


class Exporter:
    """Component: the export queryable."""

    name = "exporter"

    def start(self, ctx: ServiceContext) -> None:
        self._ctx = ctx
        self._recordings = ctx.config.data_dir / ctx.config.recording.folder
        self._limit = ctx.config.recording.max_export_mb * 1e6
        self.n_exports = 0
        self.n_refused_busy = 0
        self._parallel = ctx.config.recording.max_parallel_exports
        self._slots = threading.BoundedSemaphore(self._parallel)
        ctx.declare_queryable(ctx.keys.export, self._on_export, source=self.name)

    def close(self) -> None:
        """Nothing to stop: an export thread answers its query or the session drops it."""

    def _on_export(self, request: Request) -> None:
        if not request.is_concrete:
            raise bad_request("export needs the concrete key, no wildcards")
        what = request_from_parameters(request)
        if not self._slots.acquire(blocking=False):
            self.n_refused_busy += 1
            raise ServiceError(
                pb.ErrorReply.BUSY,
                f"{self._parallel} exports are being built ([recording] max_parallel_exports): "
                "ask again when one is answered",
            )
        request.defer()
        try:
            threading.Thread(
                target=self._answer, args=(request, what), name="exporter", daemon=True
            ).start()
        except RuntimeError as error:  # no thread to be had: free the slot, answer the query
            self._slots.release()
            raise ServiceError(pb.ErrorReply.BUSY, f"no thread for the export: {error}") from error

    def _answer(self, request: Request, what: ExportRequest) -> None:
        failure: ServiceError | None = None
        try:
            data = self._build(what)
        except ServiceError as error:
            failure = error
        finally:
            self._slots.release()  # before the answer: the client's next export finds it free
        if failure is not None:
            request.error(failure.code, failure.message, **failure.details)
            return
        self.n_exports += 1
        request.reply_bytes(data, MEDIA_TYPE)

    def _build(self, what: ExportRequest) -> bytes:
        """The file's bytes; ServiceError for every way it can fail (INTERNAL for a bug)."""
        try:
            if what.execution:
                data = find_recording(self._recordings, what.execution).read_bytes()
            else:
                data, _ = export_bytes(self._ctx.store, what, self._foxglove_scene())
        except NotFoundError as error:
            raise not_found(str(error)) from error
        except (ExportError, RecordingNotFound, McapFileError) as error:
            raise ServiceError(pb.ErrorReply.FAILED, self._ctx.hide_paths(str(error))) from error
        except Exception as error:  # a bug: answer, and say so with the traceback
            message = self._ctx.hide_paths(f"internal error: {type(error).__name__}: {error}")
            log.exception("export of %s failed", what.describe())
            self._ctx.events.error(self.name, "export.internal_error", message)
            raise ServiceError(pb.ErrorReply.INTERNAL, message) from error
        if len(data) > self._limit:
            raise ServiceError(
                pb.ErrorReply.FAILED,
                f"the export of {what.describe()} is {len(data) / 1e6:.1f} MB, above "
                f"[recording] max_export_mb = {self._limit / 1e6:g} MB: export less (one "
                "demo, a skill without its demos), raise the limit, or run `skillcell "
                "export` where the data folder is",
                size=len(data),
            )
        return data

    def _foxglove_scene(self) -> CellScene | None:
        """The Foxglove scene of an export (``[foxglove] record``), the calibration as now."""
        if not self._ctx.config.foxglove.record:
            return None
        from skillcell.service.executor.foxglove_live import cell_scene

        return cell_scene(self._ctx.config, self._ctx.store)

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        component = status.components.add(name=self.name)
        component.details["exports"] = str(self.n_exports)
        component.details["max_export_mb"] = f"{self._limit / 1e6:g}"
        component.details["max_parallel_exports"] = str(self._parallel)
        component.details["refused_busy"] = str(self.n_refused_busy)
