"""A subscriber whose Python handler never holds up Zenoh's receiving thread.

zenoh-python runs a Python callback on a thread of its own, fed by a *blocking* FIFO of 256
samples. When the interpreter is busy elsewhere (exports, a flood of queries, a traceback being
formatted), that FIFO fills and Zenoh's receiving thread for the link waits for it, and with it
every other delivery of the same samples. In the service that is the routing of the driver's
states on to the control process and of the control process's setpoints on to the driver: with
the interpreter held for 2 s, the control process heard no state for 1.5 s
(tests/integration/test_integration_feedback_path.py), and the long hostile run's export flood
stalled a spoofer's link until Zenoh closed it.

:class:`Stream` takes the samples from a ring channel instead, on a thread of ours: Zenoh never
waits for it; past ``capacity`` unread samples the oldest are overwritten. A stream that must
not lose anything (the tracker's poses of a recording) passes a FIFO channel and accepts the
back-pressure on its own publishers' links.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

log = logging.getLogger("skillcell")

RING_CAPACITY = 4096
"""Samples a stream holds for its thread: 8 s of robot states at 500 Hz, 2 s at 2 kHz."""

SampleHandler = Callable[[zenoh.Sample], None]


class Stream:
    """A subscriber on ``key`` and the thread that hands each sample to ``handler``.

    Parameters
    ----------
    session : zenoh.Session
    key : str
        The key expression subscribed to.
    handler : callable
        Called with each sample on the stream's thread. An exception is logged with its
        traceback and passed to ``on_error``; the next sample is handled as usual.
    name : str
        The thread's name (``py-spy dump`` and tracebacks show it).
    channel : zenoh handler, optional
        Default: a ``RingChannel(RING_CAPACITY)``; a ``FifoChannel`` for back-pressure.
    on_error : callable, optional
        Called with the handler's exception (after it was logged), e.g. to publish an Event.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        handler: SampleHandler,
        *,
        name: str,
        channel: Any = None,
        on_error: Callable[[Exception], None] | None = None,
    ) -> None:
        self.name = name
        self._handler = handler
        self._on_error = on_error
        channel = zenoh.handlers.RingChannel(RING_CAPACITY) if channel is None else channel
        self.subscriber = session.declare_subscriber(key, channel)
        self._thread = threading.Thread(target=self._pump, name=name, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        # recv() on the channel, not on the subscriber: undeclare() comes from another thread,
        # which a blocked subscriber.recv() would refuse ("Already borrowed").
        channel = self.subscriber.handler
        while True:
            try:
                sample = channel.recv()
            except zenoh.ZError:  # undeclared: the channel is closed
                return
            try:
                self._handler(sample)
            except Exception as error:  # one bad sample must not end the stream
                log.exception("stream %s: handling a sample failed", self.name)
                if self._on_error is not None:
                    self._on_error(error)

    def undeclare(self) -> None:
        """Undeclare the subscriber; the thread ends after the sample it is handling."""
        self.subscriber.undeclare()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)
