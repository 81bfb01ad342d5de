"""What a training run directory already holds, and whether a requested configuration may
continue or reuse it (no torch here: the sweep's driver checks every run before a worker starts).

A run is the same run only if its recorded configuration equals the requested one on every
key of `TrainConfig` except RESULT_NEUTRAL_KEYS. A mismatch is refused with the differing keys
named, never silently reused, continued or overwritten.
"""

from __future__ import annotations

import contextlib
import json
import re
from pathlib import Path

from boomd.errors import BoomdError

# The one list of TrainConfig keys that cannot change what a run computes (its networks, its
# evaluations, its curve): how often it logs and checkpoints, and how many torch threads it
# uses (speed only; more than one thread may change the last bits of float sums). Every
# other key, including any added later, must match for a run to be reused or continued.
RESULT_NEUTRAL_KEYS = ("threads", "log_every", "checkpoint_every")

CHECKPOINT_DIR = "checkpoints"
CONFIG_YAML = "config.yaml"
LOCK_FILE = ".lock"
_CKPT = re.compile(r"iter_(\d+)\.pt$")


class RunMismatch(BoomdError):
    """A run directory holds a run of another configuration."""


class RunBusy(BoomdError):
    """Another process is training in this run directory."""


@contextlib.contextmanager
def locked(run_dir):
    """Hold an flock on RUN/.lock while training there: a second trainer on the same directory
    (an orphaned sweep worker, a second sitting started too early) stops at once instead of
    interleaving writes. The kernel drops the lock when its process dies, so a kill leaves
    none behind; the file itself is never written (a refused start changes nothing)."""
    import fcntl

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / LOCK_FILE).open("a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunBusy(f"{run_dir} is being trained by another process (it holds {LOCK_FILE}); "
                          f"wait for it or stop it, then start again") from None
        yield


def checkpoint_name(iteration: int) -> str:
    return f"iter_{iteration:07d}.pt"


def checkpoints(run_dir) -> list[tuple[int, Path]]:
    """The run's checkpoints as (iteration, path), oldest first."""
    return checkpoint_files(Path(run_dir) / CHECKPOINT_DIR)


def checkpoint_files(directory) -> list[tuple[int, Path]]:
    """The iter_N.pt files in a directory, oldest first (half-written `.tmp` files are not
    checkpoints: a checkpoint is renamed into place only once complete)."""
    d = Path(directory)
    if not d.is_dir():
        return []
    return sorted((int(m.group(1)), p) for p in d.iterdir() if (m := _CKPT.fullmatch(p.name)))


def latest_checkpoint(run_dir) -> Path | None:
    found = checkpoints(run_dir)
    return found[-1][1] if found else None


def recorded_config(run_dir) -> tuple[dict, Path] | None:
    """The configuration a run directory was last trained with, and the file it comes from:
    config.yaml (written when each sitting starts), else run.json's `config`; None if neither."""
    from learn.export import RUN_JSON

    run_dir = Path(run_dir)
    yaml_path, json_path = run_dir / CONFIG_YAML, run_dir / RUN_JSON
    if yaml_path.exists():
        import yaml

        try:
            data = yaml.safe_load(yaml_path.read_text())
        except yaml.YAMLError as exc:
            raise BoomdError(f"{yaml_path}: unreadable ({exc}); remove the run directory to train it again") from None
        return (data or {}), yaml_path
    if json_path.exists():
        try:
            return json.loads(json_path.read_text()).get("config", {}), json_path
        except json.JSONDecodeError as exc:
            raise BoomdError(f"{json_path}: unreadable ({exc}); remove the run directory to train it again") from None
    return None


def config_differences(recorded: dict, requested: dict) -> dict[str, tuple]:
    """{key: (recorded value, requested value)} for every key outside RESULT_NEUTRAL_KEYS whose
    values differ. A key the record lacks counts at its default: it was added to TrainConfig
    after the run was made, which therefore ran with the behaviour the default keeps."""
    from learn.config import TrainConfig

    defaults = _plain(TrainConfig().to_dict())
    rec, req = {**defaults, **_plain(recorded)}, _plain(requested)
    missing = object()
    out = {}
    for key in sorted(set(rec) | set(req)):
        if key in RESULT_NEUTRAL_KEYS:
            continue
        a, b = rec.get(key, missing), req.get(key, missing)
        if a != b:
            out[key] = (None if a is missing else a, None if b is missing else b)
    return out


def _plain(d: dict) -> dict:
    """As JSON would store it (tuples → lists), so YAML-, JSON- and dataclass-born dicts compare."""
    return json.loads(json.dumps(d))


def mismatch_message(run_dir, source: Path, diffs: dict[str, tuple]) -> str:
    shown = "; ".join(f"{k}: {a!r} there, {b!r} requested" for k, a, b in ((k, *v) for k, v in diffs.items()))
    return (f"{run_dir} holds a run of another configuration ({source.name}: {shown}); it is not reused — "
            f"choose another output directory, or remove that one to train it again")


def check_run_dir(run_dir, cfg) -> Path | None:
    """The checkpoint a run of `cfg` in `run_dir` continues from (None: it starts from zero).
    Raises RunMismatch when the directory records another configuration."""
    run_dir = Path(run_dir)
    found = recorded_config(run_dir)
    if found is None:
        if latest_checkpoint(run_dir) is not None:
            raise RunMismatch(f"{run_dir} has checkpoints but no {CONFIG_YAML}: not a run this code "
                              f"can match; remove it to train it again")
        return None
    recorded, source = found
    diffs = config_differences(recorded, cfg.to_dict())
    if diffs:
        msg = mismatch_message(run_dir, source, diffs)
        ckpt = latest_checkpoint(run_dir)
        if set(diffs) == {"iterations"} and ckpt is not None:
            msg += (f"; to continue it to {cfg.iterations} iterations: boomd train --resume {ckpt} "
                    f"--iterations {cfg.iterations}")
        raise RunMismatch(msg)
    return latest_checkpoint(run_dir)


def finished_result(run_dir, iterations: int) -> dict | None:
    """A finished run's result read back from its files (run.json's evaluation, eval.csv's
    curve), in the shape learn.loop.train returns; None unless it finished `iterations`.
    The configuration is check_run_dir's to match."""
    import csv

    from learn.export import RUN_JSON

    run_json, eval_csv = Path(run_dir) / RUN_JSON, Path(run_dir) / "eval.csv"
    if not (run_json.exists() and eval_csv.exists()):
        return None
    run = json.loads(run_json.read_text())
    if run.get("iterations") != iterations:
        return None
    with eval_csv.open(newline="") as fh:
        curve = [{k: float(val) for k, val in row.items()} for row in csv.DictReader(fh)]
    return {**run["eval"], "online": run.get("eval_online_actor"), "candidates": run.get("eval_average_candidates"),
            "run_dir": str(run_dir), "wall_time_s": run["wall_time_s"], "iterations": run["iterations"],
            "resumed_at": run.get("resumed_at_iterations", []), "curve": curve}
