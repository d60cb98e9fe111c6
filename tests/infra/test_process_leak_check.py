"""The leak check of tests/conftest.py: a process outliving its test fails it and is killed."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"

LEAKY = """
import subprocess, sys

def test_leaves_a_skillcell_process(tmp_path):
    argv = [sys.executable, "-c", "import time; time.sleep(120)", "skillcell-probe"]
    probe = subprocess.Popen(argv)
    (tmp_path.parent.parent / "probe.pid").write_text(str(probe.pid))

def test_ends_its_process():
    probe = subprocess.Popen([sys.executable, "-c", "pass", "skillcell-probe"])
    probe.wait()
"""


def test_a_leaked_process_fails_its_test_and_is_killed(pytester: pytest.Pytester) -> None:
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(test_leaky=LEAKY)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--basetemp", "base")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*1 process(es) outlived the test test_leaky.py::test_leaves*"])
    pid = int((pytester.path / "probe.pid").read_text())
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(pid):
        time.sleep(0.05)
    assert not _alive(pid), "the leak check did not kill the leaked process"


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z" and os.path.exists(f"/proc/{pid}")
