"""`boomd fk`: forward kinematics of one posture."""

from __future__ import annotations

import json

import numpy as np

from boomd.errors import BoomdError
from boomd.kinematics import forward
from boomd.model import load_model


def add_parser(sub):
    p = sub.add_parser("fk", help="bit tip and drilling direction for a posture",
                       description="Revolute joints in radians (degrees with --deg), prismatic joints in mm.")
    p.add_argument("q", nargs="*", metavar="Q", help="eight joint values q1 … q8")
    p.add_argument("--deg", action="store_true", help="revolute values are in degrees")
    p.add_argument("--json", action="store_true", help='print {"tip_mm": [...], "direction": [...]}')
    p.add_argument("--model", help="boom model YAML (default: the packaged one)")
    p.set_defaults(handler=run)


def run(args) -> int:
    model = load_model(args.model)
    if len(args.q) != model.n_joints:
        missing = model.joint_names[len(args.q)] if len(args.q) < model.n_joints else None
        what = f"missing a value for joint {len(args.q) + 1} ({missing})" if missing else f"got {len(args.q)} values"
        raise BoomdError(f"expected {model.n_joints} joint values: {what}")
    q = np.empty(model.n_joints)
    for j, text in enumerate(args.q):
        try:
            q[j] = float(text)
        except ValueError:
            raise BoomdError(f"joint {j + 1} ({model.joint_names[j]}): not a number: {text!r}") from None
    if args.deg:
        q = np.where(model.prismatic, q, np.deg2rad(q))
    model.check_posture(q, "fk")
    pose = forward(model, q)
    tip, direction = pose.tip_mm.tolist(), pose.direction.tolist()
    if args.json:
        print(json.dumps({"tip_mm": tip, "direction": direction}))
    else:
        print(f"tip_mm     {tip[0]:12.4f} {tip[1]:12.4f} {tip[2]:12.4f}")
        print(f"direction  {direction[0]:12.8f} {direction[1]:12.8f} {direction[2]:12.8f}")
    return 0
