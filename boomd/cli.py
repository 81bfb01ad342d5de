"""The `boomd` command line. Each subcommand lives in boomd/commands/<name>.py and exposes
`add_parser(subparsers)`; its handler returns the exit status."""

from __future__ import annotations

import argparse
import importlib
import sys

from boomd import __version__
from boomd.errors import BoomdError

# Modules under boomd.commands, in the order `boomd --help` lists them.
COMMAND_MODULES = ["demo", "fk", "plan", "eval", "bench", "export", "train", "sweep", "sim", "run", "config", "policy", "operator", "log", "replay", "report"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="boomd", description="Aim a drilling jumbo's boom at the holes of a drill plan.")
    parser.add_argument("--version", action="version", version=f"boomd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"boomd.commands.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except BoomdError as exc:
        print(f"boomd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
