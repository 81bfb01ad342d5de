"""`boomd bench NAME`: benchmarks that print tables. Later parts add their own to BENCHES."""

from __future__ import annotations

import importlib

# name -> module under boomd.benchmarks with run(args) -> int
BENCHES = {"kinematics": "boomd.benchmarks.kinematics", "baselines": "boomd.benchmarks.baselines", "policy": "boomd.benchmarks.policy", "training": "boomd.benchmarks.training", "cycle": "boomd.benchmarks.cycle", "finish": "boomd.benchmarks.finish", "demo": "boomd.benchmarks.demo", "faults": "boomd.benchmarks.faults", "log-encoding": "boomd.benchmarks.log_encoding", "fuzz": "boomd.benchmarks.fuzz", "flood": "boomd.benchmarks.flood", "soak": "boomd.benchmarks.soak", "vcan": "boomd.benchmarks.vcan"}


def add_parser(sub):
    p = sub.add_parser("bench", help="benchmarks (tables on stdout)")
    p.add_argument("name", choices=sorted(BENCHES))
    p.add_argument("--repeat", type=int, default=5, help="repetitions per row (the best is reported)")
    p.add_argument("--json", metavar="OUT", help="also write the table as JSON")
    p.add_argument("--controller", action="append", default=[], metavar="SPEC",
                   help="a further controller for the benchmark's rows, e.g. policy:PATH (repeatable; "
                        "benchmarks that take controllers: baselines)")
    p.set_defaults(handler=run)


def run(args) -> int:
    module = importlib.import_module(BENCHES[args.name])
    if getattr(args, "controller", None) and not getattr(module, "TAKES_CONTROLLERS", False):
        raise SystemExit(f"boomd bench {args.name}: --controller is not taken by this benchmark "
                         "(benchmarks that take controllers: "
                         + ", ".join(n for n, m in sorted(BENCHES.items())
                                     if getattr(importlib.import_module(m), "TAKES_CONTROLLERS", False)) + ")")
    return module.run(args)
