"""The paper's experiment grid: Table I (four algorithms × seeds, DH+preview) and Table III
(the four representations × seeds, DSAC-T), run in worker processes on this machine
(concurrent.futures) or as tasks on an existing Ray cluster, then the tables and the
learning-curve figure with 95 % confidence bands.

A sweep can be continued: a finished run is collected, not run again, and an interrupted one
continues from its last checkpoint, but only when its recorded configuration equals the job's
(learn.rundir; a run directory of another configuration stops the sweep before anything runs,
naming the runs and the keys). On a Ray cluster the output directory must be one path that
every node sees (this machine's own local cluster, or a shared file system).
"""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from boomd import paper

ALGOS = ("dsac-t", "sac", "td3", "ddpg")
REPRS = ("dh-preview", "dh-nonpreview", "cart-preview", "cart-nonpreview")
TABLES = ("table1", "table3")

T95 = {2: 12.706, 3: 4.303, 4: 3.182, 5: 2.776, 6: 2.571, 7: 2.447, 8: 2.365, 9: 2.306, 10: 2.262}


def jobs(tables, seeds, base: dict, algos=ALGOS, reprs=REPRS) -> list[dict]:
    """One job per distinct (algo, representation, seed); DSAC-T on DH+preview serves both tables.
    `algos`/`reprs` restrict Table I's rows and Table III's rows."""
    out, seen = [], set()
    for table in tables:
        pairs = [(a, "dh-preview") for a in algos] if table == "table1" else [("dsac-t", r) for r in reprs]
        for algo, rep in pairs:
            for seed in seeds:
                key = (algo, rep, seed)
                if key not in seen:
                    seen.add(key)
                    out.append({**base, "algo": algo, "representation": rep, "seed": int(seed)})
    return out


def run_name(job: dict) -> str:
    return f"{job['algo']}-{job['representation']}-s{job['seed']}"


# what results.json holds per run (besides its job and name)
RESULT_KEYS = ("return", "current_mm", "preview_mm", "within_10mm", "wall_time_s", "iterations", "resumed_at", "curve")


def run_job(job: dict, runs_dir: str, command: str | None = None) -> dict:
    """Train one configuration (in a worker process or a Ray task), continuing its run directory
    when it holds an interrupted run of it, and return its summary. Only the newest checkpoint
    is kept (it carries the replay buffer: 146 MB for a DH run's 10⁶ transitions, 210 MB Cartesian)."""
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from learn.config import TrainConfig
    from learn.loop import train

    cfg = TrainConfig.from_dict(job)
    out = Path(runs_dir) / run_name(job)
    result = train(cfg, out, command=command, keep_checkpoints=1)
    return summary(job, result)


def summary(job: dict, result: dict) -> dict:
    """A run's row in results.json; `online` only where an averaged actor was evaluated (actor_average_iterations),
    `candidates` only where averaging windows were compared (actor_average_candidates)."""
    return {"job": job, "name": run_name(job), **{k: result[k] for k in RESULT_KEYS},
            **{k: result[k] for k in ("online", "candidates") if result.get(k)}}


def _die_with_parent() -> None:
    """In a worker process: end with the sweep that started it. A worker outliving a killed
    sweep would go on training in its run directory, and the next sitting would find it busy
    (learn.rundir.locked); this way it stops, and that run continues from its checkpoint."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG (Linux)
    except (OSError, AttributeError):
        pass


def _prior(job: dict, runs_dir: Path):
    """What the job's run directory holds: ("finished", summary), ("partial", checkpoint), or
    None (nothing yet). Raises learn.rundir.RunMismatch for a run of another configuration."""
    from learn.config import TrainConfig
    from learn.rundir import check_run_dir, finished_result

    run_dir = runs_dir / run_name(job)
    ckpt = check_run_dir(run_dir, TrainConfig.from_dict(job))
    done = finished_result(run_dir, job["iterations"])
    if done:
        return "finished", summary(job, done)
    return ("partial", ckpt) if ckpt else None


def run_sweep(job_list, out_dir, workers: int = 1, ray_address: str | None = None, command=None, log=print,
              reuse=()) -> list[dict]:
    """`reuse`: finished summaries from an earlier results.json (`load_reuse`), taken for the jobs
    they were made with and not run again."""
    out_dir = Path(out_dir)
    runs_dir = out_dir / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    from boomd.errors import BoomdError

    results, todo, partial = _survey(job_list, runs_dir, "nothing was run", reuse)
    if results or partial:
        log(f"{len(results)} runs already finished in {runs_dir}; {len(todo)} to run"
            + (f", {len(partial)} of them continuing from a checkpoint: {', '.join(partial)}" if partial else ""))
    t0 = time.monotonic()

    def report(res):
        results.append(res)
        k = len(results)
        log(f"[{k}/{len(job_list)}] {res['name']}: return {res['return']:.1f}, ε {res['current_mm']:.1f}/"
            f"{res['preview_mm']:.1f} mm, {res['wall_time_s']:.0f} s  (sweep {time.monotonic() - t0:.0f} s)")

    if ray_address:
        try:
            import ray
        except ImportError:
            raise BoomdError("--ray-address needs ray: pip install -e '.[ray]'") from None
        try:
            ray.init(address=ray_address)
        except ConnectionError as exc:
            raise BoomdError(f"--ray-address {ray_address}: no Ray cluster reached ({exc})") from None
        try:
            task = ray.remote(num_cpus=1)(run_job)
            pending = [task.remote(job, str(runs_dir.resolve()), command) for job in todo]
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                report(ray.get(ready[0]))
        finally:
            ray.shutdown()  # disconnects this driver; the cluster stays up
    elif workers <= 1:
        for job in todo:
            report(run_job(job, str(runs_dir), command))
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=_die_with_parent) as pool:
            futures = [pool.submit(run_job, job, str(runs_dir), command) for job in todo]
            for fut in as_completed(futures):
                report(fut.result())
    write_results(results, out_dir)
    return results


# --- tables and figures -------------------------------------------------------------------

def _ms(values) -> str:
    a = np.asarray(values, float)
    return f"{a.mean():.2f} ± {a.std(ddof=1) if len(a) > 1 else 0.0:.2f}"


def _group(results, key) -> dict:
    out = {}
    for r in results:
        out.setdefault(key(r), []).append(r)
    return out


def _reduction(a, b) -> float:
    """Change of error a relative to b, in % (negative: a is better)."""
    return 100.0 * (a - b) / b


def tables_markdown(results, budget_note: str) -> str:
    lines = [budget_note, ""]
    t1 = _group([r for r in results if r["job"]["representation"] == "dh-preview"], lambda r: r["job"]["algo"])
    if t1:
        lines += ["### Table I — algorithms (DH + preview)", "",
                  "| algorithm | seeds | final return | ε_current [mm] | ε_preview [mm] | both ≤ 10 mm | paper return | paper ε_current | paper ε_preview | per seed ε_current / ε_preview [mm] | train wall s per run |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|"]
        for a in [a for a in ALGOS if a in t1]:
            rs = t1[a]
            p = paper.TABLE1[a]
            lines.append(f"| {a} | {len(rs)} | {_ms([r['return'] for r in rs])} | {_ms([r['current_mm'] for r in rs])} | "
                         f"{_ms([r['preview_mm'] for r in rs])} | {100 * np.mean([r['within_10mm'] for r in rs]):.0f} % | "
                         f"{paper.figure(p['return'], 1)} | {paper.figure(p['current_mm'], 2)} | {paper.figure(p['preview_mm'], 2)} | "
                         f"{_per_seed(rs)} | {np.mean([r['wall_time_s'] for r in rs]):.0f} |")
        lines.append("")
        lines += _online_lines(t1)
    if all(a in t1 for a in ALGOS):
        by_ret = sorted(ALGOS, key=lambda a: -np.mean([r["return"] for r in t1[a]]))
        by_cur = sorted(ALGOS, key=lambda a: np.mean([r["current_mm"] for r in t1[a]]))
        lines += [f"Ranking by final return: {' > '.join(by_ret)} (DSAC-T is #{by_ret.index('dsac-t') + 1} of 4; "
                  f"the paper: dsac-t > sac > td3 > ddpg).",
                  f"Ranking by ε_current: {' < '.join(by_cur)} (DSAC-T is #{by_cur.index('dsac-t') + 1} of 4).",
                  _separation(t1, *by_cur[:2]), ""]
    t3 = _group([r for r in results if r["job"]["algo"] == "dsac-t"], lambda r: r["job"]["representation"])
    if len(t3) > 1 or (t3 and not t1):
        lines += ["### Table III — state representations (DSAC-T)", "",
                  "| representation | seeds | final return | ε_current [mm] | ε_preview [mm] | both ≤ 10 mm | per seed ε_current / ε_preview [mm] | train wall s per run |",
                  "|---|---:|---:|---:|---:|---:|---|---:|"]
        for rep in [rep for rep in REPRS if rep in t3]:
            rs = t3[rep]
            lines.append(f"| {rep} | {len(rs)} | {_ms([r['return'] for r in rs])} | {_ms([r['current_mm'] for r in rs])} | "
                         f"{_ms([r['preview_mm'] for r in rs])} | {100 * np.mean([r['within_10mm'] for r in rs]):.0f} % | "
                         f"{_per_seed(rs)} | {np.mean([r['wall_time_s'] for r in rs]):.0f} |")
        mean = {rep: (np.mean([r["current_mm"] for r in rs]), np.mean([r["preview_mm"] for r in rs])) for rep, rs in t3.items()}
        pairs = {"preview vs non-preview (DH)": ("dh-preview", "dh-nonpreview"),
                 "DH vs Cartesian (preview)": ("dh-preview", "cart-preview")}
        done = {name: ab for name, ab in pairs.items() if ab[0] in mean and ab[1] in mean}
        if done:
            lines += ["", "| ablation | Δ ε_current (here) | Δ ε_preview (here) | paper Δ ε_current | paper Δ ε_preview | direction (current / preview) |",
                      "|---|---:|---:|---:|---:|---|"]
            for name, (a, b) in done.items():
                dc, dp = _reduction(mean[a][0], mean[b][0]), _reduction(mean[a][1], mean[b][1])
                pc, pp = paper.ABLATION[name]
                lines.append(f"| {name} | {dc:+.1f} % | {dp:+.1f} % | {pc:+.1f} % | {pp:+.1f} % | "
                             f"{_direction(dc, pc)} / {_direction(dp, pp)} |")
            lines.append("")
            lines.append("Negative: the paper's choice (preview, DH) has the smaller error.")
        lines.append("")
    lines += _candidate_lines(results)
    if results:
        wall = [r["wall_time_s"] for r in results]
        threads = sorted({r["job"].get("threads") for r in results}, key=str)
        lines += [f"Wall time: {len(wall)} runs, {np.mean(wall):.0f} s per run on average (training and its "
                  f"evaluations; torch threads per run: {', '.join(map(str, threads))}), {sum(wall) / 3600:.2f} h in all.", ""]
    return "\n".join(lines) + "\n"


def _online_lines(groups) -> list[str]:
    """Where the averaged actor is what was evaluated (actor_average_iterations), the online actor's figures on
    the same targets: what the averaging changed, per seed."""
    lines = []
    for name, rs in groups.items():
        online = [r for r in rs if r.get("online")]
        if not online:
            continue
        n = {r["job"].get("actor_average_iterations") for r in online}
        lines.append(f"{name}: the figures above are the actor averaged over about {', '.join(map(str, sorted(n)))} "
                     f"iterations (`actor_average_iterations`). The online actor, on the same targets: "
                     f"{_ms([r['online']['current_mm'] for r in online])} / {_ms([r['online']['preview_mm'] for r in online])} mm "
                     f"({_per_seed([{**r, **r['online']} for r in online])}).")
    return lines + [""] if lines else []


def _separation(groups, first: str, second: str) -> str:
    """Whether the first two on ε_current are apart seed by seed: a ranking of means over five seeds each says
    little where the seeds overlap."""
    worst = max(r["current_mm"] for r in groups[first])
    best = min(r["current_mm"] for r in groups[second])
    return (f"{first}'s worst seed ({worst:.1f} mm) against {second}'s best ({best:.1f} mm): "
            + (f"every {first} seed is below every {second} seed." if worst < best else "their seeds overlap."))


def _candidate_lines(results) -> list[str]:
    """Where runs compared averaging windows (actor_average_candidates): each window's mean over the seeds on the
    validation and the held-out targets, and the window the validation targets choose. The rule is the paper's
    reward, which weighs both errors alike: the smallest ε_current + ε_preview."""
    groups = _group([r for r in results if r.get("candidates")],
                    lambda r: f"{r['job']['algo']} {r['job']['representation']}")
    if not groups:
        return []
    from learn.config import average_label, average_order, compared_key

    lines = ["### Averaging windows compared (`actor_average_candidates`)", "",
             "0 is the online actor; N, an exponential average over about N iterations; uniform:N, the plain mean "
             "over the run's last N iterations. Chosen: the smallest ε_current + ε_preview on the validation targets "
             "(`validation_seed`); the held-out figures are what the choice is reported with.", "",
             "| runs | window [iterations] | seeds | validation ε_current [mm] | validation ε_preview [mm] | "
             "held-out ε_current [mm] | held-out ε_preview [mm] | held-out both ≤ 10 mm | chosen |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for name, rs in groups.items():
        at = {w: [c for r in rs for c in r["candidates"] if compared_key(c) == w]  # exponential first, then plain means
              for w in sorted({compared_key(c) for r in rs for c in r["candidates"]}, key=average_order)}
        score = {n: np.mean([c["validation"]["current_mm"] + c["validation"]["preview_mm"] for c in cs])
                 for n, cs in at.items()}
        chosen = min(score, key=score.get)
        for n, cs in at.items():
            v, h = [c["validation"] for c in cs], [c["held_out"] for c in cs]
            lines.append(f"| {name} | {average_label(n)} | {len(cs)} | {_ms([x['current_mm'] for x in v])} | "
                         f"{_ms([x['preview_mm'] for x in v])} | {_ms([x['current_mm'] for x in h])} | "
                         f"{_ms([x['preview_mm'] for x in h])} | {100 * np.mean([x['within_10mm'] for x in h]):.0f} % | "
                         f"{'**chosen**' if n == chosen else ''} |")
    return lines + [""]


def _direction(here: float, paper: float) -> str:
    """Whether an ablation's change has the paper's sign."""
    return "reproduced" if (here < 0) == (paper < 0) else "reversed"


def _per_seed(rs) -> str:
    """Each seed's final figures, in seed order: what the mean and spread are made of."""
    return ", ".join(f"s{r['job']['seed']}: {r['current_mm']:.1f} / {r['preview_mm']:.1f}"
                     for r in sorted(rs, key=lambda r: r["job"]["seed"]))


def collect(job_list, out_dir, reuse=()) -> tuple[list[dict], list[str]]:
    """The finished runs of a grid, running nothing: (their summaries, the names still missing).
    A grid that spans sittings gets its tables so far; a run of another configuration is refused
    as in run_sweep."""
    runs_dir = Path(out_dir) / "runs"
    results, todo, _ = _survey(job_list, runs_dir, "nothing was collected", reuse)
    if results:
        write_results(results, out_dir)
    return results, [run_name(job) for job in todo]


def load_reuse(path) -> list[dict]:
    """The finished runs recorded in a results.json (this module's own format), to be taken instead
    of run again: the run directories are scratch (git-ignored, one machine's), the committed
    results.json is what a grid that spans machines still has of its finished runs."""
    from boomd.errors import BoomdError

    try:
        rows = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise BoomdError(f"{path}: not a readable results.json ({exc})") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) and {"job", "name", *RESULT_KEYS} <= set(r) for r in rows):
        raise BoomdError(f"{path}: not a sweep's results.json (a list of runs with job, name, {', '.join(RESULT_KEYS)})")
    return rows


def _reused(job: dict, reuse) -> dict | None:
    """The reused summary of this job, if one was made with its configuration (compared as a run
    directory's is: learn.rundir.config_differences); a summary of the same name made otherwise is
    refused (learn.rundir.RunMismatch)."""
    from learn.config import TrainConfig
    from learn.rundir import RunMismatch, config_differences

    for row in reuse:
        if row["name"] == run_name(job):
            diffs = config_differences(row["job"], TrainConfig.from_dict(job).to_dict())
            if diffs:
                raise RunMismatch(f"{run_name(job)} (reused results: {', '.join(diffs)} differ)")
            return summary(job, row)
    return None


def _survey(job_list, runs_dir: Path, refusal: str, reuse=()) -> tuple[list[dict], list[dict], list[str]]:
    """What a grid's run directories (and the reused summaries) hold: (the finished runs'
    summaries, the jobs still to run, the interrupted ones among them with their checkpoints);
    refuses, before anything runs, runs of another configuration, naming them and the keys."""
    from boomd.errors import BoomdError
    from learn.rundir import RunMismatch

    results, todo, partial, refused = [], [], [], []
    for job in job_list:
        try:
            kept = _reused(job, reuse)
            if kept:
                results.append(kept)
                continue
            prior = _prior(job, runs_dir)
        except RunMismatch as exc:
            refused.append(str(exc))
            continue
        if prior and prior[0] == "finished":
            results.append(prior[1])
        else:
            todo.append(job)
            if prior:
                partial.append(f"{run_name(job)} ({prior[1].name})")
    if refused:
        raise BoomdError(f"{len(refused)} of {len(job_list)} runs in {runs_dir} were made with another "
                         f"configuration; {refusal}:\n  " + "\n  ".join(refused))
    return results, todo, partial


def write_results(results, out_dir) -> None:
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "results.json").write_text(json.dumps(results, indent=1) + "\n")


def _band(curves: list[list[dict]], key: str):
    """Mean and 95 % confidence half-width (Student t over seeds) on the shared iterations."""
    its = sorted(set.intersection(*[{int(c["iteration"]) for c in cur} for cur in curves]))
    vals = np.array([[next(c[key] for c in cur if int(c["iteration"]) == it) for it in its] for cur in curves])
    n = len(curves)
    half = T95.get(n, 1.96) * vals.std(0, ddof=1) / math.sqrt(n) if n > 1 else np.zeros(len(its))
    return np.array(its), vals.mean(0), half


def plot_curves(results, path, budget_note: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [("Table I: algorithms (DH + preview)", lambda r: r["job"]["representation"] == "dh-preview", "algo", ALGOS),
              ("Table III: representations (DSAC-T)", lambda r: r["job"]["algo"] == "dsac-t", "representation", REPRS)]
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    for row, (title, keep, field, order) in enumerate(groups):
        by = _group([r for r in results if keep(r)], lambda r: r["job"][field])
        for name in order:
            if name not in by:
                continue
            curves = [r["curve"] for r in by[name]]
            for col, key in enumerate(("return", "current_mm")):
                it, m, h = _band(curves, key)
                ax = axes[row, col]
                ax.plot(it, m, label=f"{name} (n={len(curves)})")
                ax.fill_between(it, m - h, m + h, alpha=0.2)
        axes[row, 0].set(title=title, xlabel="iteration", ylabel="eval return (paper reward)")
        axes[row, 1].set(title=title, xlabel="iteration", ylabel="final ε_current [mm]", yscale="log")
        if by:  # a grid of one table leaves the other row empty
            axes[row, 0].legend(fontsize=8)
    import textwrap

    fig.suptitle(textwrap.fill(f"mean over seeds, 95 % confidence band (Student t). {budget_note}", 140), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)
