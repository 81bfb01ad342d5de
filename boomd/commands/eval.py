"""`boomd eval`: run a controller on every hole of a plan and report the SPEC §3 metrics."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from boomd.controllers import available, make_controller
from boomd.evaluate import BACKENDS, STARTS, evaluate, format_table
from boomd.model import load_model
from boomd.plans import load_plan
from boomd.task import ALIGN_TOL_MM, HORIZON

DEFAULT_CONTROLLER = "policy:default"  # the shipped policy (policies/README.md)


def add_parser(sub):
    p = sub.add_parser("eval", help="evaluate a controller on a drill plan")
    p.add_argument("--plan", help="drill plan YAML (default: the packaged default plan)")
    p.add_argument("--controller", default=DEFAULT_CONTROLLER, help=f"one of: {', '.join(available())} (default: %(default)s)")
    p.add_argument("--start", choices=STARTS, default="home", help="each hole from home, or from the last hole's posture")
    p.add_argument("--backend", choices=BACKENDS, default="kinematic",
                   help="kinematic: the paper's transition; limited: behind the packaged limit layer; guarded: that "
                        "and the daemon's face keep-out; mujoco: the simulator (default: %(default)s)")
    p.add_argument("--max-steps", type=int, default=HORIZON)
    p.add_argument("--tol-mm", type=float, default=ALIGN_TOL_MM)
    p.add_argument("--json", metavar="OUT", help="write the full result as JSON")
    p.add_argument("--model", help="boom model YAML (default: the packaged one)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-bound", action="store_true", help="skip the per-hole time-optimal bound (faster)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="with --backend limited or guarded: a change to the packaged daemon config's limit layer "
                        "(guarded: and keep-out), e.g. limits.slew=direction (repeatable; as `boomd demo --set`)")
    p.set_defaults(handler=run)


def run(args) -> int:
    model = load_model(args.model)
    plan = load_plan(args.plan, model)
    controller = make_controller(args.controller, model)
    result = evaluate(model, plan, controller, args.start, args.backend, args.max_steps, args.tol_mm,
                      progress=not args.quiet and sys.stderr.isatty(), bound=not args.no_bound, settings=args.set)
    result["boom_fingerprint"] = model.fingerprint
    print(format_table(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}", file=sys.stderr)
    return 0
