"""Crash loop: SIGKILL ``skillcell serve`` at random moments, restart, check the store.

The long variant of ``tests/reliability/test_reliability_crash.py`` (same machinery,
``tests/harness/crash.py:CrashLoop``): ``--runs`` kills cycling through the moments
recording, learning, writing a skill, executing, each at a random delay. After every kill:
``PRAGMA integrity_check``, every completed demo and every reported skill identical after the
restart, the interrupted recording marked incomplete, every served skill whole, no child of the
killed service alive after 5 s, and (executing) the simulated driver held on the stale stream.

Run: .venv/bin/python benchmarks/crash_loop.py --runs 20 [--seed 0] [--json] [--smoke]
Prints the figures (runs survived per moment, demos, skills, stale holds, child exit time).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from skillcell.proto.keys import Keys
from skillcell.service.client.session import ServiceClient

ROOT = Path(__file__).resolve().parents[1]
# The crash loop and the load run are the reliability tests' machinery (tests/harness/, which
# also uses tests/watchers.py): pytest finds tests/ through its pythonpath; a script adds it itself.
sys.path.insert(0, str(ROOT / "tests"))

from harness.crash import CRASH_MOMENTS, CrashLoop  # noqa: E402
from harness.processes import open_client_session  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="kills (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random kill moments")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--smoke", action="store_true", help="a tiny run: one kill")
    args = parser.parse_args()
    if args.smoke:  # does the script still work (CI), not its figures
        args.runs = 1
    began = time.monotonic()
    failures: list[str] = []
    with tempfile.TemporaryDirectory(prefix="skillcell-crash-") as tmp:
        loop = CrashLoop(Path(tmp), seed=args.seed)
        try:
            for run in range(args.runs):
                moment = CRASH_MOMENTS[run % len(CRASH_MOMENTS)]
                try:
                    loop.run(moment)
                except AssertionError as exc:
                    failures.append(f"run {run} ({moment}): {exc}")
                    break
                if not args.json:
                    print(f"run {run + 1:2d}/{args.runs} killed while {moment}: ok", flush=True)
            if not failures:
                loop.service.start()
                with open_client_session(loop.endpoint) as session:
                    client = ServiceClient(session, Keys(), timeout_s=10.0)
                    loop.service.wait_ready(client)
                    try:
                        loop.verify(client)
                    except AssertionError as exc:
                        failures.append(f"final restart: {exc}")
        finally:
            loop.close()
    figures = {
        **loop.figures.as_dict(),
        "runs_requested": args.runs,
        "failures": failures,
        "wall_s": round(time.monotonic() - began, 1),
    }
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:>24}: {value}")
        verdict = "survived" if not failures else "FAILED"
        print(f"{loop.figures.runs}/{args.runs} kills {verdict}")
    return 0 if not failures and loop.figures.runs == args.runs else 1


if __name__ == "__main__":
    raise SystemExit(main())
