"""Overload of one service over real Zenoh on loopback: streams, queries and learn requests at once.

``skillcell serve`` as its own process; this process streams ``--tools`` tools at 100 Hz for
``--seconds`` (one demo each), runs ``--query-threads`` threads of back-to-back queries (status,
skill list, a skill with its trajectory) and sends ``--learn-requests`` learn requests at the
start (one learns, the rest must be refused BUSY). Prints samples/s recorded and samples lost,
queries answered and failed with p50/p99/max latency, the learn outcomes, and whether the service
is alive. Same machinery as ``tests/reliability/test_reliability_load.py``
(``tests/reliability/_support.py:run_load``).

Run: /work/venv/bin/python benchmarks/load.py [--tools 100] [--seconds 10] [--query-threads 8]
     [--learn-requests 4] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "reliability"))

from _support import run_load  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tools", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--query-threads", type=int, default=8)
    parser.add_argument("--learn-requests", type=int, default=4)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="skillcell-load-") as tmp:
        figures = run_load(
            Path(tmp),
            tools=args.tools,
            seconds=args.seconds,
            query_threads=args.query_threads,
            learn_requests=args.learn_requests,
        )
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:>22}: {value}")
    held = figures["lost"] == 0 and figures["query_failures"] == 0 and figures["service_alive"]
    print("load held" if held else "load NOT held")
    return 0 if held else 1


if __name__ == "__main__":
    raise SystemExit(main())
