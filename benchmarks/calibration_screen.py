"""The hand-eye solver's bad-pose screen: false alarms on ordinary sets, detection of one bad pose.

The figures ``robot/handeye.py``'s module docstring cites, measured with the solver's defaults
(``solve_handeye``: the leave-one-out screen, outlier ratio 6, at most one pose left out) on the
synthetic pose sets of tests/harness/handeye_sets.py (flange poses in front of the robot, one
tracker sample per pose, noise σ 0.1 mm and 0.05° per axis):

* **ordinary sets** (``--ordinary`` per size and tilt): 8, 10, 12, 15 and 20 poses, tilted by
  12° and 35°. Figures: poses left out (a false alarm each), sets refused, and the highest
  screen score per size and tilt (a pose is left out above 6).
* **one bad pose among 15** (``--bad`` sets per offset): one pose (drawn per set) moved by 0.5,
  1 or 1.5 mm, or turned by 0.2, 0.4, 0.6 or 1°, in random directions. Figures: sets where
  exactly that pose was left out, sets refused.

Seeds: ordinary set k uses poses seed 1000 + k and noise seed 5000 + k; bad set k poses 2000 +
k, noise 6000 + k, the bad pose and its direction seed k. Goal: no ordinary pose left out and no
set refused; a pose 1.5 mm or 1° off left out in every set.

    python benchmarks/calibration_screen.py [--json] [--ordinary 40] [--bad 20] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from skillcell.robot.handeye import HandEyeResult, solve_handeye

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the synthetic sets (tests/harness/handeye_sets.py)
from harness.handeye_sets import flange_poses, measurements, spoil  # noqa: E402

SIZES = (8, 10, 12, 15, 20)
TILTS_DEG = (12.0, 35.0)
OFFSETS = ((0.5, 0.0), (1.0, 0.0), (1.5, 0.0), (0.0, 0.2), (0.0, 0.4), (0.0, 0.6), (0.0, 1.0))


def ordinary(sets: int) -> dict[str, object]:
    """False alarms: poses left out of sets with no bad pose, and the highest scores."""
    highest: dict[str, float] = {}
    left_out = refused = 0
    for n in SIZES:
        for tilt in TILTS_DEG:
            for k in range(sets):
                a_list = flange_poses(n, seed=1000 + k, tilt_deg=tilt)
                result = solve_handeye(a_list, measurements(a_list, 0.1, 0.05, seed=5000 + k))
                if not isinstance(result, HandEyeResult):
                    refused += 1
                    continue
                left_out += len(result.left_out)
                key = f"{n} poses, tilt {tilt:g} deg"
                highest[key] = max(highest.get(key, 0.0), float(result.outlier_scores.max()))
    return {
        "sets": sets * len(SIZES) * len(TILTS_DEG),
        "poses_left_out": left_out,
        "refused": refused,
        "highest_score": {k: round(v, 2) for k, v in highest.items()},
    }


def one_bad(sets: int) -> dict[str, object]:
    """Detection: sets of 15 where exactly the spoiled pose was left out."""
    rows = {}
    for mm, deg in OFFSETS:
        named = refused = 0
        for k in range(sets):
            a_list = flange_poses(15, seed=2000 + k)
            b_list = measurements(a_list, 0.1, 0.05, seed=6000 + k)
            rng = np.random.default_rng(k)
            bad = int(rng.integers(15))
            b_list[bad] = spoil(b_list[bad], rng, mm, deg)
            result = solve_handeye(a_list, b_list)
            if not isinstance(result, HandEyeResult):
                refused += 1
                continue
            named += result.left_out == (bad,)
        rows[f"{mm:g} mm, {deg:g} deg"] = {"named": named, "refused": refused, "sets": sets}
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--ordinary", type=int, default=40, help="ordinary sets per size, tilt")
    parser.add_argument("--bad", type=int, default=20, help="sets per bad-pose offset")
    parser.add_argument("--smoke", action="store_true", help="1 set of each")
    args = parser.parse_args()
    if args.ordinary < 1 or args.bad < 1:
        parser.error("--ordinary and --bad must be >= 1")
    n_ordinary, n_bad = (1, 1) if args.smoke else (args.ordinary, args.bad)
    began = time.perf_counter()
    report = {
        "noise": {"position_mm": 0.1, "rotation_deg": 0.05, "per": "axis, 1 sigma"},
        "ordinary": ordinary(n_ordinary),
        "one_bad_of_15": one_bad(n_bad),
    }
    clean = report["ordinary"]
    detected = [
        report["one_bad_of_15"][f"{mm:g} mm, {deg:g} deg"] for mm, deg in ((1.5, 0), (0, 1))
    ]
    report["goals"] = {
        "no_false_alarm": clean["poses_left_out"] == 0 and clean["refused"] == 0,
        "large_bad_pose_always_named": all(row["named"] == row["sets"] for row in detected),
    }
    report["wall_s"] = round(time.perf_counter() - began, 1)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"ordinary sets: {clean['sets']}, poses left out {clean['poses_left_out']}, refused "
        f"{clean['refused']}"
    )
    for key, value in clean["highest_score"].items():
        print(f"  highest score, {key}: {value}")
    for key, row in report["one_bad_of_15"].items():
        print(
            f"one pose {key} off among 15: left out in {row['named']}/{row['sets']}, "
            f"refused {row['refused']}"
        )
    print(f"goals: {report['goals']}  ({report['wall_s']} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
