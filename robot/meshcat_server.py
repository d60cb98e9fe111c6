"""meshcat's web/ZMQ bridge bound to one address (meshcat itself listens on every interface).

``meshcat.servers.zmqserver`` binds its ZMQ socket to 127.0.0.1 but starts the tornado web server
with ``app.listen(port)``, i.e. on all interfaces. This launcher runs the same bridge with the web
server bound to ``--host`` (default 127.0.0.1) and prints the same two lines meshcat's launcher
prints (``zmq_url=...``, ``web_url=...``), so the preview can start it as a subprocess:

    python -m skillcell.robot.meshcat_server [--host 127.0.0.1] [--port 7000] [--zmq-port 6000]
        [--parent-pid PID]

With ``--parent-pid`` it exits when that process is gone: a service killed with SIGKILL cannot
close its :class:`~skillcell.robot.preview.Preview`, and the server (in its own session) was
left running, parented to init, holding its port.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time

from meshcat.servers.zmqserver import ZMQWebSocketBridge


class BoundBridge(ZMQWebSocketBridge):
    """The meshcat bridge, its web server listening on ``self.host`` only."""

    def make_app(self):  # type: ignore[no-untyped-def]
        app = super().make_app()
        listen = app.listen
        host = self.host

        def bound_listen(port: int, **kwargs: object):  # type: ignore[no-untyped-def]
            return listen(port, address=host, **kwargs)

        app.listen = bound_listen  # type: ignore[method-assign]
        return app


def exit_with_parent(parent_pid: int, interval_s: float = 0.2) -> threading.Thread:
    """Exit this process as soon as ``parent_pid`` is no longer its parent."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(interval_s)
        os._exit(0)

    thread = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    thread.start()
    return thread


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on")
    parser.add_argument("--port", type=int, default=None, help="web port (default: 7000 or next)")
    parser.add_argument("--zmq-port", type=int, default=None, help="ZMQ port (default: 6000+)")
    parser.add_argument("--parent-pid", type=int, default=None, help="exit when it is gone")
    args = parser.parse_args(argv)
    if args.parent_pid is not None:
        exit_with_parent(args.parent_pid)
    zmq_url = None if args.zmq_port is None else f"tcp://{args.host}:{args.zmq_port}"
    bridge = BoundBridge(zmq_url=zmq_url, host=args.host, port=args.port)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    with contextlib.suppress(KeyboardInterrupt):
        bridge.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
