"""Fleet queries through one router: ``skills list --cell '*'`` latency with 1, 5 and 20 cells.

One ``skillcell router`` process on loopback (scouting off) and N cells connected to it, each
its own process; a Zenoh client of the router (as ``skillcell skills list --cell '*' --router
EP`` opens) sends the one query on ``skillcell/*/skills`` and waits for every cell's SkillList.

What a cell is here: a *library cell*, the real service node (``service.node.Service``: session,
liveliness token, status queryable) with only its library component over a real SQLite store of
3 skills, in its own process: the path a fleet query takes in a full ``skillcell serve``, without
the recorder, learner worker, control process and robot model that 20 full cells would start on
2 cores. ``--serve`` adds a row with 3 full ``skillcell serve`` cells (no robot drivers).

Run: .venv/bin/python benchmarks/fleet_queries.py [--cells 1,5,20] [--queries 200] [--serve]
[--json] [--smoke]; ``--at EP --cells N`` times the queries through a router that runs already
(N cells), printing that one row as JSON (the network-fault tests use it on a delayed link).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the plant harness (tests/harness/plant.py)

from harness.plant import Plant, store_painting_skill  # noqa: E402
from skillcell.proto import skillcell_pb2 as pb  # noqa: E402
from skillcell.proto.keys import Keys  # noqa: E402
from skillcell.service.client.session import ClientError, ServiceClient  # noqa: E402
from skillcell.service.node.config import ZenohSection  # noqa: E402
from skillcell.service.node.zenoh_config import free_port, worker_config  # noqa: E402
from skillcell.service.storage.store import Store  # noqa: E402

SKILLS_PER_CELL = 3
WARMUP_QUERIES = 5


def library_cell_main(config_path: str) -> int:
    """A cell process: the service node with the library component only."""
    from skillcell.service.library.component import Library
    from skillcell.service.node import config as config_module
    from skillcell.service.node.service import Service

    service = Service(config_module.load(config_path), factories=[Library])
    service.install_signal_handlers()
    return service.run(ready=lambda ctx: print("ready", flush=True))


def start_library_cells(plant: Plant, n: int) -> None:
    for i in range(n):
        name = f"bench{i:02d}"
        folder = plant.root / name
        (folder / "data").mkdir(parents=True)
        store = Store(folder / "data" / "skillcell.sqlite")
        for k in range(SKILLS_PER_CELL):
            store_painting_skill(store, f"skill{k}", n_samples=100)
        store.close()
        config = folder / "cell.toml"
        config.write_text(
            f'[service]\ncell = "{name}"\ndata_dir = "{(folder / "data").as_posix()}"\n'
            f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
            f'connect = ["{plant.router_endpoint}"]\nmulticast_scouting = false\n'
            "[robot]\nrealtime_priority = 0\n[preview]\nenabled = false\n"
        )
        plant.group.start(
            [sys.executable, str(Path(__file__).resolve()), "--library-cell", str(config)],
            folder / "cell.log",
        )


def measure(endpoint: str, n_cells: int, queries: int, timeout_s: float = 120.0) -> dict:
    """Wait until every cell answers, then time ``queries`` fleet queries."""
    conf = worker_config(ZenohSection(listen=[endpoint]), timeout_s=20.0)
    with zenoh.open(conf) as session:
        client = ServiceClient(session, Keys.for_cell("bench00"), timeout_s=10.0)
        deadline = time.monotonic() + timeout_s
        began = time.monotonic()
        while True:
            replies = client.query_cells("skills", pb.SkillList)
            ok = [r for r in replies.values() if isinstance(r, pb.SkillList)]
            if len(ok) >= n_cells:
                break
            if time.monotonic() > deadline:
                raise SystemExit(f"only {len(ok)} of {n_cells} cells answer after {timeout_s} s")
            time.sleep(0.2)
        ready_s = time.monotonic() - began
        for _ in range(WARMUP_QUERIES):  # routes and links settle after the first answers
            client.query_cells("skills", pb.SkillList)
        latencies, complete = [], 0
        for _ in range(queries):
            t0 = time.perf_counter()
            replies = client.query_cells("skills", pb.SkillList)
            latencies.append(time.perf_counter() - t0)
            answered = [r for r in replies.values() if not isinstance(r, ClientError)]
            complete += len(answered) == n_cells and all(len(r.skills) >= 1 for r in answered)
    ms = np.array(latencies) * 1e3
    return {
        "cells": n_cells,
        "queries": queries,
        "complete": complete,
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
        "max_ms": round(float(ms.max()), 3),
        "ready_s": round(ready_s, 2),
    }


def run_rows(counts: list[int], queries: int, serve: bool) -> list[dict]:
    rows = []
    for n in counts:
        with tempfile.TemporaryDirectory(prefix="fleet-bench-") as tmp:
            plant = Plant(Path(tmp))
            try:
                plant.start_router()
                start_library_cells(plant, n)
                row = measure(plant.router_endpoint, n, queries)
            finally:
                plant.close()
        row["cell_kind"] = "library"
        rows.append(row)
        print(f"{n} cells: p50 {row['p50_ms']} ms p99 {row['p99_ms']} ms", file=sys.stderr)
    if serve:
        with tempfile.TemporaryDirectory(prefix="fleet-bench-") as tmp:
            plant = Plant(Path(tmp))
            try:
                plant.start_router()
                for i in range(3):
                    plant.add_cell(f"bench{i:02d}", skills=("paint",), robot=False)
                row = measure(plant.router_endpoint, 3, queries, timeout_s=180.0)
            finally:
                plant.close()
        row["cell_kind"] = "serve"
        rows.append(row)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", default="1,5,20", help="cell counts (default 1,5,20)")
    parser.add_argument("--queries", type=int, default=200, help="queries per count")
    parser.add_argument("--serve", action="store_true", help="add 3 full `serve` cells")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--smoke", action="store_true", help="1 and 2 cells, 10 queries")
    parser.add_argument("--library-cell", metavar="CONFIG", help=argparse.SUPPRESS)
    parser.add_argument(
        "--at", metavar="EP", help="time queries through this running router (one count: --cells)"
    )
    args = parser.parse_args()
    if args.library_cell:
        return library_cell_main(args.library_cell)
    if args.at:
        if "," in args.cells:
            parser.error("--at takes one cell count: --cells N")
        row = measure(args.at, int(args.cells), args.queries)
        print(json.dumps(row))
        return 0 if row["complete"] == row["queries"] else 1
    counts = [1, 2] if args.smoke else [int(c) for c in args.cells.split(",")]
    queries = 10 if args.smoke else args.queries
    rows = run_rows(counts, queries, serve=args.serve and not args.smoke)
    library = [r for r in rows if r["cell_kind"] == "library"]
    growth = (
        round((library[-1]["p50_ms"] - library[0]["p50_ms"]) / (counts[-1] - counts[0]), 3)
        if len(library) > 1
        else 0.0
    )
    figures = {"rows": rows, "p50_ms_per_extra_cell": growth, "skills_per_cell": SKILLS_PER_CELL}
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for row in rows:
            print(
                f"{row['cells']:>3} {row['cell_kind']} cells: p50 {row['p50_ms']:.2f} ms, "
                f"p99 {row['p99_ms']:.2f} ms, max {row['max_ms']:.2f} ms, "
                f"{row['complete']}/{row['queries']} complete"
            )
        print(f"p50 growth {growth:.3f} ms per extra cell")
    return 0 if all(r["complete"] == r["queries"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
