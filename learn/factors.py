"""The DSAC-T factor study (issue 14, item 1): one choice the paper leaves open at a time, at a
fixed budget, several seeds each, against the defaults; then the table.

    python -m learn.factors list                 # the jobs and which are done
    python -m learn.factors run [--log F]        # run every pending job, one at a time
                                                 # (touch RUNS/STOP: stop after the current job)
    python -m learn.factors table [--results results/factors]   # the table from the run directories
    python -m learn.factors eval-protocol        # the baseline's policies under other evaluations
                                                 # (`run` does it itself when a baseline seed finishes)

Each job trains in its own process (`python -m learn.factors one NAME`), one torch thread, into
runs/factors/NAME. A job is done when its run.json holds the job's configuration by learn.rundir's
rule (missing keys read as today's defaults, so runs made before an option existed still count;
the result-neutral keys are not compared); any other directory is started again. After each job
`run` re-executes itself, so a checkout of newer code (and newer factors) is picked up between
jobs and an interruption loses at most one job.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from learn.config import TrainConfig
from learn.rundir import config_differences

RUNS = Path(os.environ.get("BOOMD_FACTOR_RUNS", "runs/factors"))  # the study's run directories
BUDGET = 10_000                      # iterations per run (the issue: ≥ 10⁴)
SEEDS = (0, 1, 2)
BASE = {"algo": "dsac-t", "representation": "dh-preview", "iterations": BUDGET, "threads": 1}
ENV_STEPS = BUDGET * TrainConfig().env_steps_per_iter  # the baseline's environment steps

# (factor, level, overrides, what it is), in priority order (see jobs()).
FACTORS = [
    ("baseline", "defaults", {}, "today's defaults (precision scaling, mixed starts, 600 steps, 20 env steps and 1 gradient step per iteration, τ 0.005)"),
    ("scaling", "paper", {"scaling": "paper"}, "the paper's observation: scaled joints and δ in metres, no clip(100·δ), clip(1000·δ)"),
    ("start", "home", {"start": "home"}, "every training episode from home (the evaluation's start)"),
    ("start", "random", {"start": "random"}, "every training episode from a random posture"),
    ("horizon", "200", {"horizon": 200}, "200-step training episodes (evaluation stays 600)"),
    ("tau", "0.02", {"tau": 0.02}, "target networks (and ω) 4× faster"),
    ("tau", "0.001", {"tau": 0.001}, "target networks (and ω) 5× slower"),
    ("combined", "paper-home-tau0.001", {"scaling": "paper", "start": "home", "tau": 0.001},
     "the three rows that helped most at seed 0 together: paper scaling, home starts, τ 0.001"),
    ("grad_steps", "2-eqenv", {"grad_steps_per_iter": 2},
     "2 gradient steps per 20 env steps at the baseline's 2×10⁵ env steps (2×10⁴ gradient steps)"),
    ("env_steps", "5-eqgrad", {"env_steps_per_iter": 5}, "5 env steps per iteration, 10⁴ gradient steps (¼ of the data)"),
    ("env_steps", "80-eqgrad", {"env_steps_per_iter": 80}, "80 env steps per iteration, 10⁴ gradient steps (4× the data)"),
    ("env_steps", "80-eqenv", {"env_steps_per_iter": 80, "iterations": ENV_STEPS // 80},
     "80 env steps per iteration at the baseline's 2×10⁵ env steps (2 500 gradient steps)"),
    ("reward_scale", "10", {"reward_scale": 10.0}, "the critic learns 10·r"),
    ("reward_scale", "0.2", {"reward_scale": 0.2}, "the critic learns 0.2·r (GOPS's MuJoCo DSAC-T example)"),
    ("grad_steps", "2-eqgrad", {"grad_steps_per_iter": 2, "iterations": BUDGET // 2},
     "2 gradient steps per 20 env steps, 10⁴ gradient steps (½ of the data)"),
    ("dsac_clip", "off", {"dsac_clip": None}, "σ's target ŷ not clipped to Q ± 3ω"),
    ("dsac_bias", "1.0", {"dsac_bias": 1.0}, "bias 1.0 instead of 0.1 in both gradient coefficients"),
]

# The evaluation protocol: the baseline's final policies evaluated other ways (no training).
# (name, TrainConfig overrides of the evaluation, episodes)
PROTOCOLS = [
    ("default: 100 held-out targets, from home, 600 steps", {}, 100),
    ("the in-training evaluation: first 20 of those targets", {}, 20),
    ("another 100 targets (eval seed 20000003)", {"eval_seed": 20_000_003}, 100),
    ("from mixed starts (half random postures)", {"eval_start": "mixed"}, 100),
    ("from random postures", {"eval_start": "random"}, 100),
    ("300 steps", {"eval_horizon": 300}, 100),
    ("1000 steps", {"eval_horizon": 1000}, 100),
]
PROTOCOL_FILE = "eval-protocol.json"
STOP_FILE = "STOP"  # `run` starts no further job while RUNS/STOP exists (the current one finishes)

# Rows whose seed 0 was worse than every baseline seed: their seeds 1 and 2 run after all others
# (the machine is shared; a 10⁴-iteration run took 100–230 s).
LATER = {("start", "random"), ("horizon", "200"), ("tau", "0.02"), ("env_steps", "5-eqgrad"), ("reward_scale", "0.2")}


def job_name(factor: str, level: str, seed: int) -> str:
    return f"{factor}-{level}-s{seed}"


def jobs() -> list[dict]:
    """Every (row, seed); the queue order: the baseline's seeds first (the noise every row is read
    against), then seed 0 of every row, then seeds 1 and 2 row by row (the combined row all its
    seeds in its place), those of the LATER rows last."""
    out = []
    rows = [f for f in FACTORS if f[0] not in ("baseline", "combined")]
    order = ([(s, f) for f in FACTORS if f[0] == "baseline" for s in SEEDS] + [(SEEDS[0], f) for f in rows]
             + [(s, f) for f in FACTORS if f[0] != "baseline" and (f[0], f[1]) not in LATER
                for s in (SEEDS if f[0] == "combined" else SEEDS[1:])]
             + [(s, f) for f in rows if (f[0], f[1]) in LATER for s in SEEDS[1:]])
    for seed, (factor, level, over, what) in order:
        cfg = TrainConfig.from_dict({**BASE, **over, "seed": seed})
        out.append({"name": job_name(factor, level, seed), "factor": factor, "level": level, "seed": seed,
                    "what": what, "config": cfg.to_dict()})
    return out


def finished(job: dict) -> dict | None:
    """The job's finished run (its run.json), or None: not run, or a run of another configuration
    by learn.rundir's rule (the same rule a sweep or `boomd train` continues by)."""
    path = RUNS / job["name"] / "run.json"
    if not path.exists():
        return None
    run = json.loads(path.read_text())
    return None if config_differences(run.get("config", {}), job["config"]) else run


def run_one(name: str) -> None:
    from learn.loop import train

    job = next(j for j in jobs() if j["name"] == name)
    out = RUNS / name
    if out.exists():
        shutil.rmtree(out)  # an unfinished or mismatching run: start it again
    cfg = TrainConfig.from_dict(job["config"])
    train(cfg, out, command=f"python -m learn.factors one {name}")


def eval_protocol() -> dict:
    """Evaluate each finished baseline run's final policy under every PROTOCOLS entry."""
    import torch

    from boomd.model import default_model
    from boomd.task import ObservationLayout
    from learn.algos import make_agent
    from learn.loop import evaluate_policy

    model = default_model()
    out = {}
    for job in jobs():
        run = finished(job) if job["factor"] == "baseline" else None
        if not run:
            continue
        cfg = TrainConfig.from_dict(job["config"])
        state = torch.load(RUNS / job["name"] / "checkpoints" / f"iter_{cfg.iterations:07d}.pt",
                           map_location="cpu", weights_only=False)
        agent = make_agent(cfg.algo, ObservationLayout(cfg.representation, cfg.scaling).dim, model.n_joints, cfg)
        agent.load_state_dict(state["agent"])

        def act(obs):
            return agent.act(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)

        out[job["name"]] = {name: evaluate_policy(act, cfg.replace(**over), model, n) for name, over, n in PROTOCOLS}
    return out


def _protocol_stale() -> bool:
    path = RUNS / PROTOCOL_FILE
    have = set(json.loads(path.read_text())) if path.exists() else set()
    return {j["name"] for j in jobs() if j["factor"] == "baseline" and finished(j)} != have


def run_all(log: Path | None) -> int:
    """Run the first pending job in a child process, then re-execute (newer code between jobs)."""
    if _protocol_stale():
        rc = subprocess.call([sys.executable, "-m", "learn.factors", "eval-protocol"])
        _log(log, f"eval-protocol rc={rc}")
    pending = [j for j in jobs() if not finished(j)]
    if not pending:
        _log(log, "all jobs finished")
        return 0
    if (RUNS / STOP_FILE).exists():
        _log(log, f"{RUNS / STOP_FILE} exists: stopping with {len(pending)} jobs pending")
        return 0
    job = pending[0]
    _log(log, f"start {job['name']} ({len(pending)} pending)")
    t0 = time.time()
    rc = subprocess.call([sys.executable, "-m", "learn.factors", "one", job["name"]])
    done = finished(job)
    if rc != 0 or not done:
        _log(log, f"FAILED {job['name']} rc={rc}; stopping")
        return 1
    ev = done["eval"]
    _log(log, f"done {job['name']}: {ev['current_mm']:.1f} / {ev['preview_mm']:.1f} mm, "
              f"train {done['wall_time_s']:.0f} s, process {time.time() - t0:.0f} s")
    os.execv(sys.executable, [sys.executable, "-m", "learn.factors", "run"] + (["--log", str(log)] if log else []))
    return 0


def _log(log: Path | None, msg: str) -> None:
    line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}"
    print(line, flush=True)
    if log:
        with open(log, "a") as fh:
            fh.write(line + "\n")


# --- the table -------------------------------------------------------------------------------

BEGIN, END = "<!-- factors table: generated by python -m learn.factors table -->", "<!-- end of the generated table -->"


def collect() -> dict:
    """Every job's outcome from the run directories (None: not run), and the protocol results."""
    runs = []
    for job in jobs():
        run = finished(job)
        base = TrainConfig.from_dict({**BASE, "seed": job["seed"]}).to_dict()
        rec = {k: job[k] for k in ("name", "factor", "level", "seed", "what")}
        rec["changes"] = {k: val for k, val in job["config"].items() if base[k] != val}  # vs the baseline
        if run:
            rec.update(eval=run["eval"], wall_time_s=run["wall_time_s"], iterations=run["iterations"],
                       env_steps=run["env_steps"], source_revision=run.get("source_revision"),
                       cpu=run.get("cpu"), torch_threads=run.get("torch_threads"))
        runs.append(rec)
    path = RUNS / PROTOCOL_FILE
    return {"budget_iterations": BUDGET, "baseline": BASE, "runs": runs,
            "eval_protocol": json.loads(path.read_text()) if path.exists() else {}}


def _ms(x: np.ndarray) -> str:
    return f"{x.mean():.1f}" + (f" ± {x.std(ddof=1):.1f}" if len(x) > 1 else "")


def render(data: dict) -> str:
    rows: dict[tuple, list] = {}
    for rec in data["runs"]:
        rows.setdefault((rec["factor"], rec["level"]), []).append(rec)

    def stats(recs):
        done = [r for r in recs if "eval" in r]
        return (done, np.array([r["eval"]["current_mm"] for r in done]),
                np.array([r["eval"]["preview_mm"] for r in done]))

    base_by_seed = {r["seed"]: r["eval"] for r in rows[("baseline", "defaults")] if "eval" in r}
    lines = ["| factor | level | per seed ε_current / ε_preview (mm) | mean ± sd ε_current | mean ± sd ε_preview | "
             "change vs the baseline on the same seeds (current / preview) | within 10 mm | iterations / env steps | train wall s per run |",
             "|---|---|---|---|---|---|---|---|---|"]
    missing = []
    for (factor, level), recs in rows.items():
        done, c, p = stats(recs)
        missing += [r["name"] for r in recs if "eval" not in r]
        if not done:
            lines.append(f"| {factor} | {level} | not run | | | | | | |")
            continue
        seeds = ", ".join(f"s{r['seed']} {r['eval']['current_mm']:.1f} / {r['eval']['preview_mm']:.1f}" for r in done)
        paired = [base_by_seed[r["seed"]] for r in done if r["seed"] in base_by_seed]  # the baseline on the same seeds
        vs = "—" if factor == "baseline" or len(paired) < len(done) else (
            f"{100 * (c.mean() / np.mean([b['current_mm'] for b in paired]) - 1):+.0f} % / "
            f"{100 * (p.mean() / np.mean([b['preview_mm'] for b in paired]) - 1):+.0f} %")
        within = np.mean([r["eval"]["within_10mm"] for r in done])
        wall = np.mean([r["wall_time_s"] for r in done])
        lines.append(f"| {factor} | {level} | {seeds} | {_ms(c)} | {_ms(p)} | {vs} | {100 * within:.0f} % | "
                     f"{done[0]['iterations']} / {done[0]['env_steps']:,} | {wall:.0f} |")
    out = "\n".join(lines) + "\n"
    if missing:
        out += f"\nMissing (not run yet): {', '.join(missing)}.\n"
    levels = {(r["factor"], r["level"]): r for r in data["runs"]}
    out += "\nLevels (configuration keys changed from the baseline):\n\n" + "\n".join(
        f"- **{f} {lv}**: {r['what']}" + (f" — `{json.dumps(r['changes'])}`" if r["changes"] else "")
        for (f, lv), r in levels.items()) + "\n"
    proto = data["eval_protocol"]
    if proto:
        names = sorted(proto)
        out += ("\nThe evaluation protocol: the baseline's final policies (" + ", ".join(names) + ") evaluated "
                "other ways, no training.\n\n| evaluation | per seed ε_current / ε_preview (mm) | mean ε_current / "
                "ε_preview | within 10 mm |\n|---|---|---|---|\n")
        for name, _, _ in PROTOCOLS:
            got = [proto[r][name] for r in names if name in proto[r]]
            if got:
                c = np.mean([g["current_mm"] for g in got])
                p = np.mean([g["preview_mm"] for g in got])
                w = np.mean([g["within_10mm"] for g in got])
                seeds = ", ".join(f"{g['current_mm']:.1f} / {g['preview_mm']:.1f}" for g in got)
                out += f"| {name} | {seeds} | {c:.1f} / {p:.1f} | {100 * w:.0f} % |\n"
    return out


def write_results(out_dir: Path) -> str:
    """results/factors: runs.json (what the table is made from) and the table inside README.md
    between the markers (the prose around it is kept)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    data = collect()
    (out_dir / "runs.json").write_text(json.dumps(data, indent=1) + "\n")
    text = render(data)
    readme = out_dir / "README.md"
    block = f"{BEGIN}\n\n{text}\n{END}"
    old = readme.read_text() if readme.exists() else f"# The DSAC-T factor study\n\n{BEGIN}\n{END}\n"
    if BEGIN in old and END in old:
        new = old[:old.index(BEGIN)] + block + old[old.index(END) + len(END):]
    else:
        new = old.rstrip("\n") + "\n\n" + block + "\n"
    readme.write_text(new)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m learn.factors", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list")
    r = sub.add_parser("run")
    r.add_argument("--log", type=Path)
    o = sub.add_parser("one")
    o.add_argument("name")
    sub.add_parser("eval-protocol")
    t = sub.add_parser("table")
    t.add_argument("--results", type=Path, help="write runs.json and the table in README.md there")
    args = ap.parse_args(argv)
    if args.cmd == "list":
        for j in jobs():
            print(("done " if finished(j) else "     ") + j["name"])
    elif args.cmd == "run":
        return run_all(args.log)
    elif args.cmd == "one":
        run_one(args.name)
    elif args.cmd == "eval-protocol":
        (RUNS / PROTOCOL_FILE).write_text(json.dumps(eval_protocol(), indent=1))
    elif args.cmd == "table":
        print(write_results(args.results) if args.results else render(collect()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
