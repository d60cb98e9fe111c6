"""Process signal replay: executed switching points along the path, and the lead time.

A painting skill whose process signal is known exactly (the synthetic task's noise-free intended
path and spray trigger, :func:`skillcell.learning.process.demonstration_profile`) is stored, then
executed at nominal speed (speed scale 1) through the real processes on loopback: ``skillcell
serve`` (its control process publishes setpoints and the process commands on
``<prefix>/robot/io``) and ``skillcell sim-robot``, whose simulated gun acts ``--response`` ms
after a command arrives. Measured:

* per switch, where on the executed path (mm, forward kinematics of the setpoints sim-robot
  received, from the skill's first setpoint) the gun acted, minus where the skill intends it
  (mm along the trajectory);
* the lead on the executor's clock (the setpoint the switch belongs to minus the command's
  own time stamp, from a subscriber in this process) and at sim-robot (arrival to arrival).

Peer, same run: the same gun without lead compensation (``process_lead_ms = 0``): the switches
act one response time late along the path.

Goals (issue 13): every executed switch within 5 mm along the path of the intended one at
nominal speed, the lead respected within one control cycle (executor clock).

    python benchmarks/process_signal.py [--lead 40] [--response 40] [--json] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from skillcell.learning.skill import Skill
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.drivers.process_log import switching_errors
from skillcell.service.node.config import ZenohSection, load
from skillcell.service.node.zenoh_config import client_config, free_port
from skillcell.service.sim.intended import intended_skill
from skillcell.service.sim.showcase import stop_process
from skillcell.service.storage.store import Store

RATE_HZ = 500.0
ENDED = ("execution.finished", "execution.stopped", "execution.failed")


class Watch:
    """Setpoint times by sequence and the process commands, from this process's subscriber."""

    def __init__(self) -> None:
        self.setpoint_time: dict[int, float] = {}
        self.commands: list[pb.ProcessCommand] = []
        self.events: list[pb.Event] = []
        self.lock = threading.Lock()

    def on_setpoint(self, sample: zenoh.Sample) -> None:
        message = pb.JointSetpoint()
        message.ParseFromString(sample.payload.to_bytes())
        self.setpoint_time[message.sequence] = message.time

    def on_io(self, sample: zenoh.Sample) -> None:
        message = pb.ProcessCommand()
        message.ParseFromString(sample.payload.to_bytes())
        with self.lock:
            self.commands.append(message)

    def on_event(self, sample: zenoh.Sample) -> None:
        message = pb.Event()
        message.ParseFromString(sample.payload.to_bytes())
        with self.lock:
            self.events.append(message)


def run_scenario(skill: Skill, lead_ms: float, response_ms: float, tmp: Path) -> dict:
    data = tmp / f"data-{lead_ms:g}"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    store.store_skill("paint", skill, demo_ids=[], task="painting")
    store.close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp / f"cell-{lead_ms:g}.toml"
    config.write_text(
        f'[service]\ndata_dir = "{data.as_posix()}"\n'
        f'[zenoh]\nlisten = ["{endpoint}"]\nmulticast_scouting = false\n'
        f"[robot]\nspeed_scale = 1.0\ncontrol_rate_hz = {RATE_HZ}\n"
        f"process_lead_ms = {lead_ms}\n[preview]\nenabled = false\n"
    )
    import subprocess

    def start(*args: str, capture: bool = False) -> subprocess.Popen:
        log = (tmp / f"{args[0]}-{lead_ms:g}.log").open("w")
        return subprocess.Popen(
            [sys.executable, "-m", "skillcell.service.cli", *args],
            stdout=subprocess.PIPE if capture else log,
            stderr=log,
            text=True,
        )

    service = start("serve", "--config", str(config))
    robot = start(
        "sim-robot", "--config", str(config), "--json",
        "--process-response-ms", str(response_ms), capture=True,
    )  # fmt: skip
    watch = Watch()
    try:
        deadline = time.monotonic() + 90
        # The connect timeout waits for the service's listener.
        with zenoh.open(client_config(ZenohSection(listen=[endpoint]), timeout_s=60.0)) as session:
            keys = load(config).keys
            session.declare_subscriber(keys.robot_setpoint, watch.on_setpoint)
            session.declare_subscriber(keys.robot_io, watch.on_io)
            session.declare_subscriber(keys.events, watch.on_event)
            client = ServiceClient(session, keys, timeout_s=30.0)
            while True:
                try:
                    status = client.status()
                    details = next(
                        dict(c.details) for c in status.components if c.name == "executor"
                    )
                except (ClientError, StopIteration):
                    details = {}
                if (
                    details.get("control_process", "").startswith("pid")
                    and details.get("robot_feedback", "never") != "never"
                ):
                    break
                if time.monotonic() > deadline or service.poll() is not None:
                    raise RuntimeError(f"service not ready: {details}")
                time.sleep(0.3)
            time.sleep(1.0)
            for _ in range(10):  # a loaded machine may starve sim-robot's states a moment
                reply = client.query(
                    keys.execute("paint"),
                    pb.ExecuteReply,
                    pb.ExecuteRequest(skill="paint", speed_scale=1.0),
                )
                if reply.accepted or "robot state unknown" not in reply.reason:
                    break
                time.sleep(1.0)
            if not reply.accepted:
                raise RuntimeError(f"execution refused: {reply.reason}")
            end = time.monotonic() + reply.planned_duration + 60
            outcome = ""
            while not outcome and time.monotonic() < end:
                with watch.lock:
                    outcome = next((e.kind for e in watch.events if e.kind in ENDED), "")
                time.sleep(0.1)
            time.sleep(0.5)
        report_text = stop_process(robot)
    finally:
        if robot.poll() is None:
            stop_process(robot)
        stop_process(service)
    report = json.loads(report_text.strip().splitlines()[-1])
    executed = report["process_switches"]
    profile = skill.trajectory.process
    intended = [
        (bool(on), float(mm) * 1e3)
        for on, mm in zip(profile.switch_on, profile.switch_path, strict=True)
    ]
    errors = switching_errors(intended, executed)
    along = [e for e in executed if not e["reason"]]
    # A switch within the lead of the skill's first setpoint (the trigger pulled as the first
    # stroke begins) can only be led by what the start allows: counted apart.
    led = [c for c in watch.commands if not c.reason and c.sequence in watch.setpoint_time]
    full = [c for c in led if (c.sequence - c.skill_start_sequence) / RATE_HZ >= lead_ms / 1e3]
    executor_leads = [watch.setpoint_time[c.sequence] - c.time for c in full]
    arrival_leads = [e["lead_measured_s"] for e in along if e["lead_measured_s"] is not None]
    done = [e for e in errors if e is not None]
    return {
        "lead_ms": lead_ms,
        "response_ms": response_ms,
        "outcome": outcome,
        "planned_s": round(reply.planned_duration, 3),
        "intended_switches": len(intended),
        "executed_switches": len(done),
        "errors_mm": [None if e is None else round(e, 3) for e in errors],
        "max_abs_error_mm": round(max(map(abs, done)), 3) if done else None,
        "mean_abs_error_mm": round(float(np.mean(np.abs(done))), 3) if done else None,
        "executor_lead_ms": _range_ms(executor_leads),
        "switches_cut_by_the_start": len(led) - len(full),
        "arrival_lead_ms": _range_ms(arrival_leads),
        "off_on_stop_reasons": sorted({c.reason for c in watch.commands if c.reason}),
        "limit_violations": report["violations"],
    }


def _range_ms(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    v = np.asarray(values) * 1e3
    return {"n": int(v.size), "min": round(float(v.min()), 3), "max": round(float(v.max()), 3),
            "median": round(float(np.median(v)), 3)}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lead", type=float, default=40.0, help="process_lead_ms (default 40)")
    parser.add_argument("--response", type=float, default=40.0, help="sim gun response, ms")
    parser.add_argument("--smoke", action="store_true", help="the first 5 s of the path only")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    skill = intended_skill("painting", 500 if args.smoke else None)
    cycle_ms = 1e3 / RATE_HZ
    with tempfile.TemporaryDirectory(prefix="skillcell-process-") as tmp:
        rows = [run_scenario(skill, args.lead, args.response, Path(tmp))]
        if not args.smoke:  # the peer: the same gun, no lead compensation
            rows.append(run_scenario(skill, 0.0, args.response, Path(tmp)))
    product = rows[0]
    leads = product["executor_lead_ms"]
    goals = {
        "switches_within_5mm": product["max_abs_error_mm"] is not None
        and product["executed_switches"] == product["intended_switches"]
        and product["max_abs_error_mm"] <= 5.0,
        "lead_within_one_cycle": leads.get("n", 0) > 0
        and leads["max"] <= args.lead + cycle_ms + 1e-6
        and leads["min"] >= args.lead - cycle_ms - 1e-6,
    }
    result = {"rows": rows, "cycle_ms": cycle_ms, "goals": goals, "goals_met": all(goals.values())}
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for row in rows:
            print(
                f"lead {row['lead_ms']:g} ms, gun {row['response_ms']:g} ms: "
                f"{row['executed_switches']}/{row['intended_switches']} switches, |error| "
                f"mean {row['mean_abs_error_mm']} mm, max {row['max_abs_error_mm']} mm; lead "
                f"executor {row['executor_lead_ms']}, at sim-robot {row['arrival_lead_ms']}"
            )
        print(f"goals: {goals}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
