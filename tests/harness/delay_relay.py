"""A delaying TCP relay: every chunk waits ``delay ± jitter`` (uniform) before it is forwarded.

This kernel has no ``netem`` qdisc, so the network-fault tests put this relay between two network
namespaces: it listens in one (``--listen HOST:PORT``) and connects, per accepted connection, to
the other side (``--target HOST:PORT``) over the veth link. Order is kept per direction (a chunk is
never released before the one ahead of it), so the jitter shows as delay variation, not as
reordering, as TCP itself would deliver it. On SIGTERM it prints its counts as one JSON line.

Run: python tests/harness/delay_relay.py --listen 127.0.0.1:7500 --target 10.0.0.1:7447
--delay-ms 5 --jitter-ms 2
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import signal
import sys
import time


class Stats:
    def __init__(self) -> None:
        self.connections = 0
        self.chunks = 0
        self.bytes = 0
        self.delays: list[float] = []


async def pump(
    reader: asyncio.StreamReader,
    writer: asyncio.StreamWriter,
    delay_s: float,
    jitter_s: float,
    stats: Stats,
    rng: random.Random,
) -> None:
    queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

    async def release() -> None:
        while True:
            due, data = await queue.get()
            if not data:
                break
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
        writer.close()

    releaser = asyncio.create_task(release())
    last_due = 0.0
    while True:
        data = await reader.read(65536)
        now = time.monotonic()
        delay = max(0.0, delay_s + rng.uniform(-jitter_s, jitter_s))
        due = max(last_due, now + delay)
        last_due = due
        if data:
            stats.chunks += 1
            stats.bytes += len(data)
            stats.delays.append(due - now)
        await queue.put((due, data))
        if not data:
            break
    await releaser


async def main_async(args: argparse.Namespace) -> None:
    stats = Stats()
    rng = random.Random(args.seed)
    host, port = args.listen.rsplit(":", 1)
    target_host, target_port = args.target.rsplit(":", 1)
    delay_s, jitter_s = args.delay_ms / 1e3, args.jitter_ms / 1e3

    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        stats.connections += 1
        try:
            up_reader, up_writer = await asyncio.open_connection(target_host, int(target_port))
        except OSError as error:
            print(f"delay_relay: cannot reach {args.target}: {error}", file=sys.stderr, flush=True)
            writer.close()
            return
        await asyncio.gather(
            pump(reader, up_writer, delay_s, jitter_s, stats, rng),
            pump(up_reader, writer, delay_s, jitter_s, stats, rng),
            return_exceptions=True,
        )

    server = await asyncio.start_server(on_client, host, int(port))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for number in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(number, stop.set)
    print(f"delay_relay: {args.listen} -> {args.target}", file=sys.stderr, flush=True)
    async with server:
        await stop.wait()
    delays = sorted(stats.delays) or [0.0]
    print(
        json.dumps(
            {
                "connections": stats.connections,
                "chunks": stats.chunks,
                "bytes": stats.bytes,
                "delay_ms_mean": 1e3 * sum(delays) / len(delays),
                "delay_ms_min": 1e3 * delays[0],
                "delay_ms_max": 1e3 * delays[-1],
            }
        ),
        flush=True,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--listen", required=True, metavar="HOST:PORT")
    parser.add_argument("--target", required=True, metavar="HOST:PORT")
    parser.add_argument("--delay-ms", type=float, default=5.0)
    parser.add_argument("--jitter-ms", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=0)
    asyncio.run(main_async(parser.parse_args()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
