"""A second Zenoh session on the cell's robot keys: what a hostile or misconfigured client
publishes as robot state (issue 25), beside the real driver.

:class:`Spoofer` connects to the service like any client (loopback, scouting off), follows the
real driver's states (so a forged one can be plausible: the real position, the next sequence)
and publishes forged JointStates from a thread at a given rate until stopped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.node.config import ZenohSection
from skillcell.service.node.zenoh_config import client_config

Forge = Callable[[pb.JointState, int], pb.JointState]
"""(the real driver's latest state, the forged state's index) → the state to publish."""


class Spoofer:
    """Publishes forged JointStates on ``<prefix>/robot/state`` (use in a ``with`` block)."""

    def __init__(self, endpoint: str, keys: Keys) -> None:
        conf = client_config(ZenohSection(listen=[endpoint]), timeout_s=20)
        # A Zenoh client of the service, as the control process is: the service routes the
        # driver's states to it (a peer would need a listener on the driver to hear them).
        conf.insert_json5("mode", '"client"')
        self._session = zenoh.open(conf)
        # BLOCK: every forged state reaches the service (so that each can be counted there).
        self._publisher = self._session.declare_publisher(
            keys.robot_state,
            encoding=codec.encoding_for(pb.JointState),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self.real = pb.JointState()
        self._real_lock = threading.Lock()
        # REMOTE: not its own forged states back.
        self._subscriber = self._session.declare_subscriber(
            keys.robot_state, self._on_state, allowed_origin=zenoh.Locality.REMOTE
        )
        # Zenoh closes a link on which a BLOCK put waited beyond wait_before_close (5 s): what its
        # queue held and what is put until the client reconnects is lost, not delivered. Counted
        # so that "published" is known to be "delivered" only while no link closed.
        self.link_closures = 0
        self._transports = self._session.info.declare_transport_events_listener(self._on_transport)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.published = 0

    def _on_state(self, sample: zenoh.Sample) -> None:
        state = pb.JointState()
        state.ParseFromString(sample.payload.to_bytes())
        if state.driver_id == "sim":
            with self._real_lock:
                self.real = state

    def _on_transport(self, event: zenoh.TransportEvent) -> None:
        if event.kind == zenoh.SampleKind.DELETE:
            self.link_closures += 1

    def latest_real(self, timeout: float = 5.0) -> pb.JointState:
        """A copy of the real driver's latest state (waits for the first one)."""
        deadline = time.monotonic() + timeout
        while not self.real.q:
            if time.monotonic() > deadline:
                raise AssertionError("the spoofer hears no state of the real driver")
            time.sleep(0.01)
        with self._real_lock:
            copy = pb.JointState()
            copy.CopyFrom(self.real)
            return copy

    def start(self, forge: Forge, rate_hz: float) -> None:
        self._stop.clear()

        def publish() -> None:
            period, index = 1.0 / rate_hz, 0
            next_at = time.perf_counter()
            while not self._stop.is_set():
                state = forge(self.latest_real(), index)
                self._publisher.put(state.SerializeToString())
                self.published += 1
                index += 1
                next_at += period
                delay = next_at - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)

        self._thread = threading.Thread(target=publish, name="spoofer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def __enter__(self) -> Spoofer:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()
        self._transports.undeclare()
        self._subscriber.undeclare()
        self._publisher.undeclare()
        self._session.close()
