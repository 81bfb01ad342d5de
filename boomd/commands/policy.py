"""`boomd policy check FILE [--config F]`: would the daemon with this config run this policy file?

Before a new policy goes onto the rig: the same checks `boomd run` makes when it loads the
controller (boom structure, calibration tolerances, observation layout, control rate, action
scale), without editing the config first. A refusal is one line naming the file and what differs.
"""

from __future__ import annotations

from pathlib import Path

from boomd.config import load_config


def add_parser(sub):
    p = sub.add_parser("policy", help="check a policy file against a daemon config before installing it")
    s = p.add_subparsers(dest="action", metavar="ACTION")
    s.required = True
    c = s.add_parser("check", help="load FILE as `boomd run` would with the config's boom model and control rate")
    c.add_argument("file", help="policy .npz (a path, or a bare name looked up like `policy:NAME`)")
    c.add_argument("--config", help="daemon config YAML (default: the packaged one)")
    c.set_defaults(handler=check)


def check(args) -> int:
    from boomd.controllers import make_controller
    from boomd.model import load_model

    config = load_config(args.config)
    model = load_model(config.path(config.model))
    given = Path(args.file).expanduser()
    spec = f"policy:{given.resolve()}" if given.is_file() else f"policy:{args.file}"
    controller = make_controller(spec, model, control_hz=config.timing["rate_hz"])
    info = controller.describe()
    print(f"{args.file}: ok for {config.source} — boom {model.name} structure {model.fingerprint} "
          f"({model.calibration_summary()}), observation {info['observation']}/{info['scaling']}, "
          f"{config.timing['rate_hz']:g} Hz, sha256 {info['sha256'][:16]}…")
    return 0
