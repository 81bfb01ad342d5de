"""`boomd export RUN --out policies/NAME.npz`: a training run → the one policy file the daemon loads.

numpy only (learn.export needs no torch); also writes NAME.onnx, checked against the numpy runtime.
"""

from __future__ import annotations

import json

from boomd.model import load_model


def add_parser(sub):
    p = sub.add_parser("export", help="export a training run's policy (one .npz, plus an ONNX twin)")
    p.add_argument("run", metavar="RUN", help="training run directory (holds run.json and policy_layers.npz)")
    p.add_argument("--out", required=True, help="policy file to write, e.g. policies/NAME.npz")
    p.add_argument("--eval", action="append", default=[], metavar="JSON",
                   help="a `boomd eval --json` result to embed as evaluation figures (repeatable)")
    p.add_argument("--average", metavar="LABEL",
                   help="export one of the weight averages the run compared (actor_average_candidates; its label "
                        "as the sweep's tables give it) instead of its evaluated actor")
    p.add_argument("--no-onnx", action="store_true", help="skip the ONNX twin")
    p.add_argument("--model", help="boom model YAML (default: the packaged one)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from learn.export import export_run

    result = export_run(args.run, args.out, load_model(args.model), evals=args.eval, onnx=not args.no_onnx,
                        average=args.average)
    print(f"wrote {result['policy']}  sha256 {result['sha256']}")
    if result.get("onnx"):
        diff = result.get("onnx_max_abs_diff")
        checked = f"max |onnx − numpy| = {diff:.2e}" if diff is not None else "not checked"
        print(f"wrote {result['onnx']}  ({checked})")
    if result.get("note"):
        print(f"note: {result['note']}")
    print(json.dumps({k: result[k] for k in ("weights_sha256",)}))
    return 0
