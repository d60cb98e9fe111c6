"""The hypothesis budget of the reliability properties and the report of cases tried.

:data:`PROPERTY_SETTINGS`: CI ``SKILLCELL_HYPOTHESIS=ci`` (default, 150 examples per
property); ``SKILLCELL_HYPOTHESIS=long`` for 2000. :func:`report_cases` prints
``reliability: <family>: <n> cases`` (visible with ``pytest -s``) and appends it to
``$SKILLCELL_RELIABILITY_LOG`` when set (docs/reliability.md's figures).
"""

from __future__ import annotations

import json
import os

from hypothesis import HealthCheck, settings

PROFILE = os.environ.get("SKILLCELL_HYPOTHESIS", "ci")
_EXAMPLES = {"ci": 150, "long": 2000}
if PROFILE not in _EXAMPLES:
    raise RuntimeError(f"SKILLCELL_HYPOTHESIS={PROFILE!r}: use one of {', '.join(_EXAMPLES)}")
N_EXAMPLES = _EXAMPLES[PROFILE]

# Network round trips vary: no per-example deadline; the example count bounds the time.
PROPERTY_SETTINGS = settings(
    max_examples=N_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=PROFILE == "ci",
    database=None,
)


def report_cases(family: str, cases: int, **figures: object) -> None:
    """Print and log how many cases a test family tried (and other figures)."""
    extra = "".join(f", {k}={v}" for k, v in figures.items())
    line = f"reliability: {family}: {cases} cases{extra}"
    print(line)
    log = os.environ.get("SKILLCELL_RELIABILITY_LOG")
    if log:
        with open(log, "a", encoding="utf-8") as handle:
            handle.write(json.dumps({"family": family, "cases": cases, **figures}) + "\n")
