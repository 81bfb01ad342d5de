"""`boomd bench NAME`: benchmarks that print tables. Later parts add their own to BENCHES."""

from __future__ import annotations

import importlib

# name -> module under boomd.benchmarks with run(args) -> int
BENCHES = {"kinematics": "boomd.benchmarks.kinematics", "baselines": "boomd.benchmarks.baselines", "policy": "boomd.benchmarks.policy", "training": "boomd.benchmarks.training", "cycle": "boomd.benchmarks.cycle", "demo": "boomd.benchmarks.demo", "faults": "boomd.benchmarks.faults", "log-encoding": "boomd.benchmarks.log_encoding", "fuzz": "boomd.benchmarks.fuzz", "flood": "boomd.benchmarks.flood", "soak": "boomd.benchmarks.soak", "vcan": "boomd.benchmarks.vcan"}


def add_parser(sub):
    p = sub.add_parser("bench", help="benchmarks (tables on stdout)")
    p.add_argument("name", choices=sorted(BENCHES))
    p.add_argument("--repeat", type=int, default=5, help="repetitions per row (the best is reported)")
    p.add_argument("--json", metavar="OUT", help="also write the table as JSON")
    p.set_defaults(handler=run)


def run(args) -> int:
    return importlib.import_module(BENCHES[args.name]).run(args)
