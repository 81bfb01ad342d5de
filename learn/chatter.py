"""What sets an RL policy's error floor: the deterministic action's chatter near the hole.

At 5 × 10⁴ iterations DSAC-T's errors stop falling at tens of millimetres (results/paper-budget)
while its joints keep moving at a quarter of a_max. This measures why, from training checkpoints:
per network (the online actor and, where the algorithm has one, its Polyak-averaged target) the
errors over an episode from home on the held-out targets, and over the episode's last steps the
share of steps on which a joint's command changes sign and the mean step-to-step change of the
command (over a_max). A policy that settles has few reversals and small changes; one in a limit
cycle reverses on about every other step.

    python -m learn.chatter CKPT [CKPT ...] [--out FILE.md]
    python -m learn.chatter CKPT --continue-to 50000 --set target_entropy=-4 --label ent-4 --out F.md

`--continue-to` trains the checkpoint on to that iteration first with the `--set` changes (the
continuation is exact: the same change-free continuation reproduces the run's own figures), so
a choice can be tried on the last stretch of a run in minutes rather than a whole run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import yaml

from boomd.model import default_model
from boomd.task import paper_reward
from learn.envs import eval_holes

TIMES = (100, 200, 300, 450, 600)  # steps at which the errors are reported (and at the horizon)
TAIL = 200                          # the episode's last steps over which the chatter is measured
SHARES = (0.05, 0.2, 0.5)           # shares of the remaining error a one-step move closes (the critic's view)
AFTER = (1, 5, 20)                  # steps after the largest closing move at which its collar error is reported


def rollout(net, cfg, model, episodes: int, horizon: int) -> dict:
    """The deterministic policy from home on the held-out targets (the training loop's evaluation)."""
    from learn.loop import evaluation_env

    env = evaluation_env(cfg.replace(eval_horizon=horizon), model, eval_holes(cfg.eval_seed, episodes), start="home")
    obs = env.observe()
    actions, current, preview = [], [], []
    with torch.no_grad():
        for _ in range(horizon):
            a = net.deterministic(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)
            obs, _, _, _, info = env.step(a)
            actions.append(a)
            current.append(info["current_mm"])
            preview.append(info["preview_mm"])
    return {"actions": np.array(actions), "current_mm": np.array(current), "preview_mm": np.array(preview),
            "env": env, "obs": obs}


def q_value(agent, obs: torch.Tensor, act: torch.Tensor) -> np.ndarray:
    """The value the actor climbs: the minimum over the agent's critics of Q (a distributional critic's mean)."""
    values = []
    for name in ("critic1", "critic2"):
        critic = getattr(agent, name, None)
        if critic is not None:
            out = critic(obs, act)
            values.append(out[0] if isinstance(out, tuple) else out)
    return torch.min(torch.stack(values), dim=0).values.reshape(-1).numpy()


def closing_action(jac: np.ndarray, err: np.ndarray) -> np.ndarray:
    """The least-norm action change (over a_max) whose one step closes the task error err = (collar − tip,
    toe − preview) (K, 6) under the linearised kinematics jac (K, 6, 8; mm per unit action per step)."""
    return np.einsum("kij,kj->ki", np.linalg.pinv(jac), err)


def linearised_task(model, env) -> tuple[np.ndarray, np.ndarray]:
    """Each boom's task error (collar − tip, toe − preview) (K, 6) and its Jacobian over the action (K, 6, 8;
    mm per unit action per step), at the env's postures."""
    from boomd import ik

    length = np.linalg.norm(env.toe - env.collar, axis=1)
    err, jac = zip(*(ik.error_and_jacobian(model, env.q[i:i + 1], env.collar[i], env.toe[i], length[i])
                     for i in range(len(env.q))))
    return np.concatenate(err), np.concatenate(jac) * ik.step_size(model)


def critic_view(agent, net, model, env, obs, gamma: float) -> dict:
    """Does the critic value closing the error where the policy stops? At the episode's end, per target,
    Q(s, a + Δa) − Q(s, a) for the deterministic action a and the least-norm action change Δa (over a_max)
    that closes a share of the remaining collar and preview error in one step (the linearised kinematics),
    beside what holding that share closed would be worth under the paper's reward, share·r_err/(1 − γ);
    then what the policy does after the largest of those moves."""
    if env.horizon <= max(AFTER):
        raise ValueError(f"the episode horizon {env.horizon} leaves no room for {max(AFTER)} steps after the move")
    err, jac = linearised_task(model, env)
    close = closing_action(jac, err)
    worth = -paper_reward(err[:, :3], err[:, 3:], np.zeros_like(close)) / (1.0 - gamma)  # the error's cost, held
    o = torch.as_tensor(obs, dtype=torch.float32)
    row = {}
    with torch.no_grad():
        a = net.deterministic(o).numpy()
        q0 = q_value(agent, o, torch.as_tensor(a))
        moves = {share: np.clip(a + share * close, -1.0, 1.0) for share in SHARES}
        for share, moved in moves.items():
            row[f"q_gain_{share:g}"] = float(np.median(q_value(agent, o, torch.as_tensor(moved, dtype=torch.float32)) - q0))
            row[f"worth_{share:g}"] = float(np.median(share * worth))
        # If the policy goes back to where it stood, one closing step is worth little under this policy,
        # whatever holding it would be worth.
        start_q, start_t = env.q.copy(), env.t.copy()
        env.t[:] = 0  # no auto-reset at the horizon during these steps
        step = moves[SHARES[-1]]
        row["closed_standing_mm"] = float(np.median(np.linalg.norm(err[:, :3], axis=1)))
        for t in range(1, max(AFTER) + 1):
            obs_t, _, _, _, info = env.step(step)
            if t in AFTER:
                row[f"closed_after_{t}_mm"] = float(np.median(info["current_mm"]))
            step = net.deterministic(torch.as_tensor(obs_t, dtype=torch.float32)).numpy().astype(np.float64)
        env.q[:], env.t[:] = start_q, start_t
    return row


def chatter(actions: np.ndarray) -> dict:
    """Sign reversals per step and joint, mean |Δa| and mean |a| (over a_max) of a (steps, n, joints) array."""
    a = actions
    reversals = (np.sign(a[1:]) * np.sign(a[:-1]) < 0).mean()
    return {"reversals_per_step": float(reversals), "mean_abs_change": float(np.abs(np.diff(a, axis=0)).mean()),
            "mean_abs_action": float(np.abs(a).mean())}


def measure(trainer, label: str, episodes: int, horizon: int) -> list[dict]:
    model = default_model()
    rows = []
    nets = {"actor": trainer.agent.actor, "actor_target": getattr(trainer.agent, "actor_target", None),
            "actor_average": trainer.actor_average}
    for name, net in nets.items():
        if net is None or not hasattr(net, "deterministic"):
            continue
        r = rollout(net, trainer.cfg, model, episodes, horizon)
        row = {"run": label, "iteration": trainer.iteration, "network": name,
               **{f"current_mm_{t}": float(r["current_mm"][t - 1].mean()) for t in sorted({*TIMES, horizon}) if t <= horizon},
               "preview_mm": float(r["preview_mm"][-1].mean()), **chatter(r["actions"][-TAIL:]),
               **critic_view(trainer.agent, net, model, r["env"], r["obs"], trainer.cfg.gamma)}
        rows.append(row)
    return rows


def render(rows: list[dict]) -> str:
    times = sorted(int(k.rsplit("_", 1)[1]) for k in rows[0] if k.startswith("current_mm_"))
    head = ("| run | iteration | network | " + " | ".join(f"ε_current at {t} [mm]" for t in times)
            + f" | ε_preview at {times[-1]} [mm] | sign reversals per step (last {TAIL}) | mean abs Δa | mean abs a | "
            + " | ".join(f"critic: Q gain / worth, closing {share:g}" for share in SHARES)
            + f" | median collar error standing, then {', '.join(map(str, AFTER))} steps after closing {SHARES[-1]:g} [mm] |")
    lines = [head, "|" + "---|" * 3 + "---:|" * (len(times) + 5 + len(SHARES))]
    for r in rows:
        lines.append(f"| {r['run']} | {r['iteration']} | {r['network']} | "
                     + " | ".join(f"{r[f'current_mm_{t}']:.1f}" for t in times)
                     + f" | {r['preview_mm']:.1f} | {r['reversals_per_step']:.2f} | {r['mean_abs_change']:.3f} | {r['mean_abs_action']:.3f} | "
                     + " | ".join(_gain(r, share) for share in SHARES) + f" | {_after(r)} |")
    return "\n".join(lines) + "\n"


def _gain(row: dict, share: float) -> str:
    gain, worth = row.get(f"q_gain_{share:g}"), row.get(f"worth_{share:g}")
    return "-" if gain is None else f"{gain:+.2f} / {worth:.2f}"


def _after(row: dict) -> str:
    if "closed_standing_mm" not in row:
        return "-"
    return " → ".join(f"{row[k]:.1f}" for k in ["closed_standing_mm", *(f"closed_after_{t}_mm" for t in AFTER)])


def _setting(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--set {text!r}: expected KEY=VALUE")
    for kind in (int, float):  # YAML reads 1e-4 as a string
        try:
            return key, kind(value)
        except ValueError:
            pass
    return key, yaml.safe_load(value)


def main(argv=None) -> int:
    from boomd.errors import BoomdError
    from learn.loop import Trainer

    ap = argparse.ArgumentParser(prog="python -m learn.chatter", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--continue-to", type=int, help="train each checkpoint on to this iteration first")
    ap.add_argument("--set", dest="settings", type=_setting, action="append", default=[],
                    help="a training config change for the continuation (KEY=VALUE; lr also resets the optimisers' rate)")
    ap.add_argument("--label", help="the run's name in the table (default: the checkpoint's run directory)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--horizon", type=int, default=600)
    ap.add_argument("--out", type=Path, help="append the table's rows to this markdown file (the header once)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    changes = dict(args.settings)
    if changes and not args.continue_to:
        ap.error("--set needs --continue-to: a change applies to training")
    rows = []
    for ck in args.checkpoints:
        try:
            tr = Trainer.from_checkpoint(ck, out_dir=None, **changes)
        except (TypeError, BoomdError) as exc:  # an unknown key, or a value the config refuses
            ap.error(f"{ck}: {exc}")
        tr.out_dir = None  # a continuation writes nothing into the run it started from
        if "lr" in changes:
            for opt in tr.agent.optims.values():
                for group in opt.param_groups:
                    group["lr"] = float(changes["lr"])
        if args.continue_to:
            if args.continue_to <= tr.iteration:
                ap.error(f"{ck}: --continue-to {args.continue_to} is not past its iteration {tr.iteration}")
            tr.run(args.continue_to)
        label = args.label or ck.resolve().parent.parent.name
        if changes:
            label += " (" + ", ".join(f"{k}={v}" for k, v in changes.items()) + f" from {ck.stem})"
        rows += measure(tr, label, args.episodes, args.horizon)
    table = render(rows)
    sys.stdout.write(table)
    if args.out:
        new = not args.out.exists()
        with args.out.open("a") as fh:
            fh.write(table if new else "\n".join(table.splitlines()[2:]) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
