"""Every test ends every process it starts: a check after each test, on the whole suite.

Our processes carry ``SKILLCELL_TEST_SESSION=<pytest's pid>`` in their environment (set here,
inherited by every child, grandchild and orphan; read back from ``/proc/<pid>/environ``), so
the check sees a leaked process even after it has been reparented to init, and never counts
another pytest run's processes on the same machine. Only processes that run skillcell code
are counted (a ``skillcell.`` module, the ``skillcell`` console script, a file of this
repository, a multiprocessing child of one of those): a browser playwright is still closing is
not ours to judge.

A test whose fixtures are all function-scoped must end every process it started by its own
end. A test that uses a module-scoped fixture may start processes that fixture owns (a cell's
robot driver, restarted by one test for the next ones): what it started is checked when the
module's fixtures have been torn down. A process still alive after a short grace period fails
that test's teardown with its PID and command line and is killed by PID, so one leak does not
cascade into the next tests.

``tools/test`` runs the suite on two pytest-xdist workers (``--dist loadgroup``; each worker
tags and checks its own processes): :func:`pytest_collection_modifyitems` keeps each module's
tests on one worker, so its module fixtures are set up once, and runs the tests of real-time
robot cells one at a time, beside the rest.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

TAG = "SKILLCELL_TEST_SESSION"
ROOT = Path(__file__).resolve().parents[1]
GRACE_S = 3.0
EXEC_WAIT_S = 2.0
_BEFORE = pytest.StashKey[frozenset["Proc"]]()
_MODULE_PENDING = pytest.StashKey[set["Proc"]]()


@dataclass(frozen=True)
class Proc:
    """One process, told apart from a later one with the same PID by its start time (its
    command line is for the report: a second read of it must not make it another process)."""

    pid: int
    start: int
    cmdline: str = field(compare=False)


def _read(path: str) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError:  # gone meanwhile, or not ours to read
        return b""


def _runs_our_code(cmdline: str) -> bool:
    return "skillcell" in cmdline or str(ROOT) in cmdline or "multiprocessing" in cmdline


def _cmdline(entry: str) -> str:
    """A process's command line; for a child of this pytest caught inside exec (its old
    memory gone, the new one's arguments not yet set: an empty command line), the one it has
    once exec is through. Under load that window was long enough for a child started just
    before a test's end to go unseen by the check."""
    deadline = time.monotonic() + EXEC_WAIT_S
    while True:
        raw = _read(f"/proc/{entry}/cmdline")
        if raw or time.monotonic() > deadline:
            return raw.replace(b"\0", b" ").decode(errors="replace").strip()
        fields = _read(f"/proc/{entry}/stat").decode(errors="replace").rsplit(")", 1)[-1].split()
        if len(fields) < 2 or fields[0] in ("Z", "X") or int(fields[1]) != os.getpid():
            return ""
        time.sleep(0.01)


def our_processes() -> frozenset[Proc]:
    """The live processes of this pytest run that run skillcell code (pytest itself excluded)."""
    tag = f"{TAG}={os.getpid()}".encode()
    found = set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        cmdline = _cmdline(entry)
        if not cmdline or not _runs_our_code(cmdline):
            continue  # zombies and kernel threads have an empty command line
        if tag not in _read(f"/proc/{entry}/environ").split(b"\0"):
            continue
        stat = _read(f"/proc/{entry}/stat").decode(errors="replace")
        fields = stat.rsplit(")", 1)[-1].split()
        if len(fields) < 20 or fields[0] in ("Z", "X"):
            continue
        if int(fields[1]) == os.getpid() and "multiprocessing" in cmdline:
            continue  # pytest's own resource tracker or forkserver: they end with pytest
        found.add(Proc(int(entry), int(fields[19]), cmdline))
    return frozenset(found)


def _still_alive(procs: frozenset[Proc]) -> list[Proc]:
    """``procs`` still running after the grace period (they may be exiting right now)."""
    deadline = time.monotonic() + GRACE_S
    while True:
        alive = sorted(our_processes() & procs, key=lambda p: p.pid)
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.05)


def _fail_on_leaks(procs: frozenset[Proc], where: str) -> None:
    alive = _still_alive(procs)
    if not alive:
        return
    for proc in alive:
        with contextlib.suppress(ProcessLookupError):  # it ended meanwhile
            os.kill(proc.pid, signal.SIGKILL)
    names = "\n".join(f"  pid {p.pid}: {p.cmdline[:300]}" for p in alive)
    pytest.fail(f"{len(alive)} process(es) outlived {where} (killed now):\n{names}", pytrace=False)


def pytest_configure(config: pytest.Config) -> None:
    os.environ[TAG] = str(os.getpid())  # under xdist: each worker's own


# Groups for pytest-xdist's ``--dist loadgroup`` (tools/test: two workers). A group runs on one
# worker, in collection order. A module's tests stay together (its module fixtures are made
# once). The tests that run a robot cell's real-time loop against a driver (a motion with its
# stale-feedback and tracking checks, a jerk-limited stop timed by the test) form one group,
# run one at a time as before: two such cells at once on two cores stalled a control loop by
# 109 ms and stopped a demo for "tracking error". The unit tests and the cells that move no
# robot run beside them on the other worker. The shared demo run's modules are in that group
# (the run is made once).
REALTIME = "realtime"
REALTIME_MODULES = (
    "tests/integration/test_integration_demo.py",
    "tests/integration/test_integration_demo_physics.py",
    "tests/integration/test_integration_foxglove.py",
    "tests/integration/test_integration_preview_live.py",
    "tests/integration/test_integration_process_signal.py",
    "tests/integration/test_integration_calibration.py",
    "tests/integration/test_integration_demo_signals.py",
    "tests/integration/test_integration_execute.py",
    "tests/integration/test_integration_fleet.py",
    "tests/integration/test_integration_mcap.py",
    "tests/integration/test_integration_netfaults.py",
    "tests/integration/test_integration_feedback_path.py",
    "tests/integration/test_integration_ros2.py",
    "tests/integration/test_integration_trust.py",
    "tests/integration/test_integration_security_service.py",
    "tests/reliability/test_reliability_crash.py",
    "tests/reliability/test_reliability_hostile.py",
)
# Benchmarks whose smoke run executes a motion on a driver; the others: one group each.
REALTIME_BENCHMARKS = (
    "crash_loop", "demo_cycles", "driver_physics", "hostile", "path_fidelity", "process_signal",
    "setpoints", "soak",
)  # fmt: skip
BENCHMARKS_MODULE = "tests/benchmarks/test_benchmarks_smoke.py"


def xdist_group_of(item: pytest.Item) -> str:
    """The xdist group of ``item``: :data:`REALTIME`, its own node id (a benchmark's smoke
    run), or its module."""
    module = item.nodeid.split("::")[0]
    if module in REALTIME_MODULES:
        return REALTIME
    if module == BENCHMARKS_MODULE:
        realtime = any(f"[{name}]" in item.nodeid for name in REALTIME_BENCHMARKS)
        return REALTIME if realtime else item.nodeid
    return module


@pytest.hookimpl(tryfirst=True)  # before xdist's own hook reads the groups
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # The real-time group first (the longest: ~11 min), so that the rest fills the other worker.
    groups = {item.nodeid: xdist_group_of(item) for item in items}
    items.sort(key=lambda item: groups[item.nodeid] != REALTIME)  # stable: modules stay whole
    for item in items:
        item.add_marker(pytest.mark.xdist_group(groups[item.nodeid]))


def _uses_wider_fixtures(item: pytest.Item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    # Our own fixtures only (pytest's session-scoped tmp_path_factory starts no process).
    return any(
        defs[-1].scope != "function" and defs[-1].baseid
        for defs in info.name2fixturedefs.values()
        if defs
    )


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> Generator[None, None, None]:
    item.stash[_BEFORE] = our_processes()
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(
    item: pytest.Item, nextitem: pytest.Item | None
) -> Generator[None, None, None]:
    result = yield
    pending = item.session.stash.setdefault(_MODULE_PENDING, set())
    new = our_processes() - item.stash.get(_BEFORE, frozenset()) - pending
    if _uses_wider_fixtures(item):
        pending.update(new)  # perhaps the module fixture's: judged when the module ends
    else:
        _fail_on_leaks(frozenset(new), f"the test {item.nodeid}")
    module_ends = nextitem is None or nextitem.module is not item.module  # type: ignore[attr-defined]
    if module_ends and pending:
        procs = frozenset(pending)
        pending.clear()
        _fail_on_leaks(procs, f"the module fixtures of {item.nodeid.split('::')[0]}")
    return result
