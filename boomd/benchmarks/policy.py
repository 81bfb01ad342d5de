"""Decision time of the numpy policy runtime for one observation (target ≤ 0.05 ms; the paper's in boomd.paper).

Rows: the network alone (`Policy.act` on a ready observation) — the figure the target is about —
and the whole control-cycle computation of `policy:…` (FK + observation + network). Uses the
shipped policy when it is there, else a random 2×256 actor of the same shape (said in the table).
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from boomd import paper
from boomd.model import default_model
from boomd.plans import sample_holes
from boomd.policy import DEFAULT_POLICY_NAME, Policy, PolicyController, resolve_policy_path
from boomd.task import ObservationLayout

TARGET_MS = 0.05


def _best_ms_per_call(fn, n: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e3


def random_policy(model, layout: ObservationLayout, hidden=(256, 256), seed: int = 0) -> Policy:
    rng = np.random.default_rng(seed)
    sizes = [layout.dim, *hidden, model.n_joints]
    layers = [(rng.normal(0, 1 / np.sqrt(i), (o, i)), np.zeros(o)) for i, o in zip(sizes[:-1], sizes[1:])]
    return Policy(layers, "relu", layout, model.a_max.copy(), {}, "", "random")


def run(args) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    model = default_model()
    # Many short repetitions, best kept: on a shared machine the best one is the machine's own speed.
    repeat = 10 * max(1, getattr(args, "repeat", 5))
    try:
        controller = PolicyController(model, "default")
        policy, which = controller.policy, f"shipped {resolve_policy_path('default').name}"
    except Exception as exc:  # noqa: BLE001 - fall back to a same-shaped network, and say so
        policy = random_policy(model, ObservationLayout())
        controller = None
        which = f"random 2×256 (no {DEFAULT_POLICY_NAME}: {exc})"
    hole = sample_holes(np.random.default_rng(0), 1)[0]
    q = np.zeros(model.n_joints)
    obs = policy.layout.build(model, q, hole.collar_mm, hole.toe_mm, face_x_mm=hole.collar_mm[0])
    rows = [("network only: Policy.act(obs), one observation", _best_ms_per_call(lambda: policy.act(obs), 200, repeat))]
    batch = np.repeat(obs[None], 256, 0)
    rows.append(("network only, batch of 256 (per observation)", _best_ms_per_call(lambda: policy.act(batch), 5, repeat) / 256))
    if controller is not None:
        rows.append(("control cycle: FK + observation + network", _best_ms_per_call(lambda: controller.command(q, hole), 100, repeat)))
    print(f"policy: {which}; layers {[list(w.shape) for w, _ in policy.layers]}, activation {policy.activation}, float32")
    print("| case | ms per decision |")
    print("|---|---:|")
    for name, ms in rows:
        print(f"| {name} | {ms:.4f} |")
    single = rows[0][1]
    verdict = "meets" if single <= TARGET_MS else "MISSES"
    print(f"\ndecision time {single:.4f} ms per step for one observation — {verdict} the target of ≤ {TARGET_MS} ms "
          f"(paper: {paper.DECISION_MS} ms)")
    if getattr(args, "json", None):
        with open(args.json, "w") as fh:
            json.dump({"policy": which, "rows": [{"case": n, "ms": ms} for n, ms in rows], "target_ms": TARGET_MS}, fh, indent=2)
    return 0 if single <= TARGET_MS else 1
