"""``flexsag robot``: write a documented robot file for any arm, and check one.

A robot file is the robot part of ``recording.json`` on its own (DESIGN.md "Robot files"):
``links`` (length, optional ``joint_name``), ``imus`` (one per link: mount position in link frame
i, the paper's ^{ia}R_i ``rotation``, model, rate), optional ``tracker`` (target link and
position), optional ``mechanics`` (per link EI and mass per length, per joint motor mass and
stiffness, payload) and ``gravity_m_s2``. Keys beginning with ``_`` are notes and are ignored.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

NOTES = {
    "_about": "flexsag robot file: the robot part of recording.json. SI units, angles in rad. "
              "Link frame i sits at the distal end of link i, x along the link, z along the "
              "joint axes (the paper's DH table: RotZ q_i, TranX l_i). Keys that begin with _ "
              "are notes, ignored.",
    "_links": "per link: length_m, and joint_name as the rig's JointState messages call the "
              "joint at the link's root",
    "_imus": "one per link, in link order: position_m of the IMU origin in link frame i (so "
             "x is negative, from the link's tip); rotation = the paper's ^{ia}R_i, mapping "
             "link-frame vectors into the IMU frame (here: IMU y along the link, z normal in the "
             "plane of motion, x along the joint axis); rate_hz the output rate",
    "_tracker": "the laser-tracker reflector: target_link and target_position_m in its link frame",
    "_mechanics": "per link EI_N_m2 (bending stiffness) and mass_per_length_kg_m; per joint "
                  "mass_kg (motor and gearbox at the root of link i) and stiffness_N_m_rad "
                  "(torsional, encoder to link); payload_kg at the last link's tip. The static "
                  "shape, the tool compensation and the resonance check use these: replace the "
                  "placeholders with your arm's values.",
}


def starting_point(n_links: int, length_m: float = 1.0) -> dict:
    """A documented robot file for an ``n_links`` arm (placeholders to replace)."""
    from estimation.robot import PAPER_IMU_R_LINK

    if not (isinstance(n_links, int) and n_links >= 1):
        raise ValueError(f"--links: expected a number of links >= 1, got {n_links!r}")
    return {
        **NOTES,
        "gravity_m_s2": 9.81,
        "links": [{"length_m": length_m, "joint_name": f"joint{i + 1}"} for i in range(n_links)],
        "imus": [{"name": f"imu{i + 1}", "link": i + 1, "position_m": [-0.1 * length_m, 0.03, 0.02],
                  "rotation": [list(row) for row in PAPER_IMU_R_LINK], "model": "STIM300",
                  "rate_hz": 2000.0} for i in range(n_links)],
        "tracker": {"target_link": n_links, "target_position_m": [-0.1 * length_m, 0.04, 0.0]},
        "mechanics": {
            "links": [{"EI_N_m2": 8.1e4, "mass_per_length_kg_m": 3.28} for _ in range(n_links)],
            "joints": [{"mass_kg": 6.0, "stiffness_N_m_rad": 4.0e4} for _ in range(n_links)],
            "payload_kg": 0.0,
        },
    }


def check(robot) -> list[str]:
    """What the file describes, and what does not look like an arm (warnings, not errors)."""
    from controller.compensation import lowest_resonance_hz
    from estimation.kinematics import deflected_point_pose, target_position
    from estimation.statics import static_shape

    lines = [f"{robot.n_links} links {robot.link_lengths_m.tolist()} m, joints {list(robot.joint_names)}"]
    warnings = []
    for imu, length in zip(robot.imus, robot.link_lengths_m, strict=True):
        station = length + imu.position_m[0]
        lines.append(f"  {imu.name}: link {imu.link}, {station:.3f} m from the joint, {imu.model} "
                     f"{imu.rate_hz:g} Hz")
        if not 0.0 < station <= length:
            warnings.append(f"imus[{imu.link - 1}].position_m: {station:.3f} m from the joint, not on "
                            f"its {length:g} m link (x is measured from the link's tip)")
    if robot.target is not None:
        lines.append(f"  tracker target on link {robot.target.link} at {robot.target.position_m.tolist()} m")
    if robot.mechanics is None:
        warnings.append("mechanics: absent; the tool compensation falls back to the paper's -dq per "
                        "joint and no resonance check is possible")
    else:
        q = np.zeros(robot.n_links)
        sag = static_shape(robot, q, order=2)
        f1 = lowest_resonance_hz(robot)
        lines.append(f"  mechanics: first mode {f1:.2f} Hz (motors held, stretched out); stretched "
                     f"horizontal, joint springs turn by {np.degrees(sag.joint_rad).round(3).tolist()} deg")
        if robot.target is not None:
            sagging = deflected_point_pose(robot, q, sag, robot.target.link, robot.target.position_m)[0]
            sag_mm = 1e3 * np.linalg.norm(sagging - target_position(robot, q))
            lines.append(f"  the target sags {sag_mm:.1f} mm stretched horizontal")
        if f1 < 2 * 0.1 or not math.isfinite(f1):
            warnings.append(f"mechanics: first mode {f1:.3g} Hz, too soft for a 0.1 Hz static low-pass")
    return lines + [f"warning: {w}" for w in warnings]


def _check(args: argparse.Namespace) -> int:
    from flexsag.cli import load_robot

    robot = load_robot(args.file)
    print(f"{args.file}: a valid robot file")
    print("\n".join(check(robot)))
    return 0


def _init(args: argparse.Namespace) -> int:
    from estimation.robot import RobotModel

    if args.out.exists() and not args.force:
        raise FileExistsError(f"{args.out}: already exists (--force to overwrite)")
    data = starting_point(args.links, args.length)
    RobotModel.from_json(data)  # what is written is a valid robot
    args.out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"{args.out}: {args.links}-link robot file; replace the placeholders with your arm's values")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robot", help="write a documented robot file for any arm, or check one")
    cmds = p.add_subparsers(dest="robot_command", required=True)
    c = cmds.add_parser("check", help="validate a robot file (errors name the field) and summarise it")
    c.add_argument("file", type=Path)
    c.set_defaults(func=_check)
    i = cmds.add_parser("init", help="write a documented starting point for an N-link arm")
    i.add_argument("--links", type=int, required=True)
    i.add_argument("--length", type=float, default=1.0, help="each link's length [m] (default 1)")
    i.add_argument("--out", type=Path, required=True)
    i.add_argument("--force", action="store_true", help="overwrite an existing file")
    i.set_defaults(func=_init)


__all__ = ["add_parser", "check", "starting_point"]
