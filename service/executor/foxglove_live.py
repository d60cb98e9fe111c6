"""The live view: the cell in Foxglove over foxglove-sdk's WebSocket server (``[foxglove]``).

Off unless ``[foxglove] enabled``; it binds ``host`` (loopback by default) and ``port`` (8765),
so an operator opens Foxglove, *Open connection* → ``ws://<cell>:8765``. It streams the
channels of a recording (:mod:`skillcell.service.files.foxglove`, the same topics and
schemas) while demonstrations are recorded and skills execute:

- skillcell's own ``/robot/setpoint``, ``/robot/state``, ``/robot/io``, ``/events``, the
  payloads as they came over Zenoh (no decoding);
- ``/tf`` (robot links by forward kinematics, the tracker, the workpiece, every tracked tool),
  ``/joints/*`` (joints by name) at most ``rate_hz`` (30) per second, ``/log`` for every Event;
- the robot's look, the demonstration being recorded (its line, growing), and at each planned
  execution the skill's path, key points, planned TCP path and its demos; the executed TCP trace.

Off the real-time path: the control loop runs in its own process; here a Zenoh callback only
appends the payload to a bounded deque (dropped and counted when full, never blocking Zenoh's
threads) and one thread converts and logs. foxglove-sdk sends only what a viewer subscribed
to; with no viewer connected the thread still keeps the scene current (a few percent of a core
at 500 Hz, the thinning applies before the forward kinematics).

Read-only by default. ``services = ["stop", "pause", "resume"]`` (any of them) advertises them
as Foxglove services: a call from the viewer becomes the same Zenoh query as ``skillcell
stop`` (the executor's ``robot/stop``, ``robot/pause``, ``robot/resume``), with the reply as
JSON. The WebSocket protocol has no authentication: whoever reaches the port may call them
(docs/security.md).
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from google.protobuf.message import DecodeError

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.files import foxglove as fx
from skillcell.service.files import mcap_writer as mw
from skillcell.service.node.events import RateLimiter
from skillcell.service.storage.samples import X, Z
from skillcell.service.storage.store import NotFoundError, Store

if TYPE_CHECKING:
    from skillcell.robot.calibration import CellCalibration
    from skillcell.service.node.config import Config, FoxgloveSection
    from skillcell.service.node.context import ServiceContext

log = logging.getLogger("skillcell")

SOURCE = "foxglove"
MAX_QUEUED = 1 << 14  # payloads waiting for the live thread (~16 s of a 500 Hz robot both ways)
DEMO_REDRAW_S = 0.2  # the recorded demonstration's line, redrawn this often
MAX_DEMO_POINTS = 4000
SERVICE_TIMEOUT_S = 3.0
_RAW = {  # skillcell's own channels, streamed as they came
    mw.TOPIC_SETPOINT: pb.JointSetpoint,
    mw.TOPIC_STATE: pb.JointState,
    mw.TOPIC_PROCESS: pb.ProcessCommand,
    mw.TOPIC_EVENTS: pb.Event,
}
TOPIC_TRACKER = "/tracker"  # TrackerSample of every tool, as they came


def cell_calibration(config: Config, store: Store) -> CellCalibration:
    """The calibration planning uses now: the newest stored one over the configured file."""
    from skillcell.robot.calibration import CellCalibration
    from skillcell.service.calibration.component import current_calibration

    configured = CellCalibration.load(config.robot.calibration, config.robot.name)
    return current_calibration(store, configured)[0]


def cell_scene(config: Config, store: Store) -> fx.CellScene:
    """The cell's Foxglove scene: the configured robot, the calibration in use now."""
    from skillcell.robot.model import RobotModel

    return fx.CellScene(RobotModel.load(config.robot.name), cell_calibration(config, store))


class FoxgloveLive:
    """Component: the WebSocket server of the live view (``[foxglove]``)."""

    name = "foxglove"

    def __init__(self) -> None:
        self._ctx: ServiceContext | None = None
        self._server: Any = None
        self._channels: dict[str, Any] = {}
        self._queue: collections.deque[tuple[int, str, bytes]] = collections.deque()
        self._wake = threading.Event()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._latched: dict[str, dict[str, bytes]] = {}  # topic -> entity key -> message
        self._resend: set[str] = set()
        self.n_dropped = 0
        self.n_logged = 0
        self.n_not_drawn = 0  # payloads without a Foxglove form (a state lacking joints)
        self._limiter = RateLimiter(5.0)
        self.port = 0

    # --- life cycle ---------------------------------------------------------------------------
    def start(self, ctx: ServiceContext) -> None:
        section = ctx.config.foxglove
        if not section.enabled:
            return
        import foxglove
        from foxglove.websocket import Capability
        from mcap_protobuf.schema import build_file_descriptor_set

        self._ctx = ctx
        self._context = foxglove.Context()
        types = {**_RAW, TOPIC_TRACKER: pb.TrackerSample, **fx.TOPIC_TYPES}
        for topic, message_type in types.items():
            schema = foxglove.Schema(
                name=message_type.DESCRIPTOR.full_name,
                encoding="protobuf",
                data=build_file_descriptor_set(message_type).SerializeToString(),
            )
            self._channels[topic] = foxglove.Channel(
                topic, message_encoding="protobuf", schema=schema, context=self._context
            )
        services = [self._service(name) for name in section.services]
        self._server = foxglove.start_server(
            name=f"skillcell {ctx.config.prefix}",
            host=section.host,
            port=section.port,
            context=self._context,
            capabilities=[Capability.Services] if services else None,
            supported_encodings=["json"] if services else None,
            services=services or None,
            server_listener=_Listener(self._on_subscribe),
        )
        self.port = self._server.port
        keys = ctx.keys
        for key, topic in (
            (keys.robot_setpoint, mw.TOPIC_SETPOINT),
            (keys.robot_state, mw.TOPIC_STATE),
            (keys.robot_io, mw.TOPIC_PROCESS),
            (keys.events, mw.TOPIC_EVENTS),
            (keys.tracker_pose_all, TOPIC_TRACKER),
        ):
            ctx.declare_subscriber(key, self._callback(topic), source=self.name)
        self._thread = threading.Thread(
            target=self._run, args=(section,), name="foxglove-live", daemon=True
        )
        self._thread.start()
        log.info("foxglove live view on ws://%s:%d", section.host, self.port)

    def close(self) -> None:
        self._closed.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        """The component's line in ``skillcell status``: where the view listens, what it lost."""
        if self._server is None:
            return
        component = status.components.add(name=self.name)
        section = self._ctx.config.foxglove if self._ctx is not None else None
        host = section.host if section is not None else "?"
        component.details["url"] = f"ws://{host}:{self.port}"
        component.details["dropped"] = str(self.n_dropped)
        component.details["not_drawn"] = str(self.n_not_drawn)
        component.details["services"] = ",".join(section.services) if section else ""

    # --- the streams' threads: nothing but the deque --------------------------------------------
    def _callback(self, topic: str) -> Callable[[Any], None]:
        queue = self._queue

        def on_sample(sample: Any) -> None:
            if len(queue) >= MAX_QUEUED:
                self.n_dropped += 1
                return
            queue.append((time.time_ns(), topic, sample.payload.to_bytes()))
            self._wake.set()

        return on_sample

    def _on_subscribe(self, topic: str) -> None:
        self._resend.add(topic)  # a new viewer: the latched scene again (foxglove-sdk keeps none)
        self._wake.set()

    # --- the live thread ------------------------------------------------------------------------
    def _run(self, section: FoxgloveSection) -> None:
        ctx = self._ctx
        assert ctx is not None
        try:
            scene = cell_scene(ctx.config, ctx.store)
        except Exception as error:  # no scene, the raw channels still flow
            log.exception("foxglove live view: no robot scene")
            ctx.events.error(SOURCE, "foxglove.failed", f"no robot scene: {error}")
            scene = None
        now = time.time_ns()
        if scene is not None:
            for topic, message in (scene.static_frames(now), scene.robot_look(now)):
                self._latch(topic, topic, message)
        period_ns = round(1e9 / section.rate_hz) if section.rate_hz > 0 else 0
        due: dict[str, int] = collections.defaultdict(int)
        demos = _DemoTrails()
        while not self._closed.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            for topic in list(self._resend):
                self._resend.discard(topic)
                for data in self._latched.get(topic, {}).values():
                    self._channels[topic].log(data, log_time=time.time_ns())
            while self._queue:
                arrived, topic, payload = self._queue.popleft()
                self._channels[topic].log(payload, log_time=arrived)
                self.n_logged += 1
                if scene is None:
                    continue
                try:
                    self._convert(scene, topic, payload, arrived, period_ns, due, demos)
                except (ValueError, DecodeError) as error:  # bad input: said, not drawn
                    self.n_not_drawn += 1
                    allow, held = self._limiter.allow(topic)
                    if allow:
                        ctx.events.warning(
                            SOURCE,
                            "foxglove.not_drawn",
                            f"{topic}: {error} ({held} more since the last such event)",
                        )
                except Exception:  # a bug: said with its traceback; the view goes on
                    log.exception("foxglove live view: %s message not converted", topic)
            for topic, message in demos.redraw(scene, time.time_ns()):
                self._latch(topic, message.entities[0].id, message)

    def _convert(self, scene, topic, payload, arrived, period_ns, due, demos) -> None:
        if topic == mw.TOPIC_EVENTS:
            event = pb.Event.FromString(payload)
            self._log(fx.TOPIC_LOG, fx.log_message(event, arrived), arrived)
            self._on_event(scene, event, arrived, demos)
            return
        if arrived < due[topic]:
            return  # thinned to rate_hz before any decoding
        due[topic] = arrived + period_ns
        if topic == mw.TOPIC_STATE:
            for fox_topic, message in scene.state(pb.JointState.FromString(payload), arrived):
                self._log(fox_topic, message, arrived)
        elif topic == mw.TOPIC_SETPOINT:
            fox_topic, message = scene.setpoint(pb.JointSetpoint.FromString(payload), arrived)
            self._log(fox_topic, message, arrived)
        elif topic == TOPIC_TRACKER:
            sample = pb.TrackerSample.FromString(payload)
            self._log(*scene.tool(sample, arrived), arrived)
            demos.add(sample)

    def _on_event(self, scene, event: pb.Event, arrived: int, demos: _DemoTrails) -> None:
        details = event.details
        if event.kind == "record.started":
            demos.start(details.get("tool", ""), details.get("demo_id", ""))
        elif event.kind == "execution.planned" and details.get("skill"):
            ctx = self._ctx
            assert ctx is not None
            skill = details["skill"]
            version = int(details["version"]) if details.get("version") else None
            try:
                record = ctx.store.get_skill(skill, version)
                trajectory = ctx.store.get_trajectory(skill, record.version)
            except NotFoundError:
                return
            self._log(*scene.clear_trace(arrived), arrived)
            scene.calibration = cell_calibration(ctx.config, ctx.store)  # as planning uses it
            topic, message = scene.static_frames(arrived)
            self._latch(topic, topic, message)
            for topic, message in scene.skill(skill, trajectory, arrived):
                self._latch(topic, topic, message)
            lines = []
            for demo_id in record.demo_ids:
                try:
                    lines.append((str(demo_id), ctx.store.demo_samples(demo_id)[:, X : Z + 1]))
                except NotFoundError:
                    continue
            if lines:
                self._latch(fx.TOPIC_DEMOS, "skill-demos", scene.demonstrations(lines, arrived)[1])
        elif event.kind.startswith("execution.") and event.kind != "execution.started":
            chunk = scene.trace(arrived, flush=True)
            if chunk is not None:
                self._log(*chunk, arrived)

    def _log(self, topic: str, message: Any, time_ns: int) -> None:
        self._channels[topic].log(message.SerializeToString(), log_time=time_ns)

    def _latch(self, topic: str, key: str, message: Any) -> None:
        data = message.SerializeToString()
        self._latched.setdefault(topic, {})[key] = data
        self._channels[topic].log(data, log_time=time.time_ns())

    # --- services -------------------------------------------------------------------------------
    def _service(self, name: str) -> Any:
        import foxglove

        ctx = self._ctx
        assert ctx is not None
        key = {
            "stop": ctx.keys.robot_stop,
            "pause": ctx.keys.robot_pause,
            "resume": ctx.keys.robot_resume,
        }[name]

        def handler(request: Any) -> bytes:
            reason = f"{name} from Foxglove client {request.client_id}"
            payload, encoding = codec.encode(pb.StopRequest(reason=reason))
            ctx.events.info(SOURCE, f"foxglove.{name}", reason)
            for reply in ctx.session.get(
                key, payload=payload, encoding=encoding, timeout=SERVICE_TIMEOUT_S
            ):
                if reply.ok is None:
                    raise RuntimeError(f"{name}: {reply.err.payload.to_bytes()!r}")
                answer = pb.StopReply.FromString(reply.ok.payload.to_bytes())
                return json.dumps(
                    {
                        "accepted": answer.accepted,
                        "stop_duration": answer.stop_duration,
                        "reason": answer.reason,
                    }
                ).encode()
            raise RuntimeError(f"{name}: the executor did not answer")

        schema = foxglove.ServiceSchema(name=f"skillcell.{name}")
        return foxglove.Service(name=name, schema=schema, handler=handler)


class _DemoTrails:
    """The demonstration each tool is recording, as a line redrawn every ``DEMO_REDRAW_S``."""

    def __init__(self) -> None:
        self._trails: dict[str, tuple[str, list[tuple[float, float, float]]]] = {}
        self._dirty: set[str] = set()
        self._next = 0.0

    def start(self, tool: str, demo_id: str) -> None:
        self._trails[tool] = (demo_id, [])
        self._dirty.add(tool)

    def add(self, sample: pb.TrackerSample) -> None:
        trail = self._trails.get(sample.tool)
        if trail is None:
            return  # not being recorded
        p = sample.position
        trail[1].append((p.x, p.y, p.z))
        self._dirty.add(sample.tool)

    def redraw(self, scene: fx.CellScene | None, time_ns: int) -> list[tuple[str, Any]]:
        if scene is None or not self._dirty or time.monotonic() < self._next:
            return []
        self._next = time.monotonic() + DEMO_REDRAW_S
        items = []
        for tool in self._dirty:
            demo_id, points = self._trails[tool]
            step = max(1, len(points) // MAX_DEMO_POINTS)
            items.append(scene.demonstrations([(demo_id, np.array(points[::step]))], time_ns))
        self._dirty.clear()
        return items


class _Listener:
    """foxglove-sdk's server listener: a new subscription asks for the latched scene again."""

    def __init__(self, on_subscribe: Callable[[str], None]) -> None:
        self._on_subscribe = on_subscribe

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._on_subscribe(channel.topic)
