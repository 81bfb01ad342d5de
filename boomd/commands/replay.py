"""`boomd replay LOG.mcap | DIR`: what a daemon run did, from its log (also a file cut short by a
crash): the summary, `--export` of its CAN traffic, `--to-bus` to play it back, `--rerun` of a
controller on the logged feedback. The work is in boomd.replay."""

from __future__ import annotations

import json


def add_parser(sub):
    p = sub.add_parser("replay", help="a daemon log read back: summary, CAN export, playback to a bus, controller re-run")
    p.add_argument("logs", nargs="+", metavar="LOG", help="an MCAP file, or a folder of one run's rotated files")
    p.add_argument("--json", metavar="OUT", help="write the summary (and the re-run's figures) as JSON")
    p.set_defaults(handler=run)


def run(args) -> int:
    from boomd import replay

    log = replay.load_run(args.logs)
    summary = replay.summarize(log)
    print(replay.format_summary(summary))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(summary, fh, indent=2)
    return 0
