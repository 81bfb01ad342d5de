"""`boomd config check FILE` and `boomd config show`: validate or print the daemon configuration."""

from __future__ import annotations

import sys

from boomd.config import default_config_path, load_config, resolve


def add_parser(sub):
    p = sub.add_parser("config", help="check or show the daemon configuration")
    s = p.add_subparsers(dest="action", metavar="ACTION")
    s.required = True
    c = s.add_parser("check", help="validate a config file and the model, plan and controller it names")
    c.add_argument("file")
    c.set_defaults(handler=check)
    w = s.add_parser("show", help="print the packaged default configuration (a starting point)")
    w.set_defaults(handler=show)


def check(args) -> int:
    config = load_config(args.file)
    r = resolve(config)
    print(f"{args.file}: ok — bus {config.bus['interface']}:{config.bus['channel']}, model {r.model.name} "
          f"({r.model.fingerprint}; {r.model.calibration_summary()}), plan {r.plan.name} ({len(r.plan)} holes), controller {config.controller}, "
          f"{config.timing['rate_hz']:g} Hz")
    return 0


def show(args) -> int:
    sys.stdout.write(default_config_path().read_text())
    return 0
