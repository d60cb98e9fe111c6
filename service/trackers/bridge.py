"""The tracker bridge: a motion-capture system's rigid bodies as TrackerSamples over Zenoh.

``motioncapture`` (libmotioncapture's Python binding: Vicon DataStream, OptiTrack NatNet,
Qualisys RT, VRPN, NOKOV and a mock, one API) decodes the system's stream. Each frame, each
configured body the frame holds becomes one ``TrackerSample`` on
``<prefix>/tracker/<tool>/pose``, mapped onto the tracker frame (:mod:`.frames`), published as
the frame arrives: at the system's frame rate.

- A body the frame lacks (the library leaves out an occluded or untracked body: Vicon's
  ``Occluded``, NatNet's tracking-valid flag, Qualisys' NaN) or gives with a non-finite pose,
  or with the bit-identical pose of the frame before (a system holding a lost body's last
  pose; ``repeated_poses = "keep"`` turns that off), is published as *nothing*: no stale pose,
  no interpolation. The recorder sees the interval and reports it as a
  gap of the demonstration, with its duration; the bridge counts the lost frames per body.
- Time stamps: motioncapture 1.1's Python binding exposes no frame time stamp (its C++
  ``timeStamp()`` and ``latency()`` are not bound), so a sample's time is the host clock at the
  frame's arrival (wall-clock time, advanced by the monotonic clock so it never steps back)
  minus the configured system latency.
- Status: every ``status_interval_s`` a ``ComponentStatus`` (rate, lost frames, jitter, the
  frame convention, the recording) on ``<prefix>/tracker/<bridge>/status``; the service's
  :class:`skillcell.service.trackers.monitor.TrackerMonitor` shows it in ``skillcell status``.
- Recording is driven like ``sim-tracker`` does (:mod:`skillcell.service.client.tracker_feed`):
  start, stop, discard, for every body's tool at once.

``waitForNextFrame`` releases the GIL but has no time-out: the frames are read on a daemon
thread, and the caller's thread stays free for signals, commands and status.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ServiceClient
from skillcell.service.client.tracker_feed import RecordingControl, declare_pose_publisher
from skillcell.service.trackers.settings import TrackerSettings
from skillcell.service.trackers.stats import FrameStats


class TrackerError(RuntimeError):
    """The tracking system cannot be reached or read (message for people)."""


class MotionCapture(Protocol):
    """What the bridge uses of ``motioncapture.MotionCapture``."""

    def waitForNextFrame(self) -> None: ...

    @property
    def rigidBodies(self) -> Mapping[str, Any]: ...


def connect(settings: TrackerSettings) -> MotionCapture:
    """Connect to the system (blocks until it answers: the library has no time-out)."""
    try:
        import motioncapture
    except ImportError as error:  # the trackers extra
        raise TrackerError(
            "the bridge needs motioncapture: pip install 'skillcell[trackers]'"
        ) from error
    try:
        return motioncapture.connect(settings.system, settings.connect_options())
    except RuntimeError as error:
        raise TrackerError(
            f"cannot connect to {settings.system} at {settings.host}: {error}"
        ) from error


def wall_clock() -> Callable[[], float]:
    """Unix time that follows the monotonic clock (no step back when NTP corrects the wall)."""
    wall0, mono0 = time.time(), time.monotonic()
    return lambda: wall0 + (time.monotonic() - mono0)


def frame_samples(
    bodies: Mapping[str, Any],
    settings: TrackerSettings,
    time_stamp: float,
    sequence: int,
    previous: dict[str, tuple[float, ...]] | None = None,
) -> tuple[list[pb.TrackerSample], tuple[str, ...]]:
    """The configured bodies of one frame as samples, and the tools the frame lacks.

    With ``previous`` (each tool's last raw pose, updated here), a pose bit-identical to the
    tool's previous one is taken as a system holding a lost body's last pose, and lacks too.
    """
    samples, missing = [], []
    for body in settings.bodies:
        found = bodies.get(body.name)
        if found is None:
            missing.append(body.tool)
            continue
        q = found.rotation
        raw_q = (float(q.x), float(q.y), float(q.z), float(q.w))
        raw_p = tuple(float(v) for v in found.position)
        if not all(map(math.isfinite, raw_p + raw_q)) or not any(raw_q):
            missing.append(body.tool)  # an invalid pose is a lost one, not a sample
            continue
        if previous is not None:
            raw = raw_p + raw_q
            if previous.get(body.tool) == raw:
                missing.append(body.tool)  # stale: no new measurement in this frame
                continue
            previous[body.tool] = raw
        (x, y, z), (qx, qy, qz, qw) = settings.frames.pose(raw_p, raw_q)
        samples.append(
            pb.TrackerSample(
                time=time_stamp,
                tool=body.tool,
                position=pb.Vector3(x=x, y=y, z=z),
                orientation=pb.Quaternion(x=qx, y=qy, z=qz, w=qw),
                sequence=sequence,
            )
        )
    return samples, tuple(missing)


class Bridge:
    """Reads ``source`` on a thread and publishes its bodies; drives recording.

    Use as ``with Bridge(...) as bridge:``; :meth:`start_recording` / :meth:`stop_recording` /
    :meth:`discard_recording` between, :meth:`publish_status` as often as wanted.
    """

    def __init__(
        self,
        client: ServiceClient,
        settings: TrackerSettings,
        source: MotionCapture,
        *,
        skill: str = "",
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.settings = settings
        self.client = client
        self._source = source
        self._clock = clock or wall_clock()
        self.stats = FrameStats(tuple(b.tool for b in settings.bodies), settings.rate_hz)
        self.controls = [RecordingControl(client, skill, b.tool) for b in settings.bodies]
        self._publishers = {b.tool: declare_pose_publisher(client, b.tool) for b in settings.bodies}
        self._status = client.session.declare_publisher(
            client.keys.tracker_status(settings.bridge),
            encoding=codec.encoding_for(pb.ComponentStatus),
        )
        self._token = client.session.liveliness().declare_token(
            client.keys.alive(f"tracker-{settings.bridge}")
        )
        self._stop = threading.Event()
        self._seen = threading.Event()  # a frame with every body arrived
        self._lock = threading.Lock()  # stats between the reader and the status
        self._publishing = threading.Lock()  # the pose publishers: the reader's until close()
        self.error = ""
        self._frames = 0  # frames read
        self._seen_at: dict[str, int] = {}  # per tool, the frame count when last published
        self._thread = threading.Thread(target=self._read, name="tracker-frames", daemon=True)

    def __enter__(self) -> Bridge:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the reader thread ------------------------------------------------------------------
    def _read(self) -> None:
        sequence = 0
        latency = self.settings.latency_s
        # Optical measurements never repeat to the bit; a repeat is a held (stale) pose. The
        # mock repeats by design, and a system set to a dead band may: repeats = "keep" there.
        previous: dict[str, tuple[float, ...]] | None = (
            {} if self.settings.repeated_poses == "lost" else None
        )
        try:
            while not self._stop.is_set():
                self._source.waitForNextFrame()
                arrival = time.monotonic()
                stamp = self._clock() - latency
                samples, missing = frame_samples(
                    self._source.rigidBodies, self.settings, stamp, sequence, previous
                )
                with self._publishing:  # close() undeclares the publishers under it
                    if self._stop.is_set():
                        return
                    for sample in samples:
                        self._publishers[sample.tool].put(sample.SerializeToString())
                for control in self.controls:
                    if control.tool not in missing:
                        control.note_published(stamp)
                        self._seen_at[control.tool] = sequence + 1
                self._frames = sequence + 1
                with self._lock:
                    self.stats.frame(arrival, missing)
                if not missing:
                    self._seen.set()
                sequence += 1
        except (RuntimeError, zenoh.ZError) as error:  # the library's, or a closed session
            if not self._stop.is_set():
                self.error = f"reading {self.settings.system} frames: {error}"
                self._stop.set()

    # --- the caller's side ------------------------------------------------------------------
    @property
    def failed(self) -> bool:
        return bool(self.error)

    def wait_for_bodies(self, timeout_s: float) -> bool:
        """True once a frame held every configured body (within ``timeout_s``)."""
        return self._seen.wait(timeout_s)

    @property
    def recording(self) -> bool:
        return any(control.recording for control in self.controls)

    def start_recording(self, note: str = "") -> list[pb.RecordReply]:
        return [control.start(note) for control in self.controls]

    def stop_recording(self) -> list[pb.RecordReply]:
        return [control.stop() for control in self.controls if control.recording]

    def discard_recording(self) -> list[pb.RecordReply]:
        return [control.discard() for control in self.controls if control.recording]

    def unseen_s(self) -> dict[str, float]:
        """Per recording tool whose body the last three frames or more lacked: how long ago it
        was last published. A body lost at the end of a demo is not a gap (no sample follows):
        the demo ends at its last pose, and the command says so."""
        now = self._clock() - self.settings.latency_s
        return {
            control.tool: now - control.last_time
            for control in self.controls
            if control.recording
            and control.tool in self._seen_at  # never seen: the reply says "incomplete"
            and self._frames - self._seen_at[control.tool] > 3
        }

    def status(self) -> pb.ComponentStatus:
        settings = self.settings
        with self._lock:
            details = self.stats.details(time.monotonic())
        details.update(
            system=settings.system,
            host=settings.host,
            frame=settings.frame,
            axes=settings.frames.axes,
            units=settings.frames.units,
            bodies=",".join(f"{b.name}={b.tool}" for b in settings.bodies),
            latency_ms=f"{settings.latency_s * 1e3:g}",
            latency_source="configured (motioncapture's Python binding reports none)",
            repeated_poses=settings.repeated_poses,
            time_stamps="host clock at frame arrival minus latency_ms",
            recording=",".join(c.tool for c in self.controls if c.recording) or "-",
        )
        if self.error:
            details["error"] = self.error
        return pb.ComponentStatus(name=f"tracker {settings.bridge}", details=details)

    def publish_status(self) -> None:
        self._status.put(self.status().SerializeToString())

    def wait(self, seconds: float, stop: threading.Event) -> bool:
        """Sleep ``seconds`` publishing the status; False if ``stop`` or a reader error came."""
        deadline = time.monotonic() + seconds
        while True:
            self.publish_status()
            if stop.is_set() or self.failed:
                return False
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return True
            stop.wait(min(remaining, self.settings.status_interval_s))

    def close(self) -> None:
        """Stop publishing (the reader thread ends with its next frame) and undeclare."""
        self._stop.set()
        self.publish_status()
        self._token.undeclare()
        self._status.undeclare()
        with self._publishing:  # not while the reader puts (zenoh objects are not shared)
            for publisher in self._publishers.values():
                publisher.undeclare()
        # A reader blocked in waitForNextFrame (a silent system) cannot be woken: it is a daemon
        # thread and holds nothing the process needs to exit.
        self._thread.join(timeout=2 * max(self.settings.status_interval_s, 0.1))
