"""``skillcell calibrate``: calibrate the tracker against the robot (``base_T_tracker``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import (
    add_client_arguments,
    load_client_config,
    open_client,
    run_client_command,
)

SOLVE_TIMEOUT_S = 60.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="calibrate the tracker against the robot with a marker on the flange",
        description=(
            "Drive the robot through N generated poses (point-to-point joint moves on "
            "<prefix>/robot/move), average the tracker's samples of the marker at each pose at "
            "rest, and have the service solve A X = Y B, check it and store it as a new cell "
            "calibration version, which planning uses from then on. --show prints the stored "
            "one instead; --toml FILE writes it as a calibration file ([robot] calibration)."
        ),
    )
    parser.add_argument("--marker", help="the marker's tool name (default [calibration] marker)")
    parser.add_argument("--poses", type=int, help="number of poses (default 12)")
    parser.add_argument("--speed", type=float, help="share of the limits per move (default 0.3)")
    parser.add_argument("--seed", type=int, help="pose generation seed (default 0)")
    parser.add_argument("--settle", type=float, help="seconds to wait at rest (default 0.3)")
    parser.add_argument("--average", type=float, help="seconds of samples averaged (default 0.5)")
    parser.add_argument("--dry-run", action="store_true", help="solve but store nothing")
    parser.add_argument("--show", action="store_true", help="print the stored calibration only")
    parser.add_argument("--version", type=int, help="with --show: which version")
    parser.add_argument(
        "--toml", metavar="FILE", help="write the calibration as TOML ('-': stdout)"
    )
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def run_options(args: argparse.Namespace, section: dict):
    """RunOptions from the ``[calibration]`` section, overridden by the command line."""
    from dataclasses import replace

    from skillcell.robot.calibration_poses import PoseOptions, WorkingVolume
    from skillcell.service.calibration.procedure import RunOptions, calibration_section_defaults

    unknown = set(section) - set(calibration_section_defaults())
    if unknown:
        raise ValueError(f"unknown keys in [calibration]: {sorted(unknown)}")
    center = section.get("volume_center", WorkingVolume().center)
    if len(center) != 3:
        raise ValueError("[calibration] volume_center needs 3 values (m, tracker frame)")
    volume = WorkingVolume(
        tuple(float(v) for v in center),
        float(section.get("volume_radius_m", WorkingVolume().radius)),
    )
    poses = replace(
        PoseOptions(),
        n_poses=int(args.poses or section.get("poses", 12)),
        seed=int(args.seed if args.seed is not None else section.get("seed", 0)),
        max_tilt_deg=float(section.get("max_tilt_deg", PoseOptions().max_tilt_deg)),
        max_twist_deg=float(section.get("max_twist_deg", PoseOptions().max_twist_deg)),
    )
    defaults = RunOptions()
    options = RunOptions(
        marker=args.marker or section.get("marker", defaults.marker),
        speed_fraction=float(args.speed or section.get("speed_fraction", defaults.speed_fraction)),
        settle_s=float(args.settle or section.get("settle_s", defaults.settle_s)),
        average_s=float(args.average or section.get("average_s", defaults.average_s)),
        volume=volume,
        poses=poses,
    )
    if options.poses.n_poses < 3 or not 0 < options.speed_fraction <= 1:
        raise ValueError("--poses must be >= 3 and --speed in (0, 1]")
    if options.settle_s < 0 or options.average_s <= 0:
        raise ValueError("--settle must be >= 0 and --average > 0")
    return options


def handle(args: argparse.Namespace) -> int:
    from skillcell.proto.keys import PARAM_VERSION
    from skillcell.robot.calibration import CellCalibration
    from skillcell.robot.model import RobotModel
    from skillcell.service.calibration.component import calibration_toml
    from skillcell.service.calibration.procedure import CalibrationRunError, run_calibration

    config = load_client_config(args)
    configured = CellCalibration.load(config.robot.calibration, config.robot.name)
    with open_client(args, default_timeout_s=SOLVE_TIMEOUT_S, routed=True) as client:
        if args.show:
            params = {PARAM_VERSION: args.version} if args.version is not None else None
            calibration = client.query(client.keys.calibration, pb.Calibration, params=params)
            reply = pb.CalibrationReply(accepted=True, calibration=calibration)
        else:
            options = run_options(args, config.section("calibration"))
            robot = RobotModel.load(config.robot.name)

            def progress(measured, total: int) -> None:
                pose = measured.message
                print(
                    f"pose {measured.index + 1}/{total}: moved in {measured.move_s:.1f} s, "
                    f"{pose.n_samples} samples, spread {pose.spread_mm:.3f} mm",
                    file=sys.stderr,
                    flush=True,
                )

            def remeasure(reply: pb.CalibrationReply) -> None:
                print(f"measuring again: {reply.reason}", file=sys.stderr, flush=True)

            try:
                reply, _ = run_calibration(
                    client,
                    robot,
                    configured,
                    options,
                    dry_run=args.dry_run,
                    on_pose=progress,
                    on_remeasure=remeasure,
                )
            except CalibrationRunError as error:
                print(f"skillcell calibrate: {error}", file=sys.stderr)
                return 3
    if args.toml and reply.accepted:
        text = calibration_toml(configured, reply.calibration)
        if args.toml == "-":
            print(text)
        else:
            Path(args.toml).write_text(text)
    if args.json:
        print(json.dumps(codec.to_json_dict(reply)))
    elif args.toml != "-":
        print_reply(reply)
    return 0 if reply.accepted else 4


def print_reply(reply: pb.CalibrationReply) -> None:
    c = reply.calibration
    if not reply.accepted:
        print(f"refused ({reply.kind}): {reply.reason}")
        if not c.n_poses:
            return
    else:
        stored = f"version {c.version}" if c.version else "not stored (dry run)"
        print(f"cell calibration {stored}: {c.n_poses} poses, robot {c.robot}")
    p, q = c.base_T_tracker.position, c.base_T_tracker.orientation
    print(
        f"  base_T_tracker  position {p.x:.5f} {p.y:.5f} {p.z:.5f} m, "
        f"quaternion {q.x:.6f} {q.y:.6f} {q.z:.6f} {q.w:.6f}"
    )
    p, q = c.flange_T_marker.position, c.flange_T_marker.orientation
    print(
        f"  flange_T_marker position {p.x:.5f} {p.y:.5f} {p.z:.5f} m, "
        f"quaternion {q.x:.6f} {q.y:.6f} {q.z:.6f} {q.w:.6f}"
    )
    print(
        f"  residuals: RMS {c.rms_position_mm:.3f} mm, max {c.max_position_mm:.3f} mm / "
        f"{c.max_rotation_deg:.3f}°, worst pose {c.worst_pose}; leave-one-out max "
        f"{c.loo_max_position_mm:.3f} mm / {c.loo_max_rotation_deg:.3f}°; axis spread "
        f"{c.axis_spread:.3f}"
    )
    for i, r in enumerate(c.residuals):
        print(
            f"  pose {i:2d}: {r.position_mm:.3f} mm {r.rotation_deg:.3f}°  "
            f"(solved without it: {r.loo_position_mm:.3f} mm {r.loo_rotation_deg:.3f}°)"
        )
    for i, why in zip(c.left_out, c.left_out_reasons, strict=True):
        print(f"  pose {i} left out, measured twice: {why}")
