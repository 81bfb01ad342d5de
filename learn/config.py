"""Training configuration: the paper's recipe where it says, GOPS's defaults where it is silent.

One flat dataclass so a run's whole configuration is one dict in run.json, in the checkpoint,
and in a YAML file (`boomd train --config FILE`); CLI flags override single keys.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from boomd import validate as v
from boomd.errors import ValidationError
from boomd.task import HORIZON, REPRESENTATIONS, SCALINGS, STARTS
from boomd.yamlfile import load_yaml_file

ALGO_NAMES = ("dsac-t", "sac", "td3", "ddpg")
REWARDS = ("paper", "shaped")
BACKENDS = ("kinematic", "mujoco")
ACTIVATIONS = ("relu", "tanh", "elu")
UNIFORM_KIND = "uniform"  # the plain mean over the run's last N iterations (an exponential average has no kind)
UNIFORM = UNIFORM_KIND + ":"  # its actor_average_candidates entry and label: "uniform:N"


def average_key(entry):
    """An actor_average_candidates entry as the trainer keys its average: N (an exponential moving average over
    about N iterations, which always keeps a share of the early weights: e^(-iterations/N)) or ("uniform", N) (the
    plain mean of the weights over the last N iterations of the run, which keeps none). ValueError otherwise."""
    if isinstance(entry, str) and entry.startswith(UNIFORM) and entry[len(UNIFORM):].isdigit():
        n = int(entry[len(UNIFORM):])
        if n >= 1:
            return (UNIFORM_KIND, n)
    elif isinstance(entry, (int, float)) and not isinstance(entry, bool) and int(entry) == entry and entry >= 1:
        return int(entry)
    raise ValueError(entry)


def parse_label(label: str):
    """average_label's inverse (0, the online actor, included); ValueError otherwise."""
    return 0 if str(label) == "0" else average_key(int(label) if str(label).isdigit() else str(label))


def compared_row(key) -> dict:
    """How run.json's eval_average_candidates names an average: its N, and its kind where it is not exponential."""
    return {"actor_average_iterations": key[1], "average": key[0]} if isinstance(key, tuple) \
        else {"actor_average_iterations": key}


def compared_key(row: dict):
    """compared_row's inverse: the average_key of a row (0: the online actor)."""
    n = row["actor_average_iterations"]
    return (row["average"], n) if row.get("average") else n


def average_order(key):
    """Sort key for average keys: the online actor (0) and the exponential windows by N, then the plain means."""
    return (isinstance(key, tuple), key)


def average_label(key) -> str:
    """How tables, exports and average_layers.npz name an average (average_key's value, or 0 for the online actor)."""
    return f"{key[0]}:{key[1]}" if isinstance(key, tuple) else str(key)


@dataclass
class TrainConfig:
    algo: str = "dsac-t"
    representation: str = "dh-preview"
    scaling: str = "precision"
    seed: int = 0
    # --- the paper (§V) ---
    iterations: int = 50_000          # one iteration = one batched env step + grad_steps_per_iter critic steps
    hidden: list = field(default_factory=lambda: [256, 256])
    activation: str = "relu"
    lr: float = 1e-3
    # --- GOPS defaults where the paper is silent (SPEC §4) ---
    gamma: float = 0.99
    tau: float = 0.005
    replay_size: int = 1_000_000
    warmup: int = 10_000              # samples collected with uniform random actions before iteration 1
    batch_size: int = 256
    env_steps_per_iter: int = 20      # = the number of batched envs; one batched step per iteration
    policy_delay: int = 2             # DSAC-T/TD3: actor, alpha and targets every `delay` critic steps
    grad_steps_per_iter: int = 1      # gradient steps after each batched env step (the loop counts them for `delay`)
    reward_scale: float = 1.0         # DSAC-T: the critic learns reward_scale · r (GOPS's reward_scale; DSAC-T's code ships 1)
    log_alpha_init: float = 1.0
    target_entropy: float | None = None  # None: −dim(A) = −8
    # DSAC-T's critic loss (SPEC §4); the values DSAC-T's and GOPS's code ship
    dsac_clip: float | None = 3.0     # ŷ within ±dsac_clip·ω of Q; None: no clipping
    dsac_bias: float = 0.1            # the +bias in both gradient coefficients
    # TD3/DDPG exploration, in normalised action units
    explore_noise: float = 0.1
    target_noise: float = 0.2
    target_noise_clip: float = 0.5
    # --- environment ---
    backend: str = "kinematic"
    start: str = "mixed"
    horizon: int = HORIZON
    reward: str = "paper"             # "shaped" adds a log precision term (SPEC §12); evaluation reports both
    shaping_weight: float = 0.02
    domain_randomization: bool = False
    # --- evaluation, logging, checkpoints ---
    # The actor that is evaluated and exported: 0 = the online one (the training loop's, as SPEC §4); N > 0 =
    # an exponential moving average of its weights over about N iterations. Training is the same either way.
    actor_average_iterations: int = 0
    # Further windows, for choosing actor_average_iterations without fitting it to the targets it is reported on:
    # each is averaged like the evaluated actor and, with the online and the evaluated actor, evaluated at the end
    # on the held-out targets and on the validation targets (validation_seed). What is exported does not change.
    # An entry is N (averaged like the evaluated actor) or "uniform:N" (the plain mean over the last N iterations).
    actor_average_candidates: list = field(default_factory=list)
    validation_seed: int = 20_000_003  # targets neither training nor the held-out evaluation uses
    eval_every: int = 2_500
    eval_episodes: int = 20
    final_eval_episodes: int = 100
    eval_horizon: int = HORIZON
    eval_start: str = "home"
    eval_seed: int = 10_000_019       # a target seed no training run uses (training envs use `seed`)
    checkpoint_every: int = 10_000
    log_every: int = 100
    threads: int = 1
    device: str = "cpu"

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        p = "config"
        v.string(self.algo, f"{p}.algo")
        v.string(self.representation, f"{p}.representation", REPRESENTATIONS)
        v.string(self.scaling, f"{p}.scaling", SCALINGS)
        v.string(self.reward, f"{p}.reward", REWARDS)
        v.string(self.backend, f"{p}.backend", BACKENDS)
        v.string(self.start, f"{p}.start", STARTS)
        v.string(self.eval_start, f"{p}.eval_start", STARTS)
        v.string(self.activation, f"{p}.activation", ACTIVATIONS)
        for name in ("iterations", "batch_size", "env_steps_per_iter", "policy_delay", "grad_steps_per_iter",
                     "eval_every", "eval_episodes",
                     "final_eval_episodes", "horizon", "eval_horizon", "checkpoint_every", "log_every", "threads",
                     "replay_size"):
            v.number(getattr(self, name), f"{p}.{name}", lo=1)
            if int(getattr(self, name)) != getattr(self, name):
                raise ValidationError(f"{p}.{name}", f"expected an integer, got {getattr(self, name)!r}")
        v.number(self.warmup, f"{p}.warmup", lo=0)
        v.number(self.actor_average_iterations, f"{p}.actor_average_iterations", lo=0)
        if int(self.actor_average_iterations) != self.actor_average_iterations:
            raise ValidationError(f"{p}.actor_average_iterations",
                                  f"expected an integer, got {self.actor_average_iterations!r}")
        if not isinstance(self.actor_average_candidates, (list, tuple)):
            raise ValidationError(f"{p}.actor_average_candidates",
                                  f"expected a list of iteration counts, got {self.actor_average_candidates!r}")
        keys = []
        for i, entry in enumerate(self.actor_average_candidates):
            try:
                keys.append(average_key(entry))
            except ValueError:
                raise ValidationError(f"{p}.actor_average_candidates[{i}]",
                                      f"expected an iteration count N >= 1 (an exponential average) or "
                                      f"'{UNIFORM}N' (the plain mean over the last N iterations), got {entry!r}") from None
            if isinstance(keys[-1], tuple) and keys[-1][1] > self.iterations:
                raise ValidationError(f"{p}.actor_average_candidates[{i}]",
                                      f"{entry!r} averages more iterations than the run has ({self.iterations})")
        if len(set(keys) | {self.actor_average_iterations}) != len(keys) + 1:
            raise ValidationError(f"{p}.actor_average_candidates",
                                  f"{list(self.actor_average_candidates)} repeats a window (or actor_average_iterations, "
                                  f"{self.actor_average_iterations}, which is always compared)")
        if self.validation_seed == self.eval_seed:
            raise ValidationError(f"{p}.validation_seed", f"is eval_seed ({self.eval_seed}): a window chosen there is fitted "
                                  "to the targets it is reported on")
        v.number(self.gamma, f"{p}.gamma", lo=0, hi=1)
        v.number(self.tau, f"{p}.tau", lo=0, hi=1)
        v.number(self.lr, f"{p}.lr", lo=0)
        v.number(self.reward_scale, f"{p}.reward_scale", lo=0)
        if self.reward_scale <= 0:
            raise ValidationError(f"{p}.reward_scale", f"expected a positive factor, got {self.reward_scale!r}")
        if self.dsac_clip is not None:
            v.number(self.dsac_clip, f"{p}.dsac_clip", lo=0)
        v.number(self.dsac_bias, f"{p}.dsac_bias", lo=0)
        if self.algo != "dsac-t":
            for name, default in (("reward_scale", 1.0), ("dsac_clip", 3.0), ("dsac_bias", 0.1)):
                if getattr(self, name) != default:
                    raise ValidationError(f"{p}.{name}", f"applies to dsac-t only (algo is {self.algo!r})")
        if not isinstance(self.hidden, (list, tuple)) or not self.hidden:
            raise ValidationError(f"{p}.hidden", f"expected a list of layer widths, got {self.hidden!r}")
        for i, h in enumerate(self.hidden):
            v.number(h, f"{p}.hidden[{i}]", lo=1)
        if self.warmup < self.batch_size:
            raise ValidationError(f"{p}.warmup", f"{self.warmup} samples cannot fill one batch of {self.batch_size}")

    @property
    def num_envs(self) -> int:
        return self.env_steps_per_iter

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, path: str = "config") -> "TrainConfig":
        allowed = {f.name for f in dataclasses.fields(cls)}
        v.mapping(data, path, set(), allowed)
        return cls(**data)

    @classmethod
    def from_yaml(cls, path: str | Path) -> "TrainConfig":
        data = load_yaml_file(path, "training config") or {}
        return cls.from_dict(data, str(path))

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(self, **{k: val for k, val in changes.items() if val is not None})
