"""The outside readers of tests/foxglove/js (``@mcap/core`` + protobufjs for files,
``@foxglove/ws-protocol`` for the live view), run with Node.js.

Their npm packages are pinned by the committed ``package-lock.json`` and installed with ``npm
ci`` into ``tests/foxglove/js/node_modules`` (git-ignored, the tests' own folder) when it is
missing or older than the lock file: a fresh machine needs the npm registry once, later runs
reuse it (a few seconds). No Node.js on PATH: the tests that need it are skipped, saying why.
"""

from __future__ import annotations

import fcntl
import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

JS = Path(__file__).resolve().parents[1] / "foxglove" / "js"
NPM_TIMEOUT_S = 300.0


def ensure_node_modules() -> Path:
    """``JS`` with its node_modules installed (``npm ci``, once; a lock file serializes runs)."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("Node.js and npm are not on PATH: the outside Foxglove readers cannot run")
    marker = JS / "node_modules" / ".package-lock.json"
    lock = JS / "package-lock.json"
    with open(JS / ".npm-ci.lock", "w") as guard:
        fcntl.flock(guard, fcntl.LOCK_EX)
        if not marker.exists() or marker.stat().st_mtime < lock.stat().st_mtime:
            subprocess.run(
                ["npm", "ci", "--no-audit", "--no-fund", "--ignore-scripts", "--prefix", str(JS)],
                check=True,
                capture_output=True,
                timeout=NPM_TIMEOUT_S,
            )
    return JS


def run_node(script: str, *args: str, timeout_s: float = 60.0) -> dict[str, Any]:
    """Run ``script`` of ``JS`` with ``args``; its JSON report (AssertionError with its stderr
    when it fails)."""
    folder = ensure_node_modules()
    result = subprocess.run(
        ["node", str(folder / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=folder,
    )
    assert result.returncode == 0, f"{script} failed ({result.returncode}): {result.stderr}"
    return json.loads(result.stdout)
