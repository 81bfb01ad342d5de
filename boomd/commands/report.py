"""`boomd report LOG -o DIR`: PNG figures and one self-contained HTML page of a daemon run (boomd.report)."""

from __future__ import annotations


def add_parser(sub):
    p = sub.add_parser("report", help="figures and an HTML page of a daemon log (positions, rates, errors, timing, states)")
    p.add_argument("logs", nargs="+", metavar="LOG", help="an MCAP file, or a folder of one run's rotated files")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="where the PNGs and report.html go")
    p.set_defaults(handler=run)


def run(args) -> int:
    from boomd.report import write_report

    for path in write_report(args.logs, args.out):
        print(path)
    return 0
