"""The ROS 2 bridge: a service component that speaks rmw_zenoh beside skillcell's own keys.

Off unless ``[ros2] enabled``. It is one ROS 2 node (liveliness tokens per
:mod:`.rmw_zenoh`) with two ``sensor_msgs/msg/JointState`` publishers, the executor's setpoints
(``<prefix>/robot/setpoint``) and the robot's executed states (``<prefix>/robot/state``), and one
``geometry_msgs/msg/PoseStamped`` subscription whose poses go to the recorder as
``TrackerSample`` on ``<prefix>/tracker/<pose_tool>/pose``: the path of every tracker sample, so
the recorder's validation applies unchanged (a NaN or a time going back is rejected and counted
there). A pose that is not rmw_zenoh's (no or a malformed attachment, bytes that are not a CDR
PoseStamped) is dropped with an error Event, rate-limited.

It only subscribes to keys that exist anyway and republishes, so the executor's control loop is
untouched. Every subscriber hands its samples to a Zenoh channel drained by one bridge thread
per stream: no Python runs on Zenoh's threads, which also route the setpoints to the robot
driver. The setpoint and state channels are rings (the bridge falling behind drops its oldest
samples; it never holds up the routing), the pose channel a FIFO like the recorder's. The 500 Hz
joint streams are thinned to ``max_rate_hz`` (100) per topic before any decoding: every bridged
JointState costs the service process ~85 us of Python and a Zenoh put, and at 1 kHz in all
the executions under test load were stopped for stale robot feedback more often (docs/ros2.md).
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.node.config import ConfigError, Ros2Section
from skillcell.service.node.events import RateLimiter
from skillcell.service.node.streams import Stream

if TYPE_CHECKING:
    from skillcell.service.node.context import ServiceContext

log = logging.getLogger("skillcell")

RING_CAPACITY = 256  # setpoints / states waiting for the bridge thread (0.5 s at 500 Hz)
FIFO_CAPACITY = 4096  # poses waiting for the bridge thread


@dataclass
class RosPublisher:
    """One rmw_zenoh publisher: its key, token, GID and sequence counter."""

    topic: str
    keyexpr: str
    token_key: str
    gid: bytes
    publisher: Any = None
    sequence: int = 0
    n_published: int = 0
    n_skipped: int = 0
    next_due: float = 0.0  # monotonic time before which samples are skipped (max_rate_hz)


class Ros2Bridge:
    """Component: the ROS 2 node of the cell over rmw_zenoh (``[ros2]``, docs/ros2.md)."""

    name = "ros2"

    def __init__(self) -> None:
        self.section: Ros2Section | None = None
        self.publishers: dict[str, RosPublisher] = {}
        self.tokens: list[str] = []
        self._zenoh_tokens: list[Any] = []
        self._streams: list[Stream] = []
        self._rate = RateLimiter(1.0)
        self.n_poses = 0
        self.n_poses_rejected = 0
        self.n_joint_errors = 0

    # --- life cycle -------------------------------------------------------------------------
    def start(self, ctx: ServiceContext) -> None:
        section = ctx.config.ros2
        if not section.enabled:
            return
        try:  # the ros2 extra: rosbags, xxhash
            messages = importlib.import_module("skillcell.service.ros2.messages")
            rmw_zenoh = importlib.import_module("skillcell.service.ros2.rmw_zenoh")
        except ImportError as exc:
            raise ConfigError(
                f"[ros2] enabled needs the ros2 extra (pip install 'skillcell[ros2]'): {exc}"
            ) from exc
        self.section = section
        self._ctx = ctx
        self._messages = messages
        self._rmw = rmw_zenoh
        self.node = rmw_zenoh.Node(
            domain_id=section.domain_id,
            session_id=str(ctx.session.info.zid()),
            node_id=0,
            name=section.node_name,
            namespace=section.namespace,
        )
        self.qos = rmw_zenoh.Qos(reliability=section.reliability, depth=section.depth)
        self.tokens.append(self.node.token())
        self._declare_joint_state_publishers()
        self._declare_pose_subscription()
        self._stream(
            ctx.keys.robot_setpoint,
            zenoh.handlers.RingChannel(RING_CAPACITY),
            self._on_setpoint,
            "ros2-setpoints",
        )
        self._stream(
            ctx.keys.robot_state,
            zenoh.handlers.RingChannel(RING_CAPACITY),
            self._on_state,
            "ros2-states",
        )
        self._stream(
            self.pose_keyexpr,
            zenoh.handlers.FifoChannel(FIFO_CAPACITY),
            self._on_pose,
            "ros2-poses",
        )
        liveliness = ctx.session.liveliness()
        self._zenoh_tokens = [liveliness.declare_token(t) for t in self.tokens]
        node = self.node
        ctx.events.info(
            self.name,
            "ros2.started",
            f"ROS 2 node {node.namespace or ''}/{node.name} on domain {node.domain_id}: "
            f"JointState on {self.publishers['setpoint'].topic} and "
            f"{self.publishers['state'].topic}, PoseStamped from {self.pose_topic}",
            node_token=self.tokens[0],
        )

    def _declare_joint_state_publishers(self) -> None:
        """The two ``sensor_msgs/msg/JointState`` publishers (setpoints, states), with their
        entity tokens (ids 1 and 2)."""
        section, messages, rmw_zenoh = self.section, self._messages, self._rmw
        joint_hash = messages.type_hash(messages.JOINT_STATE)
        reliability = (
            zenoh.Reliability.RELIABLE
            if section.reliability == "reliable"
            else zenoh.Reliability.BEST_EFFORT
        )
        for entity_id, (role, name) in enumerate(
            (("setpoint", section.setpoint_topic), ("state", section.state_topic)), start=1
        ):
            topic = rmw_zenoh.fully_qualified(section.namespace, name)
            token = self.node.entity_token(
                entity_id,
                rmw_zenoh.EntityKind.PUBLISHER,
                topic,
                messages.JOINT_STATE,
                joint_hash,
                self.qos,
            )
            keyexpr = rmw_zenoh.topic_keyexpr(
                section.domain_id, topic, messages.JOINT_STATE, joint_hash
            )
            entry = RosPublisher(topic, keyexpr, token, rmw_zenoh.entity_gid(token))
            # KEEP_LAST: a congested link drops (rmw_zenoh blocks only for KEEP_ALL).
            entry.publisher = self._ctx.declare_publisher(
                keyexpr,
                congestion_control=zenoh.CongestionControl.DROP,
                reliability=reliability,
            )
            self.publishers[role] = entry
            self.tokens.append(token)

    def _declare_pose_subscription(self) -> None:
        """The ``geometry_msgs/msg/PoseStamped`` subscription (entity id 3) and the tracker
        publisher its poses are recorded through."""
        section, messages, rmw_zenoh = self.section, self._messages, self._rmw
        pose_hash = messages.type_hash(messages.POSE_STAMPED)
        self.pose_topic = rmw_zenoh.fully_qualified(section.namespace, section.pose_topic)
        self.pose_keyexpr = rmw_zenoh.topic_keyexpr(
            section.domain_id, self.pose_topic, messages.POSE_STAMPED, pose_hash
        )
        self.tokens.append(
            self.node.entity_token(
                3,
                rmw_zenoh.EntityKind.SUBSCRIPTION,
                self.pose_topic,
                messages.POSE_STAMPED,
                pose_hash,
                self.qos,
            )
        )
        self._tracker = self._ctx.declare_publisher(
            self._ctx.keys.tracker_pose(section.pose_tool),
            encoding=codec.encoding_for(pb.TrackerSample),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def close(self) -> None:
        for token in self._zenoh_tokens:
            try:
                token.undeclare()
            except zenoh.ZError as exc:  # the session is closing
                log.debug("ros2 token undeclare: %s", exc)
        self._zenoh_tokens = []
        for stream in self._streams:
            try:
                stream.undeclare()  # ends the thread's recv()
            except zenoh.ZError as exc:
                log.debug("ros2 subscriber undeclare: %s", exc)
        self._streams = []

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        component = status.components.add(name=self.name)
        if self.section is None:
            component.details["enabled"] = "false"
            return
        component.details["enabled"] = "true"
        component.details["node"] = self.tokens[0]
        for role, entry in self.publishers.items():
            component.details[f"{role}_topic"] = entry.topic
            component.details[f"{role}_published"] = str(entry.n_published)
            component.details[f"{role}_skipped"] = str(entry.n_skipped)
        component.details["pose_topic"] = self.pose_topic
        component.details["poses_received"] = str(self.n_poses)
        component.details["poses_rejected"] = str(self.n_poses_rejected)
        component.details["joint_errors"] = str(self.n_joint_errors)

    # --- streams ----------------------------------------------------------------------------
    def _stream(
        self, key: str, channel: Any, handler: Callable[[zenoh.Sample], None], name: str
    ) -> None:
        """``handler`` on each sample, on a thread of its own (its failures: ros2.internal_error
        Events); the context undeclares it too, which is then a no-op."""
        self._streams.append(
            self._ctx.declare_subscriber(key, handler, source=self.name, channel=channel, name=name)
        )

    def _report(self, kind: str, message: str, **details: object) -> None:
        allowed, held = self._rate.allow(kind)
        if allowed:
            if held:
                details["not_reported"] = held
            self._ctx.events.error(self.name, kind, message, **details)

    # --- out: JointState --------------------------------------------------------------------
    def _on_setpoint(self, sample: zenoh.Sample) -> None:
        if self._due("setpoint"):
            message = self._parse(sample, pb.JointSetpoint)
            if message is not None:
                self._publish("setpoint", message.joint_names, message.q, message.qd)

    def _on_state(self, sample: zenoh.Sample) -> None:
        if self._due("state"):
            message = self._parse(sample, pb.JointState)
            if message is not None:
                self._publish("state", message.joint_names, message.q, message.qd)

    def _due(self, role: str) -> bool:
        """Whether this sample is republished (at most ``max_rate_hz`` per topic)."""
        assert self.section is not None
        entry = self.publishers[role]
        if self.section.max_rate_hz <= 0:
            return True
        now = time.monotonic()
        if now < entry.next_due:
            entry.n_skipped += 1
            return False
        entry.next_due = now + 1.0 / self.section.max_rate_hz  # never two within a period
        return True

    def _parse(self, sample: zenoh.Sample, message_type: type) -> Any:
        try:
            return codec.decode(sample.payload.to_bytes(), str(sample.encoding), message_type)
        except codec.CodecError as exc:
            self.n_joint_errors += 1
            self._report("ros2.bad_joint_message", str(exc), key=str(sample.key_expr))
            return None

    def _publish(self, role: str, names: Any, q: Any, qd: Any) -> None:
        assert self.section is not None
        entry = self.publishers[role]
        ros_names = self.section.joint_names or list(names)
        if len(ros_names) != len(q) or (len(qd) and len(qd) != len(q)):
            self.n_joint_errors += 1
            self._report(
                "ros2.joint_mismatch",
                f"{role}: {len(q)} positions, {len(qd)} velocities, {len(ros_names)} joint names "
                "(ros2.joint_names must name every joint, in the executor's order)",
            )
            return
        now = time.time_ns()
        entry.sequence += 1
        attachment = self._rmw.Attachment(entry.sequence, now, entry.gid).encode()
        payload = self._messages.joint_state_cdr(now, ros_names, list(q), list(qd))
        entry.publisher.put(payload, attachment=attachment)
        entry.n_published += 1

    # --- in: PoseStamped --------------------------------------------------------------------
    def _on_pose(self, sample: zenoh.Sample) -> None:
        assert self.section is not None
        self.n_poses += 1
        raw = sample.attachment
        try:
            if raw is None:
                raise self._rmw.ProtocolError(
                    "no attachment (rmw_zenoh sends one with every sample)"
                )
            attachment = self._rmw.Attachment.decode(raw.to_bytes())
            message = self._messages.tracker_sample(
                sample.payload.to_bytes(), self.section.pose_tool, attachment.sequence
            )
        except (self._rmw.ProtocolError, self._messages.MessageError) as exc:
            self.n_poses_rejected += 1
            self._report("ros2.bad_pose", f"{self.pose_topic}: {exc}", key=str(sample.key_expr))
            return
        payload, _ = codec.encode(message, codec.WireFormat.PROTOBUF)
        self._tracker.put(payload)
