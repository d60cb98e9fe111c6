"""A plant through a router: three cells (``skillcell serve`` + ``sim-robot`` each), fleet-wide
queries, a skill copied to a cell with another calibration and executed there, and a copy
refused by a cell that cannot reach it. Loopback only, scouting off, every process ended by PID.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from harness.plant import Plant
from harness.processes import poll_until, skillcell_argv

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    opened = Plant(tmp_path_factory.mktemp("fleet"))
    try:
        opened.start_router()
        opened.add_cell("cellA", skills=("paint",))
        # cellB: the tracker (and so the workpiece) 6 cm off and 4 cm higher than cellA's.
        opened.add_cell("cellB", calibration=(0.40, 0.06, -0.21))
        # cellC: its workpiece placed 1.5 m away from the robot, out of reach.
        opened.add_cell("cellC", calibration=(1.90, 0.0, -0.25), robot=False)
        opened.wait_ready(robots=False)
        opened.wait_ready(timeout=120)
        yield opened
    finally:
        opened.close()


def test_status_lists_every_cell_alive_and_idle(plant: Plant) -> None:
    status = plant.client_json("status", "--cell", "*")
    cells = {c["cell"]: c for c in status["cells"]}
    assert sorted(cells) == ["cellA", "cellB", "cellC"]
    assert all(c["alive"] for c in cells.values())
    assert all(c["activity"] == "idle" for c in cells.values()), cells
    assert status["errors"] == {}
    text = plant.client("status", "--cell", "*")
    assert text.returncode == 0, text.stderr
    assert sum(line.startswith("cell") for line in text.stdout.splitlines()) == 3


def test_skills_list_fleet_wide_names_each_cell(plant: Plant) -> None:
    listing = plant.client_json("skills", "list", "--cell", "*")
    by_cell = {c["cell"]: [s["name"] for s in c.get("skills", [])] for c in listing["cells"]}
    assert by_cell["cellA"] == ["paint"]
    assert by_cell["cellB"] == [] and by_cell["cellC"] == []
    # A command that cannot take every cell says so.
    refused = plant.client("skills", "show", "paint", "--cell", "*")
    assert refused.returncode == 2 and "--cell '*'" in refused.stderr


def test_copy_to_another_calibration_and_execute_there(plant: Plant) -> None:
    copied = plant.client_json("skills", "copy", "paint", "--from", "cellA", "--to", "cellB")
    assert copied["accepted"] is True, copied
    assert copied["version"] == 1
    shown = plant.client_json("skills", "show", "paint", "--cell", "cellB")
    provenance = shown["provenance"]
    assert provenance["source_cell"] == "cellA" and provenance["source_version"] == 1
    assert shown["summary"]["copied_from"] == "cellA v1"
    # The report and key points travelled with the trajectory.
    source = plant.client_json("skills", "show", "paint", "--cell", "cellA", "--trajectory")
    target = plant.client_json("skills", "show", "paint", "--cell", "cellB", "--trajectory")
    assert target["trajectory"]["positions"] == source["trajectory"]["positions"]
    assert target["keypoints"] == source["keypoints"]
    assert target["report"]["crf"] == source["report"]["crf"]
    assert target["summary"]["demo_ids"] == source["summary"]["demo_ids"]
    listing = plant.client_json("skills", "list", "--cell", "*")
    by_cell = {c["cell"]: c.get("skills", []) for c in listing["cells"]}
    assert [s.get("copied_from", "") for s in by_cell["cellB"]] == ["cellA v1"]
    text = plant.client("skills", "show", "paint", "--cell", "cellB")
    assert "copied" in text.stdout and "from cell cellA: paint v1" in text.stdout, text.stdout

    executed = plant.client_json("execute", "paint", "--cell", "cellB", "--wait", timeout=120)
    assert executed["reply"]["accepted"] is True, executed
    assert executed["outcome"]["kind"] == "execution.finished", executed
    robot = plant.cells["cellB"].robot
    assert robot is not None
    os.kill(robot.pid, signal.SIGTERM)
    robot.wait(timeout=20)
    report = json.loads((plant.root / "cellB" / "robot.log").read_text().strip().splitlines()[-1])
    assert report["setpoints"] > 100 and report["violations"] == 0, report


def test_copy_refused_where_the_workpiece_is_out_of_reach(plant: Plant) -> None:
    out = plant.client("skills", "copy", "paint", "--from", "cellA", "--to", "cellC", "--json")
    assert out.returncode == 1, out.stderr
    reply = json.loads(out.stdout)
    assert reply.get("accepted", False) is False
    assert "failing_waypoint" in reply and reply["failing_segment"], reply
    assert reply["reason"].startswith("cannot reach sample"), reply
    listing = plant.client_json("skills", "list", "--cell", "cellC")
    assert listing.get("skills", []) == []


def _direct(cell: str, endpoint: str, *args: str, timeout: float = 60.0):
    """A client command connected to the cell itself, not to the router."""
    return subprocess.run(
        skillcell_argv(*args, "--connect", endpoint, "--cell", cell),
        capture_output=True, text=True, timeout=timeout, check=False,
    )  # fmt: skip


def test_a_cell_keeps_working_while_the_router_is_down_and_comes_back(plant: Plant) -> None:
    router = plant.router
    assert router is not None
    os.kill(router.pid, signal.SIGTERM)
    router.wait(timeout=10)
    down = plant.client("skills", "list", "--cell", "*", timeout=30)
    assert down.returncode != 0 or '"cellA"' not in down.stdout
    # cellA on its own: it records (a demo from its tracker) and executes (on its robot).
    endpoint = plant.cells["cellA"].endpoint
    recorded = _direct(
        "cellA", endpoint, "sim-tracker", "--task", "painting", "--demos", "1", "--skill",
        "solo", "--speed", "4", timeout=120,
    )  # fmt: skip
    assert recorded.returncode == 0, recorded.stderr[-2000:]
    demos = _direct("cellA", endpoint, "demos", "list", "--json")
    assert demos.returncode == 0, demos.stderr
    states = [d["state"] for d in json.loads(demos.stdout).get("demos", [])]
    assert states == ["COMPLETE"], states
    executed = _direct("cellA", endpoint, "execute", "paint", "--wait", "--json", timeout=120)
    outcome = json.loads(executed.stdout)
    assert outcome["outcome"]["kind"] == "execution.finished", outcome
    # The router back on the same endpoint: every cell rejoins by itself.
    began = time.monotonic()
    plant.start_router(plant.router_endpoint)

    def three_cells() -> bool:
        status = plant.client_json("status", "--cell", "*", timeout=30)
        return sum(c["alive"] for c in status["cells"]) == 3

    assert poll_until(three_cells, 30.0, 0.2)
    print(f"fleet back {time.monotonic() - began:.1f} s after the router restarted")
