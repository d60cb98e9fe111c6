"""meshcat's web/ZMQ bridge bound to one address (meshcat itself listens on every interface).

``meshcat.servers.zmqserver`` binds its ZMQ socket to 127.0.0.1 but starts the tornado web server
with ``app.listen(port)``, i.e. on all interfaces. This launcher runs the same bridge with the web
server bound to ``--host`` (default 127.0.0.1) and prints the same two lines meshcat's launcher
prints (``zmq_url=...``, ``web_url=...``), so the preview can start it as a subprocess:

    python -m skillcell.robot.meshcat_server [--host 127.0.0.1] [--port 7000] [--zmq-port 6000]
"""

from __future__ import annotations

import argparse
import contextlib
import sys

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on")
    parser.add_argument("--port", type=int, default=None, help="web port (default: 7000 or next)")
    parser.add_argument("--zmq-port", type=int, default=None, help="ZMQ port (default: 6000+)")
    args = parser.parse_args(argv)
    zmq_url = None if args.zmq_port is None else f"tcp://{args.host}:{args.zmq_port}"
    bridge = BoundBridge(zmq_url=zmq_url, host=args.host, port=args.port)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    with contextlib.suppress(KeyboardInterrupt):
        bridge.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
