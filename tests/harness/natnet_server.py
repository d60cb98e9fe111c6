"""The server side of OptiTrack's NatNet 3.0 over UDP on 127.0.0.1, as little as a client needs.

Built from the published NatNet packet layout (NatNet SDK 3.x, PacketClient sample: message
ids, the sServerDescription reply, the data-description and frame-of-mocap-data packets), not
from any client's parser, so that what decodes our frames in the tests is libmotioncapture's
own NatNet client (``motioncapture.connect("optitrack", ...)``). What it does:

- command port (UDP, 127.0.0.1, a free port): ``NAT_CONNECT`` (0) → ``NAT_SERVERINFO`` (1):
  application name, version, NatNet version 3.0.0.0, a high-resolution clock frequency, the
  data port, unicast; ``NAT_REQUEST_MODELDEF`` (4) → ``NAT_MODELDEF`` (5): one rigid-body
  description (type 1: name, id, parent -1, zero offset, no markers) per body;
- data: ``NAT_FRAMEOFDATA`` (7) datagrams to 127.0.0.1:<data port>: no marker sets, no
  unlabeled markers, the rigid bodies (id, position, orientation x y z w, mean marker error,
  params with bit 0 "tracking valid"), no skeletons, labeled markers, force plates or devices,
  timecode, timestamp (double), the three high-resolution stamps (camera mid-exposure, data
  received, transmit) and the frame params, then the end-of-data tag.

Multicast, the NatNet 4 byte counts, skeletons and markers are not served.
"""

from __future__ import annotations

import socket
import struct
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST_MODELDEF, NAT_MODELDEF, NAT_FRAMEOFDATA = 0, 1, 4, 5, 7
NATNET_VERSION = (3, 0, 0, 0)
CLOCK_HZ = 10_000_000  # ticks per second of the high-resolution stamps


@dataclass(frozen=True)
class BodyPose:
    """One rigid body in one frame: the server's frame (Motive's Y up), metres."""

    body_id: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    tracked: bool = True


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _packet(message_id: int, body: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(body)) + body


def server_info(data_port: int) -> bytes:
    name = b"skillcell test server".ljust(256, b"\0")
    body = name + bytes((1, 0, 0, 0)) + bytes(NATNET_VERSION)
    body += struct.pack("<QHB4s", CLOCK_HZ, data_port, 0, bytes(4))
    return _packet(NAT_SERVERINFO, body)


def model_definitions(bodies: dict[int, str]) -> bytes:
    body = struct.pack("<i", len(bodies))
    for body_id, name in bodies.items():
        body += struct.pack("<i", 1) + name.encode() + b"\0"
        body += struct.pack("<ii3fi", body_id, -1, 0.0, 0.0, 0.0, 0)  # no markers
    return _packet(NAT_MODELDEF, body)


def frame_of_data(frame_number: int, poses: Sequence[BodyPose], timestamp: float) -> bytes:
    body = struct.pack("<iii", frame_number, 0, 0)  # frame, marker sets, unlabeled markers
    body += struct.pack("<i", len(poses))
    for pose in poses:
        body += struct.pack("<i3f4ffh", pose.body_id, *pose.position, *pose.orientation, 0.0,
                            1 if pose.tracked else 0)  # fmt: skip
    body += struct.pack("<iiii", 0, 0, 0, 0)  # skeletons, labeled markers, force plates, devices
    ticks = int(timestamp * CLOCK_HZ)
    body += struct.pack("<IId", 0, 0, timestamp)
    body += struct.pack("<QQQ", ticks, ticks + 20_000, ticks + 30_000)  # 2 ms, then 1 ms
    body += struct.pack("<hi", 0, 0)  # frame params, end of data
    return _packet(NAT_FRAMEOFDATA, body)


class NatNetServer:
    """The command port answered on a thread, frames sent on request.

    Run it in a process of its own (:func:`main`): libmotioncapture's ``connect`` holds the GIL
    while it waits for the server's replies, so a server thread in the client's process would
    never answer.
    """

    def __init__(self, bodies: dict[int, str]) -> None:
        self.bodies = bodies
        self.data_port = free_udp_port()
        self._command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._command.bind(("127.0.0.1", 0))
        self._command.settimeout(0.1)
        self.command_port = self._command.getsockname()[1]
        self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self.connected = threading.Event()  # the model definitions were asked for
        self.requests: list[int] = []  # the command ids received, in order
        self._thread = threading.Thread(target=self._serve, name="natnet-command", daemon=True)

    def __enter__(self) -> NatNetServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._command.close()
        self._data.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                request, client = self._command.recvfrom(2048)
            except TimeoutError:
                continue
            if len(request) < 4:
                continue
            (message_id,) = struct.unpack_from("<H", request)
            self.requests.append(message_id)
            if message_id == NAT_CONNECT:
                self._command.sendto(server_info(self.data_port), client)
            elif message_id == NAT_REQUEST_MODELDEF:
                self._command.sendto(model_definitions(self.bodies), client)
                self.connected.set()

    def send(self, frame_number: int, poses: Sequence[BodyPose], timestamp: float) -> None:
        packet = frame_of_data(frame_number, poses, timestamp)
        self._data.sendto(packet, ("127.0.0.1", self.data_port))

    def stream(
        self, frames: Iterable[Sequence[BodyPose]], rate_hz: float, first_frame: int = 0
    ) -> int:
        """Send the frames paced at ``rate_hz`` (timestamps at the same rate); the next number."""
        period = 1.0 / rate_hz
        start = time.monotonic()
        number = first_frame
        for i, poses in enumerate(frames):
            delay = start + i * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.send(number, poses, number * period)
            number += 1
        return number


def frames_of(data: dict[str, np.ndarray]) -> list[list[BodyPose]]:
    """Frames from arrays ``ids`` (b,), ``positions`` (n, b, 3), ``orientations`` (n, b, 4)
    and ``tracked`` (n, b)."""
    ids = [int(i) for i in data["ids"]]
    positions, orientations, tracked = data["positions"], data["orientations"], data["tracked"]
    return [
        [
            BodyPose(ids[b], tuple(positions[f, b]), tuple(orientations[f, b]), bool(tracked[f, b]))
            for b in range(len(ids))
        ]
        for f in range(positions.shape[0])
    ]


def main() -> None:
    """``python natnet_server.py ID=NAME ...``: prints ``ports COMMAND DATA``, then reads lines
    ``stream FILE.npz RATE_HZ`` (answered ``done N`` once sent) and ``quit``."""
    bodies = {int(i): name for i, _, name in (arg.partition("=") for arg in sys.argv[1:])}
    with NatNetServer(bodies) as server:
        print(f"ports {server.command_port} {server.data_port}", flush=True)
        number = 0
        for line in sys.stdin:
            words = line.split()
            if not words or words[0] == "quit":
                break
            if words[0] == "stream":
                with np.load(words[1]) as data:
                    frames = frames_of(dict(data))
                number = server.stream(frames, float(words[2]), number)
                print(f"done {number}", flush=True)


if __name__ == "__main__":
    main()
