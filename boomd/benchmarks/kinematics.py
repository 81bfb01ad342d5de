"""FK throughput for one posture and for batches, and the Jacobian, on one core."""

from __future__ import annotations

import json
import os
import time

import numpy as np

from boomd.kinematics import forward, jacobian
from boomd.model import default_model


def _best_rate(fn, count: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return count / best


def run(args) -> int:
    # One core, as the target says: keep BLAS from spreading the batch over both.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    model = default_model()
    rng = np.random.default_rng(0)
    rows = []
    q1 = rng.uniform(model.q_min, model.q_max)

    def single(n=2000):
        for _ in range(n):
            forward(model, q1).tip_mm
    rows.append(("fk, one posture", 1, _best_rate(single, 2000, args.repeat)))
    for batch in (100, 10_000, 100_000):
        q = rng.uniform(model.q_min, model.q_max, (batch, model.n_joints))
        rows.append((f"fk, batch of {batch}", batch, _best_rate(lambda: forward(model, q).tip_mm, batch, args.repeat)))
    q = rng.uniform(model.q_min, model.q_max, (10_000, model.n_joints))
    rows.append(("jacobian 6×8, batch of 10000", 10_000, _best_rate(lambda: jacobian(model, q, 3000.0), 10_000, args.repeat)))
    print("| case | postures per call | postures / s |")
    print("|---|---:|---:|")
    for name, batch, rate in rows:
        print(f"| {name} | {batch} | {rate:,.0f} |")
    target = 1e5
    batched = max(rate for name, batch, rate in rows if batch >= 10_000 and name.startswith("fk"))
    verdict = "meets" if batched >= target else "MISSES"
    print(f"\nbatched FK: {batched:,.0f} postures/s — {verdict} the target of {target:,.0f}/s on one core")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([{"case": n, "batch": b, "postures_per_s": r} for n, b, r in rows], fh, indent=2)
    return 0 if batched >= target else 1
