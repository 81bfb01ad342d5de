"""`boomd train`: train a policy with one of the off-policy algorithms (learn/, torch).

torch is imported only when the command runs, so `boomd --help` works without it.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

from boomd.errors import BoomdError
from boomd.task import REPRESENTATIONS, SCALINGS

# algorithm name -> module with train(cfg, out_dir, resume, progress, command, iterations) -> dict.
# A trainer outside the off-policy loop (e.g. a model-based one) adds one line here.
TRAINERS = {
    "dsac-t": "learn.loop",
    "sac": "learn.loop",
    "td3": "learn.loop",
    "ddpg": "learn.loop",
    "bptt": "learn.bptt",  # model-based: back-propagation through the kinematic model (SPEC §12)
}


def add_parser(sub):
    p = sub.add_parser("train", help="train a hole-seeking policy (needs the learn extra: torch)")
    p.add_argument("--algo", choices=sorted(TRAINERS), default="dsac-t")
    p.add_argument("--repr", dest="representation", choices=REPRESENTATIONS, default="dh-preview",
                   help="observation representation (SPEC §3; default %(default)s)")
    p.add_argument("--scaling", choices=SCALINGS, help="observation scaling (default precision)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--iterations", type=int, help="critic gradient steps (default 50000, the paper's)")
    p.add_argument("--out", help="run directory (default runs/ALGO-REPR-sSEED); a run of the same configuration "
                                 "there continues from its newest checkpoint, one of another is refused")
    p.add_argument("--resume", metavar="CKPT", help="continue a run from a checkpoint exactly (its config is used)")
    p.add_argument("--config", metavar="YAML", help="configuration file (keys of learn.config.TrainConfig)")
    p.add_argument("--reward", choices=("paper", "shaped"), help="the paper's reward or the shaped one")
    p.add_argument("--domain-randomization", action="store_true", default=None,
                   help="valve lag, gain error, dead time, encoder noise (SPEC §9)")
    p.add_argument("--backend", choices=("kinematic", "mujoco"), help="training environment (default kinematic)")
    p.add_argument("--env-steps-per-iter", type=int, help="transitions per iteration (= batched envs; default 20)")
    p.add_argument("--warmup", type=int, help="random-action samples before the first iteration (default 10000)")
    p.add_argument("--horizon", type=int, help="training episode length (default 600)")
    p.add_argument("--eval-every", type=int)
    p.add_argument("--threads", type=int, help="torch threads (default 1)")
    p.add_argument("--device", help="torch device (default cpu)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run)


def _require_torch():
    try:
        import torch  # noqa: F401
    except ImportError:
        raise BoomdError("training needs torch: install the learn extra (pip install -e '.[learn]')") from None


def config_from_args(args):
    from learn.config import TrainConfig

    cfg = TrainConfig.from_yaml(args.config) if args.config else TrainConfig()
    return cfg.replace(algo=args.algo, representation=args.representation, scaling=args.scaling, seed=args.seed,
                       iterations=args.iterations, reward=args.reward, domain_randomization=args.domain_randomization,
                       backend=args.backend, env_steps_per_iter=args.env_steps_per_iter, warmup=args.warmup,
                       horizon=args.horizon, eval_every=args.eval_every, threads=args.threads, device=args.device)


def run(args) -> int:
    _require_torch()
    from boomd.progress import Progress
    from learn.export import command_line

    if args.resume:
        if not Path(args.resume).exists():
            raise BoomdError(f"{args.resume}: no such checkpoint")
        cfg, out = None, args.out
        label = f"resume {Path(args.resume).name}"
    else:
        cfg = config_from_args(args)
        out = args.out or f"runs/{cfg.algo}-{cfg.representation}-s{cfg.seed}"
        label = f"{cfg.algo} {cfg.representation} s{cfg.seed}"
    bar = None

    def progress(trainer, rate):
        nonlocal bar
        if bar is None:
            bar = Progress(trainer.cfg.iterations, label, enabled=not args.quiet)
            bar.done = trainer.iteration - trainer.cfg.log_every
        st, ev = trainer.train_stats(), trainer.evals[-1]
        bar.update(trainer.iteration - bar.done,
                   f"{rate:5.1f} it/s  return {st['train_return']:8.1f}  ε {st['train_current_mm']:6.1f}/"
                   f"{st['train_preview_mm']:6.1f} mm  (eval {ev['current_mm']:.1f}/{ev['preview_mm']:.1f} mm)")

    module = importlib.import_module(TRAINERS[args.algo if cfg is None else cfg.algo])
    kw = {"log": lambda m: print(m, file=sys.stderr)} if module.__name__ == "learn.loop" else {}
    result = module.train(cfg, out, resume=args.resume, progress=progress, command=command_line(),
                          iterations=args.iterations, **kw)
    if bar:
        bar.close()
    print(f"run {result['run_dir']}: {result['iterations']} iterations in {result['wall_time_s']:.0f} s; "
          f"eval on {result['episodes']} held-out targets: return {result['return']:.1f}, "
          f"ε_current {result['current_mm']:.2f} mm, ε_preview {result['preview_mm']:.2f} mm, "
          f"both ≤ 10 mm in {100 * result['within_10mm']:.0f} %", file=sys.stderr)
    return 0
