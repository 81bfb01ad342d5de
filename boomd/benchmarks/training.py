"""Training throughput per algorithm: full loop iterations per second (one batched env step of
20 transitions + one gradient step at batch 256, 2×256 networks), one torch thread, and the
projected wall time of the paper's 5×10⁴ iterations. Target: DSAC-T in ≤ 15 minutes.

Set BOOMD_TRAIN_DEVICE=cuda to measure on a GPU. torch is imported only when this runs.
"""

from __future__ import annotations

import json
import os
import statistics
import time

TARGET_S = 15 * 60
PAPER_ITERATIONS = 50_000
CHUNK = 100


def run(args) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch
    except ImportError:
        from boomd.errors import BoomdError

        raise BoomdError("the training benchmark needs torch: install the learn extra (pip install -e '.[learn]')") from None
    from learn.config import TrainConfig
    from learn.loop import Trainer

    device = os.environ.get("BOOMD_TRAIN_DEVICE", "cpu")
    threads = 1
    rows = []
    for algo in ("dsac-t", "sac", "td3", "ddpg"):
        cfg = TrainConfig(algo=algo, warmup=2560, threads=threads, device=device)
        tr = Trainer(cfg, None)
        for _ in range(20):  # warm caches and allocator
            tr.train_iteration()
        rates = []
        for _ in range(max(1, args.repeat)):
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            for _ in range(CHUNK):
                tr.train_iteration()
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            rates.append(CHUNK / (time.perf_counter() - t0))
        best, med = max(rates), statistics.median(rates)
        rows.append({"algo": algo, "best_it_per_s": best, "median_it_per_s": med,
                     "env_steps_per_s": best * cfg.env_steps_per_iter,
                     "projected_50k_min_best": PAPER_ITERATIONS / best / 60, "projected_50k_min_median": PAPER_ITERATIONS / med / 60})
    from learn.export import cpu_name

    print(f"device: {device} ({cpu_name() if device == 'cpu' else torch.cuda.get_device_name()}), torch threads: {threads}, "
          f"{args.repeat} chunks of {CHUNK} iterations (machine shared: best and median chunk)\n")
    print("| algorithm | iterations/s (best) | iterations/s (median) | transitions/s | 5×10⁴ iterations, projected (best / median) |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['algo']} | {r['best_it_per_s']:.1f} | {r['median_it_per_s']:.1f} | {r['env_steps_per_s']:,.0f} | "
              f"{r['projected_50k_min_best']:.1f} / {r['projected_50k_min_median']:.1f} min |")
    dsac = rows[0]
    ok = dsac["projected_50k_min_best"] * 60 <= TARGET_S
    print(f"\nDSAC-T: 5×10⁴ iterations in {dsac['projected_50k_min_best']:.1f} min (best chunk) — "
          f"{'meets' if ok else 'MISSES'} the target of {TARGET_S // 60} min")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"device": device, "threads": threads, "rows": rows}, fh, indent=2)
    return 0 if ok else 1
