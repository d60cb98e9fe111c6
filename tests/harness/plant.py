"""A plant on loopback: ``skillcell router`` and cells (``skillcell serve``, optionally each with
its ``sim-robot``) as OS processes connected to it, multicast scouting off, ended by PID.

Each cell listens on its own port (its robot driver and control process connect there) and
connects to the router; clients connect to the router as Zenoh clients (``--router``).
"""

from __future__ import annotations

import json
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.processes import ProcessGroup, skillcell_argv
from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.learning.synthetic import generate
from skillcell.service.node.zenoh_config import free_port
from skillcell.service.storage.store import Store


def store_painting_skill(store: Store, name: str, n_samples: int = 250) -> None:
    """A short noise-free painting segment stored as ``name`` (no learning needed)."""
    intended = generate("painting", n_demos=1).intended
    times = intended.times[:n_samples] - intended.times[0]
    trajectory = GeneralizedTrajectory.from_path(times, intended.positions[:n_samples])
    report = LearnReport("pos,vel", 3, 2, 1, FeatureSetScore((0.9, 0.95, 1.0)), None, 0, ((),) * 3)
    store.store_skill(name, Skill(trajectory, report), demo_ids=[11, 12, 13], task="painting")


@dataclass
class Cell:
    name: str
    endpoint: str
    config: Path
    service: subprocess.Popen | None = None
    robot: subprocess.Popen | None = None


@dataclass
class Plant:
    """Router and cells under ``root``; :meth:`close` kills what is left by PID."""

    root: Path
    group: ProcessGroup = field(default_factory=ProcessGroup)
    router_endpoint: str = ""
    router: subprocess.Popen | None = None
    cells: dict[str, Cell] = field(default_factory=dict)

    def start_router(self, endpoint: str = "") -> subprocess.Popen:
        """``skillcell router`` on ``endpoint`` (default: a free port)."""
        self.router_endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        config = self.root / "router.toml"
        config.write_text(
            f'[zenoh]\nlisten = ["{self.router_endpoint}"]\nmulticast_scouting = false\n'
        )
        self.router = self.group.start(
            skillcell_argv("router", "--config", str(config)), self.root / "router.log"
        )
        return self.router

    def add_cell(
        self,
        name: str,
        *,
        skills: tuple[str, ...] = (),
        calibration: tuple[float, float, float] | None = None,
        robot: bool = True,
        extra: str = "",
    ) -> Cell:
        """Write the cell's data and config; start ``serve`` (and ``sim-robot``).

        ``calibration``: the tracker's position in the robot base frame (the default layout's
        rotation), written as the cell's ``[robot] calibration`` file.
        """
        folder = self.root / name
        (folder / "data").mkdir(parents=True)
        store = Store(folder / "data" / "skillcell.sqlite")
        for skill in skills:
            store_painting_skill(store, skill)
        store.close()
        robot_section = "[robot]\nspeed_scale = 1.0\n"
        if calibration is not None:
            frame = folder / "calibration.toml"
            s = float(np.sin(np.pi / 4))
            frame.write_text(
                "[base_T_tracker]\nposition = [" + ", ".join(map(repr, calibration)) + "]\n"
                f"quaternion = [0.0, 0.0, {s!r}, {s!r}]\n"
            )
            robot_section += f'calibration = "{frame.as_posix()}"\n'
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        config = folder / "cell.toml"
        config.write_text(
            f'[service]\ncell = "{name}"\ndata_dir = "{(folder / "data").as_posix()}"\n'
            f'[zenoh]\nlisten = ["{endpoint}"]\nconnect = ["{self.router_endpoint}"]\n'
            f"multicast_scouting = false\n{robot_section}[preview]\nenabled = false\n"
            f"[learner]\nwarm_up = false\n{extra}"
        )
        cell = Cell(name, endpoint, config)
        cell.service = self.group.start(
            skillcell_argv("serve", "--config", str(config), "--quiet"), folder / "service.log"
        )
        if robot:  # the driver connects to its cell, not to the router
            cell.robot = self.group.start(
                skillcell_argv(
                    "sim-robot", "--config", str(config), "--connect", endpoint, "--json"
                ),
                folder / "robot.log",
            )
        self.cells[name] = cell
        return cell

    def client(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        """A client command through the router (``--router``), as a process."""
        return subprocess.run(
            skillcell_argv(*args, "--router", self.router_endpoint),
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
            cwd=self.root,
        )

    def client_json(self, *args: str, timeout: float = 60.0) -> dict:
        out = self.client(*args, "--json", timeout=timeout)
        assert out.stdout.strip(), f"exit {out.returncode}: {out.stderr[-2000:]}"
        return json.loads(out.stdout)

    def wait_ready(self, timeout: float = 120.0, robots: bool = True) -> dict:
        """Until every cell answers ``status --cell '*'`` (with robot feedback when ``robots``)."""
        deadline = time.monotonic() + timeout
        last: dict = {}
        while time.monotonic() < deadline:
            for cell in self.cells.values():
                assert cell.service is not None
                if cell.service.poll() is not None:
                    log = (self.root / cell.name / "service.log").read_text()[-3000:]
                    raise AssertionError(f"cell {cell.name} exited: {log}")
            last = self.client_json("status", "--cell", "*", timeout=30)
            ready = {c["cell"] for c in last["cells"] if c["status"] and c["alive"]}
            if robots:
                driven = {c.name for c in self.cells.values() if c.robot is not None}
                ready = {c for c in ready if c not in driven or _has_feedback(last, c)}
            if ready >= set(self.cells):
                return last
            time.sleep(0.2)
        raise AssertionError(f"plant not ready in {timeout} s: {last}")

    def close(self) -> None:
        self.group.close()


def _has_feedback(status: dict, cell: str) -> bool:
    entry = next(c for c in status["cells"] if c["cell"] == cell)
    for component in entry["status"].get("components", []):
        if component["name"] == "executor":
            details = component.get("details", {})
            return details.get("robot_feedback", "never") != "never" and details.get(
                "control_process", ""
            ).startswith("pid")
    return False
