"""`boomd demo`: the main job on embedded defaults.

Until the sim bridge and daemon exist this evaluates the default controller on the default plan;
the HIL issue turns it into bridge + daemon + shipped policy.
"""

from __future__ import annotations

import argparse

from boomd.commands import eval as eval_command


def add_parser(sub):
    p = sub.add_parser("demo", help="the main job: the default controller on the default plan")
    p.add_argument("--plan", help="drill plan YAML (default: the packaged default plan)")
    p.add_argument("--start", choices=("home", "sequential"), default="sequential")
    p.add_argument("--json", metavar="OUT")
    p.set_defaults(handler=run)


def run(args) -> int:
    ns = argparse.Namespace(plan=args.plan, controller=eval_command.DEFAULT_CONTROLLER, start=args.start,
                            backend="kinematic", max_steps=600, tol_mm=10.0, json=args.json, model=None, quiet=False)
    return eval_command.run(ns)
