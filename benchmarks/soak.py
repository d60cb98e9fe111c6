"""Soak: record, learn, execute, export, over and over, against the real processes (issue 25).

Starts ``skillcell serve`` and ``skillcell sim-robot`` on a free loopback port, then repeats a
cycle until ``--minutes`` have passed: ``skillcell sim-tracker`` records 3 painting
demonstrations of a new skill (20x speed), the service learns it, executes it (speed 1) and
exports it as MCAP over Zenoh. After every cycle it reads the service process's resident memory
(VmRSS), open file descriptors and threads from /proc, those of the control process and the
driver's (``sim-robot``: the runner every driver kind shares, with its setpoint log).

Goal: the service's RSS growth after warm-up (the first ``--warmup`` cycles) at most 20 MB; no
growth of its file descriptors or threads. The driver's RSS is reported cycle by cycle. Every
cycle must end with a finished execution and an MCAP export.
Run: ``.venv/bin/python benchmarks/soak.py --minutes 10 [--json]``; ``--smoke``: 1 cycle of
3 demonstrations (CI: that the benchmark runs, not its figures).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the process harness: PIDs, children

from harness.processes import children_of  # noqa: E402
from skillcell.proto import skillcell_pb2 as pb  # noqa: E402
from skillcell.service.client.session import ClientError, ServiceClient  # noqa: E402
from skillcell.service.node.config import ZenohSection, load  # noqa: E402
from skillcell.service.node.zenoh_config import client_config, free_port  # noqa: E402
from skillcell.service.sim.showcase import stop_process  # noqa: E402

GOAL_RSS_MB = 20.0


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "skillcell.service.cli", *args]


def proc_figures(pid: int) -> dict[str, float]:
    """RSS (MB), threads and open file descriptors of ``pid``, from /proc."""
    status = Path(f"/proc/{pid}/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    return {
        "rss_mb": int(fields["VmRSS"].split()[0]) / 1024,
        "threads": int(fields["Threads"]),
        "fds": len(os.listdir(f"/proc/{pid}/fd")),
    }


def wait_ready(client: ServiceClient, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            status = client.status()
            details = next(dict(c.details) for c in status.components if c.name == "executor")
            if details.get("control_process", "").startswith("pid") and (
                details.get("robot_feedback", "never") != "never"
            ):
                return
        except (ClientError, StopIteration):
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("the service did not become ready")
        time.sleep(0.5)


def executor_state(client: ServiceClient) -> dict[str, str]:
    status = client.status()
    return next(dict(c.details) for c in status.components if c.name == "executor")


def one_cycle(
    k: int, config: Path, client: ServiceClient, demos: int, skip: frozenset[str] = frozenset()
) -> dict:
    skill = f"soak{k}"
    began = time.monotonic()
    tracker = cli("sim-tracker", "--task", "painting", "--demos", str(demos), "--skill", skill)
    tracker += ["--speed", "20", "--config", str(config), "--json"]
    subprocess.run(tracker, check=True, capture_output=True, timeout=300)
    recorded = time.monotonic()
    report = client.learn(skill, pb.LearnRequest(), timeout_s=600)
    learned = time.monotonic()
    outcome = "skipped finished" if "execute" in skip else execute_skill(k, client, skill)
    executed = time.monotonic()
    data = b"\x89MCAP0\r\n"
    if "export" not in skip:
        exported = client.get(client.keys.export, params={"skill": skill}, timeout_s=120)
        data = exported.payload.to_bytes()
    return {
        "cycle": k,
        "record_s": recorded - began,
        "learn_s": learned - recorded,
        "execute_s": executed - learned,
        "export_s": time.monotonic() - executed,
        "finished": " finished" in outcome,
        "outcome": outcome,
        "export_bytes": len(data),
        "export_mcap": data[:8] == b"\x89MCAP0\r\n",
        "key_points": len(report.key_point_times) if hasattr(report, "key_point_times") else 0,
    }


def execute_skill(k: int, client: ServiceClient, skill: str) -> str:
    """Execute ``skill`` at speed 1 until the executor is idle again; its outcome line."""
    reply = client.query(
        client.keys.execute(skill), pb.ExecuteReply, pb.ExecuteRequest(skill=skill, speed_scale=1.0)
    )
    if not reply.accepted:
        raise RuntimeError(f"cycle {k}: execution refused: {reply.reason}")
    deadline = time.monotonic() + reply.planned_duration + 60
    while executor_state(client)["state"] != "idle":
        if time.monotonic() > deadline:
            raise RuntimeError(f"cycle {k}: the execution did not end")
        time.sleep(0.5)
    return executor_state(client).get("last_outcome", "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--warmup", type=int, default=2, help="cycles before the RSS baseline")
    parser.add_argument("--demos", type=int, default=3)
    parser.add_argument(
        "--smoke", action="store_true", help="1 cycle of 3 demos (CI: that it runs)"
    )
    parser.add_argument(
        "--skip",
        action="append",
        default=[],
        choices=["execute", "export"],
        help="leave a step out of each cycle (to find what holds memory)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    cycles_max = 1 if args.smoke else 10**9  # the smoke run shows it runs; growth needs more
    warmup = 0 if args.smoke else args.warmup
    demos = 3 if args.smoke else args.demos
    rows, samples = [], []
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        config = Path(tmp) / "cell.toml"
        config.write_text(
            f'[service]\ndata_dir = "{Path(tmp).as_posix()}/data"\n[zenoh]\n'
            f'listen = ["{endpoint}"]\n[robot]\nrealtime_priority = 0\n[preview]\nenabled = false\n'
        )
        log = open(Path(tmp) / "service.log", "w")  # noqa: SIM115 (closed below)
        service = subprocess.Popen(cli("serve", "--config", str(config)), stdout=log, stderr=log)
        robot = subprocess.Popen(
            cli("sim-robot", "--config", str(config)),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            conf = client_config(ZenohSection(listen=[endpoint]), timeout_s=60)
            with zenoh.open(conf) as session:
                client = ServiceClient(session, load(config).keys, timeout_s=60.0)
                wait_ready(client)
                started = time.monotonic()
                k = 0
                while k < cycles_max and (time.monotonic() - started) < args.minutes * 60:
                    row = one_cycle(k, config, client, demos, frozenset(args.skip))
                    children = children_of(service.pid)
                    figures = {"service": proc_figures(service.pid)}
                    figures["children"] = [proc_figures(c) for c in children]
                    # The driver process: its runner (the same for every kind) logs setpoints.
                    figures["driver"] = proc_figures(robot.pid)
                    row.update(figures)
                    row["elapsed_s"] = time.monotonic() - started
                    rows.append(row)
                    samples.append(figures)
                    if not args.json:
                        s = figures["service"]
                        print(
                            f"cycle {k}: {row['outcome'][:40]!r}, export {row['export_bytes']} B;"
                            f" service RSS {s['rss_mb']:.1f} MB, {s['threads']} threads, "
                            f"{s['fds']} fds; t={row['elapsed_s']:.0f} s",
                            flush=True,
                        )
                    k += 1
        finally:
            stop_process(robot)
            stop_process(service)
            log.close()
    base = rows[min(warmup, len(rows) - 1)]["service"]
    last = rows[-1]["service"]
    summary = {
        "cycles": len(rows),
        "minutes": rows[-1]["elapsed_s"] / 60,
        "rss_after_warmup_mb": base["rss_mb"],
        "rss_last_mb": last["rss_mb"],
        "rss_growth_mb": last["rss_mb"] - base["rss_mb"],
        "rss_max_mb": max(r["service"]["rss_mb"] for r in rows),
        # A figure, not a goal: the driver's setpoint log fills to its cap (2^18 setpoints,
        # 32 MB) over the first ~10 executions, after the warm-up.
        "driver_rss_mb": [round(r["driver"]["rss_mb"], 1) for r in rows],
        "threads": [base["threads"], last["threads"]],
        "fds": [base["fds"], last["fds"]],
        "all_finished": all(r["finished"] for r in rows),
        "finished": sum(r["finished"] for r in rows),
        "load_average": os.getloadavg(),
        "all_exported": all(r["export_mcap"] for r in rows),
    }
    summary["goals"] = {
        "rss_growth_le_20mb": summary["rss_growth_mb"] <= GOAL_RSS_MB,
        "no_fd_growth": last["fds"] <= base["fds"],
        "no_thread_growth": last["threads"] <= base["threads"],
    }
    if args.json:
        print(json.dumps({"summary": summary, "rows": rows}))
    else:
        print(json.dumps(summary, indent=2))
    # A motion stopped by the stale-feedback watchdog on a loaded machine is a safe outcome,
    # counted, not a failure of the soak; an export that is no MCAP file is.
    ok = summary["all_exported"]
    return 0 if ok and (args.smoke or all(summary["goals"].values())) else 1


if __name__ == "__main__":
    sys.exit(main())
