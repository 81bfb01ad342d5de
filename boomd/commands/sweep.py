"""`boomd sweep`: the paper's Table I and Table III grids, in parallel worker processes or on
a Ray cluster (`--ray-address`); writes tables.md, results.json and learning_curves.png."""

from __future__ import annotations

import sys
from pathlib import Path

from boomd.errors import BoomdError


def add_parser(sub):
    p = sub.add_parser("sweep", help="the paper's experiment grid (Table I, Table III) with tables and a figure")
    p.add_argument("tables", nargs="*", default=["table1", "table3"], help="table1 and/or table3 (default both)")
    p.add_argument("--seeds", type=int, default=5, help="seeds per configuration (default 5)")
    p.add_argument("--first-seed", type=int, default=0,
                   help="the seeds are FIRST…FIRST+N−1 (default 0): fresh seeds for a confirmation run of a recipe "
                        "chosen on the earlier ones")
    p.add_argument("--iterations", type=int, default=50_000, help="iterations per run (the paper: 50000)")
    p.add_argument("--env-steps-per-iter", type=int, help="transitions per iteration (default 20)")
    p.add_argument("--warmup", type=int, help="random samples before training (default 10000)")
    p.add_argument("--horizon", type=int, help="training episode length (default 600)")
    p.add_argument("--eval-every", type=int, help="iterations between evaluations (default iterations/10)")
    p.add_argument("--checkpoint-every", type=int,
                   help="iterations between checkpoints, from which an interrupted run continues (default: eval-every)")
    p.add_argument("--eval-episodes", type=int, help="targets per periodic evaluation (default 20)")
    p.add_argument("--final-eval-episodes", type=int, help="targets in the final evaluation (default 100)")
    p.add_argument("--reward", choices=("paper", "shaped"), default="paper")
    p.add_argument("--config", metavar="YAML", help="base training settings (keys of learn.config.TrainConfig; the "
                   "grid sets algo, representation and seed, the flags above override)")
    p.add_argument("--algos", nargs="+", choices=("dsac-t", "sac", "td3", "ddpg"), help="Table I rows (default all four)")
    p.add_argument("--reprs", nargs="+", choices=("dh-preview", "dh-nonpreview", "cart-preview", "cart-nonpreview"),
                   help="Table III rows (default all four)")
    p.add_argument("--workers", type=int, default=1, help="worker processes on this machine (one torch thread each)")
    p.add_argument("--ray-address", help="run the jobs on an existing Ray cluster (e.g. auto or ray://HOST:10001)")
    p.add_argument("--out", default="results/sweep",
                   help="output directory (default %(default)s); its finished runs are collected and interrupted ones "
                        "continued, if their configuration is the requested one (else the sweep refuses)")
    p.add_argument("--reuse", metavar="RESULTS_JSON", action="append", default=[],
                   help="finished runs from an earlier results.json (e.g. the committed results/paper-budget one), "
                        "taken for the jobs they were made with and not run again; one of another configuration "
                        "is refused (the run directories are one machine's scratch, results.json travels). "
                        "Repeatable: a grid that spans sittings and tables reuses each file's runs")
    p.add_argument("--list", action="store_true", help="print the jobs and exit")
    p.add_argument("--collect", action="store_true",
                   help="run nothing: write the tables and the figure from the runs already finished in --out "
                        "(a grid that spans sittings: the tables so far, with the missing runs named)")
    p.set_defaults(handler=run)


def run(args) -> int:
    unknown = [t for t in args.tables if t not in ("table1", "table3")]
    if unknown:
        raise BoomdError(f"unknown table {unknown[0]!r}; choose table1 and/or table3")
    from learn import sweep
    from learn.config import TrainConfig
    from learn.export import command_line

    base = {}
    if args.config:
        from boomd.yamlfile import load_yaml_file

        base = dict(load_yaml_file(args.config, "training config") or {})
        grid = sorted({"algo", "representation", "seed"} & set(base))
        if grid:
            raise BoomdError(f"{args.config}: {', '.join(grid)} come from the grid, not the config")
    base |= {"iterations": args.iterations, "eval_every": args.eval_every or max(1, args.iterations // 10),
             "reward": args.reward, "threads": 1}
    for key in ("env_steps_per_iter", "warmup", "horizon", "eval_episodes", "final_eval_episodes"):
        if getattr(args, key) is not None:
            base[key] = getattr(args, key)
    base["checkpoint_every"] = args.checkpoint_every or base["eval_every"]  # only the newest is kept
    cfg = TrainConfig.from_dict(dict(base, algo="dsac-t"))  # validate once, before any worker starts
    if args.first_seed < 0 or args.seeds < 1:
        raise BoomdError(f"--first-seed {args.first_seed} --seeds {args.seeds}: need a first seed ≥ 0 and at least one seed")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    job_list = sweep.jobs(args.tables, seeds, base, args.algos or sweep.ALGOS, args.reprs or sweep.REPRS)
    if args.list:
        for job in job_list:
            print(sweep.run_name(job))
        return 0
    note = budget_note(cfg)
    out = Path(args.out)
    reuse = [row for path in args.reuse for row in sweep.load_reuse(path)]
    if args.collect:
        results, missing = sweep.collect(job_list, out, reuse)
        if not results:
            raise BoomdError(f"{out}: none of the {len(job_list)} runs has finished yet")
        if missing:
            note += (f" PARTIAL: {len(results)} of {len(job_list)} runs finished; not yet run or still running: "
                     f"{', '.join(missing)}.")
    else:
        try:
            import torch  # noqa: F401
        except ImportError:
            raise BoomdError("the sweep needs torch: install the learn extra (pip install -e '.[learn]')") from None
        print(f"{len(job_list)} runs → {args.out} ({'ray ' + args.ray_address if args.ray_address else f'{args.workers} workers'})",
              file=sys.stderr)
        results = sweep.run_sweep(job_list, args.out, args.workers, args.ray_address, command_line(),
                                  log=lambda m: print(m, file=sys.stderr, flush=True), reuse=reuse)
    text = sweep.tables_markdown(results, note)
    (out / "tables.md").write_text(f"Command: `{command_line()}`\n\n" + text)
    sweep.plot_curves(results, out / "learning_curves.png", note)
    print(text)
    print(f"wrote {out / 'tables.md'}, {out / 'learning_curves.png'}, {out / 'results.json'}", file=sys.stderr)
    return 0


def budget_note(cfg) -> str:
    """The tables' budget line: this grid's gradient steps and transitions against the paper's (TrainConfig's
    defaults). SPEC §4: the paper's iteration is one gradient step over 20 environment steps, so a grid of more
    gradient steps per iteration is counted on both."""
    from learn.config import TrainConfig

    full = TrainConfig()
    grads, steps = cfg.iterations * cfg.grad_steps_per_iter, cfg.iterations * cfg.env_steps_per_iter
    paper_grads, paper_steps = full.iterations * full.grad_steps_per_iter, full.iterations * full.env_steps_per_iter
    per_iter = (f" and {cfg.grad_steps_per_iter} gradient steps" if cfg.grad_steps_per_iter != 1 else "")
    if (grads, steps) == (paper_grads, paper_steps):
        verdict = "The paper's budget."
    elif grads <= paper_grads and steps <= paper_steps:
        verdict = (f"REDUCED from the paper's {paper_grads:,} gradient steps and {paper_steps:,} transitions."
                   if cfg.grad_steps_per_iter != 1 else f"REDUCED from the paper's {full.iterations} × {full.env_steps_per_iter}.")
    else:
        verdict = f"MORE than the paper's {paper_grads:,} gradient steps and {paper_steps:,} transitions."
    return (f"Budget: {cfg.iterations} iterations × {cfg.env_steps_per_iter} env steps{per_iter} per iteration "
            f"(= {steps:,} transitions" + (f", {grads:,} gradient steps" if per_iter else "") + f"), warm-up {cfg.warmup}, "
            f"training horizon {cfg.horizon}, reward {cfg.reward}; evaluation: {cfg.final_eval_episodes} held-out targets "
            f"from {cfg.eval_start}, {cfg.eval_horizon} steps. " + verdict)
