"""Model-based policy training: truncated back-propagation through the differentiable boom model.

The boom's kinematic model is known and differentiable (`boomd.kinematics.forward(xp=torch)`),
so instead of estimating the value of an action from sampled returns (the paper's DSAC-T), the
actor's gradient comes straight from the model: roll 256 booms forward under the policy for a
window of H steps, sum the task cost, back-propagate to every action through the joint
trajectory, step Adam, continue the rollouts from where they stopped (SPEC §12). The result is
still the paper's kind of policy — one MLP that commands all eight joints at once from the
observation, no IK at run time — and it is exported through the same contract as the RL
trainers (`learn.export.write_run_policy`).

Recipe (SPEC §12): actor 2×256, tanh output × a_max; observation `dh-preview` with `precision`
scaling; 256 rollouts, half from home, half from random postures, 600-step episodes run on from
the policy's own states; windows H = 20; per-step cost = the paper's cost
3‖δc‖ + 3‖δp‖ (m) + 0.005‖a‖ plus a precision term that keeps a signal at millimetres. SPEC §12
writes it 0.1·[ln(1 + ‖δc‖/1 mm) + ln(1 + ‖δp‖/1 mm)] (`--precision-form separate`); on this task's
targets that form trapped the policy with the toe exact and the collar 0.2–0.5 m off (an error at
zero is held with 0.1 per mm, the far one pulls with 0.003 per mm), so the default is the joint form
0.2·ln(1 + (‖δc‖ + ‖δp‖)/2 mm), equal to it when both errors are small; 30× the per-step cost again at each window's end (without it the extension
joints' action cost outweighs 20 steps of progress and targets stall short); the observation
is detached (the gradient reaches the actions only through q — the full closed-loop gradient
explodes); gradient norm clipped to 1; Adam 5e-4 with cosine decay.

Domain randomisation (`--domain-randomization`): a fraction of the rollouts run through the sim
bridge's actuator model (SPEC §9), written differentiably at the 10 Hz control step — dead time
(the previous command holds for the first d seconds of a step), the residual deadband
(piecewise: no flow, no gradient below it), a per-joint gain error, saturation at a_max and a
first-order lag on the flow, integrated exactly over each step — with parameters drawn per
episode, and the policy sees encoder-quantised positions with one-count noise.

Run: `boomd train --algo bptt …` (or `python -m learn.bptt …`); `--help` lists the options.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from boomd import actuator, ik
from boomd.actuator import EncoderParams, ValveParams, ValveRanges
from boomd.bound import UnreachableHole, time_optimal, travel_steps
from boomd.controllers.resolved_rate import ResolvedRate
from boomd.errors import BoomdError
from boomd.limits import bound, compensate, packaged_output_stage
from boomd.kinematics import Pose, forward
from boomd.model import BoomModel, load_model
from boomd.plans import FACE_DISTANCE_MM, sample_holes
from boomd.progress import Progress
from boomd.task import ALIGN_TOL_MM, CONTROL_HZ, HORIZON, ObservationLayout, face_plane_x_mm
from learn.export import command_line, cpu_name, source_revision, write_run_policy

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}
TIME_GOALS = ("nearest", "bound")  # the time cost's goal posture (BpttConfig.time_goal)
DISTANCE_FORMS = ("sum", "max")  # BpttConfig.distance_form
MIN_MOVE_STEPS = 10.0  # time_per_move: a move counts as at least this long (a 3-step move would weigh 30x)
LIMIT_GRADIENTS = ("exact", "straight-through")  # BpttConfig.limit_gradient
EXPERTS = ("resolved-rate",)  # BpttConfig.expert: controllers with a batched task_fraction
EVAL_SEED_OFFSET = 1_000_003  # the in-training evaluation targets never overlap the training targets


@dataclass
class BpttConfig:
    seed: int = 0
    iterations: int = 6000            # gradient steps (one per window)
    rollouts: int = 256
    window: int = 20                  # H
    horizon: int = HORIZON            # episode length in steps
    home_fraction: float = 0.5        # rollouts that restart from home; the rest from random postures
    sequential_fraction: float = 0.0  # of the other restarts: keep the posture the last hole ended in (the demo's sequential seeks)
    # of those sequential restarts: the next hole drawn among the pool's holes whose collar is about as
    # far from the boom's base as the bit is now (within near_radial_mm): moves the revolute joints make
    # alone, whose time-optimal bound is short (T018 of the held-out HIL plan: 1.7 m away, 31 steps,
    # the bit 200 mm further out than its collar), and on which a policy retracting the slow prismatic
    # joints is slowest relative to that bound
    near_fraction: float = 0.0
    near_radial_mm: float = 250.0
    # of the sequential restarts: replay a slow move, the start posture and hole of an earlier episode
    # among the replay_pool slowest so far (steps to the 10 mm metric per step of its time-optimal goal,
    # the evaluation's steps / bound; needs the time cost's goal). A replayed move leaves the pool and
    # comes back only if it is still among the slowest: the held-out HIL plan's T018 and T024, where a
    # policy reduces the toe error first and then crawls the collar in, are a few moves in thousands
    # of random restarts, too rare for their gradient to change the habit
    replay_fraction: float = 0.0
    replay_pool: int = 512
    # learn from face-respecting moves near the time-optimal bound (`python -m learn.face_bound demos`):
    # per gradient step, imitate_weight times the mean squared difference between the actor's rates
    # and theirs (over a_max) on imitate_batch of their steps, beside the window's cost
    imitate: str = ""
    imitate_weight: float = 0.0
    imitate_batch: int = 1024
    # learn from a feedback controller on the rollouts' own states (DAgger's labels, not recorded moves):
    # per step, expert_weight times the squared difference between the actor's requested rates and the
    # expert's (both over a_max, summed over joints), where the collar (the true tip's distance) is nearer
    # than expert_radius_mm; like the other per-step costs it counts terminal_weight times more at the window's
    # end. "resolved-rate" is the task part of boomd.controllers.resolved_rate (no null-space push), asked at
    # the encoder posture the actor sees: near the hole v7's boom and feed joints cancel and the bit creeps
    # (results/funnel), where resolved-rate closes the last 300 mm straight
    expert: str = ""
    expert_weight: float = 0.0
    expert_radius_mm: float = 300.0
    # learn what the runtime's guard would let through: per step, keep_out_weight times the squared difference
    # (over a_max, summed over joints) between the rates after the limit layer and those the daemon's face
    # keep-out (boomd.limits.face_keep_out and enforce, the packaged output config) makes of them, on the
    # rollouts' own states, where it acts; labels, no gradient. Through HIL the guard holds v8's bit behind the
    # face at its speed (215.7 steps with it, 215.4 without), while a larger face cost made every fine-tune
    # slower: the guard removes only the motion toward the face, within its horizon, on the cycles that need it
    keep_out_weight: float = 0.0
    hidden: list = field(default_factory=lambda: [256, 256])
    activation: str = "relu"
    representation: str = "dh-preview"
    scaling: str = "precision"
    lr: float = 5e-4
    lr_final_fraction: float = 0.0    # cosine decay to lr · this
    grad_clip: float = 1.0
    precision_weight: float = 0.1     # weight of ln(1 + ‖δ‖/scale) per error
    precision_scale_mm: float = 1.0
    precision_form: str = "joint"     # "joint": 2w·ln(1 + (‖δc‖+‖δp‖)/2s); "separate": w·[ln(1+‖δc‖/s) + ln(1+‖δp‖/s)]
    terminal_weight: float = 30.0     # extra multiple of the per-step cost at each window's end
    target_pool: int = 20000
    # of the pool, drawn with the face at the near end of its distances (the first 5 %): holes at the
    # short end of the reach, where the telescope and the feed extension must sit at their lower ends
    # (inside the limit layer's braking margin, which the kinematic clamp alone does not show)
    short_reach_fraction: float = 0.0
    # --- domain randomisation (the bridge's actuator model, SPEC §9) ---
    domain_randomization: bool = False
    dr_fraction: float = 0.5          # fraction of rollouts with the actuator model (the rest: ideal kinematics)
    # the actuator model's ranges (boomd.actuator.ValveRanges; the same names as the bridge's valve section)
    lag_s: list = field(default_factory=lambda: list(ValveRanges().lag_s))
    dead_time_s: list = field(default_factory=lambda: list(ValveRanges().dead_time_s))
    gain_error: float = ValveRanges().gain_error
    deadband_fraction: list = field(default_factory=lambda: list(ValveRanges().deadband_fraction))
    noise_counts: int = EncoderParams().noise_counts
    control_hz: float = CONTROL_HZ    # the rate the policy is trained at (recorded in the policy file)
    limit_layer: bool = True          # every command through boomd.limits.bound (rate, slew, braking) as on the machine
    # changes to the packaged daemon config the limit layer is built from (`boomd demo --set`'s form), e.g.
    # ["limits.slew=direction"]: to train behind the output stage a machine will run with them
    output_settings: list = field(default_factory=list)
    compensation: bool = False        # the randomised rollouts also through the packaged daemon's deadband compensation
    previous_command: bool = False    # the observation carries the last sent rates (the daemon supplies them)
    face_observation: bool = False    # the observation carries the bit's gap to the seek's face plane (task.ObservationLayout.face_gap)
    smooth_weight: float = 0.02       # cost per step of ‖(u − u_prev)/a_max‖²: no jitter for the valves
    face_weight: float = 0.05         # cost per step and mm of the bit past the face plane before the collar is reached
    # cost per step and mm of the bit nearer the collar's x than funnel_slope × its distance from the collar along
    # the face (y, z) before the collar is reached: the bit comes in on a cone around the collar, as a straight
    # Cartesian approach does, rather than reaching the collar's x early and sliding along it (v7's slow moves)
    funnel_weight: float = 0.0
    funnel_slope: float = 0.1
    # cost per step and mm of the bit nearer the seek's face plane than a margin, min(face_margin_mm,
    # face_margin_slope × its distance from the collar along the face), before the collar is reached: on a long
    # move the joints' swing carries the bit's x forward by tens of mm at full rate (v8: 14.7 mm past on held-out
    # T010, within its first 1.5 s), and a margin kept while far off leaves room for it; it tapers to 0 at the collar
    face_margin_weight: float = 0.0
    face_margin_mm: float = 0.0
    face_margin_slope: float = 0.1
    # cost per step and joint of how deep it is into the last range_margin of its range (0 outside, 1 at
    # the end): a joint parked at a limit is lost to the daemon's finish stage (it never pushes a joint
    # into its braking band), and a parked telescope or feed extension leaves no axial correction
    range_weight: float = 0.0
    range_margin: float = 0.05        # fraction of each joint's range, at each end
    # cost per step and joint of the *requested* rate (over a_max) toward the nearer range end, times the
    # depth as above: the depth cost alone has no gradient once a joint is parked (the clamp and the limit
    # layer's braking cut it), so a policy that keeps pushing a joint into its end never learns to let go
    range_push_weight: float = 0.0
    # cost per step of the time to go: the steps the slowest joint still needs, at a_max, to the posture
    # that reaches the hole nearest the episode's start (boomd.ik.solve_batch from the start, in steps of
    # travel), a soft max over joints (temperature time_softness_steps), while the errors add up to more
    # than time_gate_mm. The window (2 s) is too short for the Cartesian costs to say that the slow joints
    # (the telescope, the feed extension) must run from the first step; this is the time-optimal
    # problem's own cost to go, and 30x it at the window's end is its value.
    time_weight: float = 0.0
    # divide each rollout's time cost by its move's own length (the goal's steps from the start, at least
    # 10): the fraction of the move still to go, so a short move weighs as much as a long one (the
    # evaluation's steps / bound is a mean of per-hole ratios)
    time_per_move: bool = False
    # the goal posture: "nearest" (bounded DLS from the start, minimal norm in steps of travel: ~2 ms) or
    # "bound" (boomd.bound's time-optimal posture from the start, within the 10 mm metric: ~40 ms a reset,
    # about a quarter shorter a move, and the one the evaluation's steps / bound measures against)
    time_goal: str = "nearest"
    time_softness_steps: float = 2.0
    # plus this times the mean over joints of each one's steps to its goal: the soft max pulls only the
    # joint that limits the move, so a joint that is not limiting yet (the feed extension retracting at
    # full rate while the swing's arc will bring the bit back anyway) is free to overshoot its goal,
    # which the 20-step window does not see until it is the limiting one
    time_every_joint: float = 0.0
    time_gate_mm: float = 20.0
    distance_weight: float = 0.0      # extra cost per step and metre of ‖δc‖ + ‖δp‖ (time pressure far from the hole,
                                      # where the precision log's pull has faded and the face cost dominates)
    # "sum": distance_weight·(‖δc‖ + ‖δp‖); "max": 2·distance_weight·max(‖δc‖, ‖δp‖), which pays nothing for
    # closing one error while the other is still far (v7 brings the toe within centimetres and then crawls
    # the collar in from 0.3-0.6 m: T018, T024 of the held-out HIL plan)
    distance_form: str = "sum"
    # cost per step of being outside the 10 mm metric (the evaluation's steps to align), a logistic step
    # in max(‖δc‖, ‖δp‖) centred align_margin_mm inside the tolerance, align_softness_mm wide; with
    # time_per_move divided by the move's length like the time cost. The time cost is off within
    # time_gate_mm and the precision log pulls both errors alike, so nothing else says that the last
    # centimetre before the metric costs time (v7 hovers at 10-15 mm for several steps on short moves)
    align_weight: float = 0.0
    align_margin_mm: float = 3.0
    align_softness_mm: float = 1.5
    # Below the deadband the valve passes nothing, so the exact gradient is zero there and a policy
    # stuck just short of the target learns nothing; "straight-through" keeps the forward model
    # exact but back-propagates as if the deadband were not there (it says: push harder).
    dr_deadband_gradient: str = "exact"
    # The limit layer's clips (rate, slew, braking) pass no gradient to a request they cut, so while the
    # joints ramp out of rest (the slew limit, ~5 cycles to full rate) nothing the costs say reaches the
    # requests: be-v8-k30's overshoot of the face on held-out T008 (29 mm behind the limit layer) comes in exactly
    # those cycles (every joint requested at full rate, the ramp's net motion toward the face). "straight-through" keeps the forward
    # model exact and back-propagates as if the layer passed the request unchanged.
    limit_gradient: str = "exact"
    # tanh's derivative in the actor's backward pass at least this (0: tanh's own): v8's long moves run
    # most joints at full rate (the outputs at ±1.00, tanh's derivative ~0.002), and the face cost of
    # held-out T010's swing (be-v8-st behind the limit layer: cycles 6-16, 21.6 mm past) cannot turn a saturated joint down
    tanh_gradient_floor: float = 0.0
    # --- a learned value at each window's end (short-horizon actor-critic, SHAC: Xu et al., ICLR 2022) ---
    # The window (2 s) sees only its own 20 steps of cost; terminal_weight times the last step's cost is a
    # crude stand-in for the rest of the move, and the time cost a hand-made one. With value_weight > 0 a
    # critic learns the discounted cost to go (value_gamma) of the current actor from the windows' own
    # costs, and the actor's loss adds value_weight times its value at the window's end, differentiated
    # through the end state. The critic sees more than the actor (training only, never exported): the
    # exact posture, the valve flows and parameters, and the time cost's goal. For value_warmup
    # iterations only the critic learns.
    value_weight: float = 0.0
    value_gamma: float = 0.99
    value_lr: float = 1e-3
    value_hidden: list = field(default_factory=lambda: [256, 256])
    value_steps: int = 4              # critic gradient steps per iteration, on the window's states
    value_warmup: int = 200
    # the value counts only where the window ends with the errors adding up to more than this (the time
    # cost's gate): near the hole the window sees the rest of the approach itself, and a fitted value's
    # gradient there is mostly its fitting error (measured: ungated, at weight 1 and no terminal cost,
    # v7's episodes ended 100-200 mm off within 300 iterations)
    value_gate_mm: float = 20.0
    # --- evaluation, logging, checkpoints ---
    eval_every: int = 250
    eval_targets: int = 64
    log_every: int = 10
    checkpoint_every: int = 500
    compile: bool = False             # torch.compile: measured slower here after a 5-minute compile
    threads: int = 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "BpttConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise BoomdError(f"unknown bptt config keys: {', '.join(sorted(unknown))}")
        return cls(**data)


class _TanhFloor(torch.autograd.Function):
    """tanh, with its derivative at least `floor` in the backward pass (the forward value is tanh's)."""

    @staticmethod
    def forward(ctx, z, floor):
        a = torch.tanh(z)
        ctx.save_for_backward(a)
        ctx.floor = floor
        return a

    @staticmethod
    def backward(ctx, grad):
        (a,) = ctx.saved_tensors
        return grad * torch.clamp(1.0 - a * a, min=ctx.floor), None


class Actor(nn.Module):
    """a = tanh(MLP(obs)) ∈ [−1, 1]^8, the contract's deterministic actor. `gradient_floor` (training only,
    BpttConfig.tanh_gradient_floor): tanh's derivative in the backward pass at least this, so an output
    at full rate still hears the costs (at 0.999 tanh passes 0.2 % of the gradient)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden, activation: str):
        super().__init__()
        layers, last = [], obs_dim
        for width in hidden:
            layers += [nn.Linear(last, int(width)), ACTIVATIONS[activation]()]
            last = int(width)
        layers.append(nn.Linear(last, act_dim))
        self.net = nn.Sequential(*layers)
        self.activation = activation
        self.gradient_floor = 0.0
        with torch.no_grad():  # start near zero rates: a calm boom, not a random full-speed one
            self.net[-1].weight.mul_(0.1)
            self.net[-1].bias.zero_()

    def forward(self, obs):
        if self.gradient_floor > 0.0:
            return _TanhFloor.apply(self.net(obs), self.gradient_floor)
        return torch.tanh(self.net(obs))

    def export_layers(self):
        return [(m.weight.detach().cpu().double().numpy().copy(), m.bias.detach().cpu().double().numpy().copy())
                for m in self.net if isinstance(m, nn.Linear)]


class Critic(nn.Module):
    """V(state) in units of value_scale: the discounted cost to go of the current actor (training only)."""

    def __init__(self, in_dim: int, hidden):
        super().__init__()
        layers, last = [], in_dim
        for width in hidden:  # ELU: a smooth value, since the actor follows its gradient
            layers += [nn.Linear(last, int(width)), nn.ELU()]
            last = int(width)
        layers.append(nn.Linear(last, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x).squeeze(-1)


def _norm(x):
    return torch.sqrt((x * x).sum(-1) + 1e-12)


class Rollouts:
    """The 256 booms: posture, target, step count and (with randomisation) actuator state."""

    def __init__(self, model: BoomModel, cfg: BpttConfig, rng: np.random.Generator, dtype=torch.float64):
        self.model, self.cfg, self.rng = model, cfg, rng
        self.ranges = ValveRanges(lag_s=tuple(cfg.lag_s), dead_time_s=tuple(cfg.dead_time_s), gain_error=cfg.gain_error,
                                  deadband_fraction=tuple(cfg.deadband_fraction))
        n = cfg.rollouts
        short = int(round(cfg.short_reach_fraction * cfg.target_pool))
        lo, hi = FACE_DISTANCE_MM
        holes = sample_holes(rng, cfg.target_pool - short) + sample_holes(rng, short, face_distance_mm=(lo, lo + 0.05 * (hi - lo)))
        self.pool_collar = torch.tensor(np.array([h.collar_mm for h in holes]), dtype=dtype)
        self.pool_toe = torch.tensor(np.array([h.toe_mm for h in holes]), dtype=dtype)
        self.q_min = torch.tensor(model.q_min, dtype=dtype)
        self.q_max = torch.tensor(model.q_max, dtype=dtype)
        self.a_max = torch.tensor(model.a_max, dtype=dtype)
        self.resolution = torch.tensor(EncoderParams().resolution(model.prismatic), dtype=dtype)
        self.home_start = torch.arange(n) < int(round(cfg.home_fraction * n))
        self.dr = torch.zeros(n, dtype=torch.bool)
        if cfg.domain_randomization:
            # Spread evenly (every other one at 0.5) so home and random starts both get the actuator model.
            i = torch.arange(n, dtype=torch.float64)
            self.dr = torch.ceil((i + 1) * cfg.dr_fraction) > torch.ceil(i * cfg.dr_fraction)
        self.q = torch.zeros(n, model.n_joints, dtype=dtype)
        self.collar = torch.zeros(n, 3, dtype=dtype)
        self.toe = torch.zeros(n, 3, dtype=dtype)
        self.t = np.zeros(n, dtype=int)
        # actuator state and parameters (used where self.dr)
        self.flow = torch.zeros(n, model.n_joints, dtype=dtype)
        self.prev_u = torch.zeros(n, model.n_joints, dtype=dtype)
        self.engaged = torch.zeros(n, model.n_joints, dtype=dtype)  # the compensation's hysteresis state
        self.lag = torch.full((n, 1), 0.15, dtype=dtype)
        self.dead = torch.full((n, 1), 0.02, dtype=dtype)
        self.gain = torch.ones(n, model.n_joints, dtype=dtype)
        self.deadband = torch.zeros(n, model.n_joints, dtype=dtype)
        self.start_x = torch.zeros(n, dtype=dtype)  # the bit's x when the episode started (face keep-out)
        self.goal = torch.zeros(n, model.n_joints, dtype=dtype)  # the reaching posture nearest the start (time cost)
        self.goal_ok = torch.zeros(n, dtype=torch.bool)
        self.goal_steps = torch.ones(n, dtype=dtype)  # the goal's steps from the start (the move's length)
        self.step_size = torch.tensor(ik.step_size(model, cfg.control_hz), dtype=dtype)  # a step of travel at a_max
        if cfg.time_goal not in TIME_GOALS:
            raise BoomdError(f"time_goal {cfg.time_goal!r}: choose {' or '.join(TIME_GOALS)}")
        if cfg.distance_form not in DISTANCE_FORMS:
            raise BoomdError(f"distance_form {cfg.distance_form!r}: choose {' or '.join(DISTANCE_FORMS)}")
        if cfg.replay_fraction > 0.0 and cfg.time_weight <= 0.0:
            raise BoomdError("replay_fraction needs the time cost's goal (time_weight > 0): a move's slowness is "
                             "its steps to align per step of the goal")
        if cfg.align_weight > 0.0 and cfg.time_per_move and cfg.time_weight <= 0.0:
            raise BoomdError("align_weight with time_per_move needs the time cost's goal (time_weight > 0): "
                             "a move's length is its goal's steps from the start")
        if cfg.align_softness_mm <= 0.0:
            raise BoomdError(f"align_softness_mm {cfg.align_softness_mm!r}: expected a positive width in mm")
        # the slow-move replay: each episode's start and first step within the 10 mm metric
        self.start_q = torch.zeros(n, model.n_joints, dtype=dtype)
        self.first_aligned = np.full(n, -1)
        self.started = np.zeros(n, dtype=bool)  # False for the staggered first episodes (no real start)
        self.replay_q = torch.zeros(0, model.n_joints, dtype=dtype)
        self.replay_collar = torch.zeros(0, 3, dtype=dtype)
        self.replay_toe = torch.zeros(0, 3, dtype=dtype)
        self.replay_ratio = torch.zeros(0, dtype=dtype)
        self.reset(np.arange(n))
        # Stagger the episodes so a batch mixes far-away and nearly-aligned booms.
        self.t[:] = rng.integers(0, cfg.horizon // cfg.window, n) * cfg.window

    def reset(self, idx: np.ndarray) -> None:
        k = len(idx)
        if k == 0:
            return
        cfg, rng = self.cfg, self.rng
        pick = torch.as_tensor(rng.integers(len(self.pool_collar), size=k))
        ti = torch.as_tensor(idx)
        self.collar[ti], self.toe[ti] = self.pool_collar[pick], self.pool_toe[pick]
        q = torch.as_tensor(rng.uniform(self.model.q_min, self.model.q_max, (k, self.model.n_joints)), dtype=self.q.dtype)
        q[self.home_start[ti]] = 0.0
        if cfg.sequential_fraction > 0.0:  # start where the last episode ended: at a collar, on the face
            keep = torch.as_tensor(rng.uniform(size=k) < cfg.sequential_fraction) & ~self.home_start[ti]
            q[keep] = self.q[ti][keep]
            if cfg.near_fraction > 0.0:
                near = keep & torch.as_tensor(rng.uniform(size=k) < cfg.near_fraction)
                self._pick_near(ti[near], q[near])
            if cfg.replay_fraction > 0.0:
                replay = torch.nonzero(keep & torch.as_tensor(rng.uniform(size=k) < cfg.replay_fraction)).flatten()
                self._pick_replay(ti, q, replay)
        self.q[ti] = q
        self.start_q[ti] = q
        self.first_aligned[idx] = -1
        self.started[idx] = True
        self.start_x[ti] = forward(self.model, q, xp=torch).tip_mm[:, 0]
        if cfg.time_weight > 0.0:
            self._set_goals(ti)
        self.t[idx] = 0
        self.flow[ti] = 0.0
        self.prev_u[ti] = 0.0
        self.engaged[ti] = 0.0
        if cfg.domain_randomization:
            v = actuator.draw_randomized(self.ranges, self.model.a_max, rng, k)
            self.lag[ti] = torch.as_tensor(v.lag_s, dtype=self.q.dtype)
            self.dead[ti] = torch.as_tensor(v.dead_time_s, dtype=self.q.dtype)
            self.gain[ti] = torch.as_tensor(v.gain, dtype=self.q.dtype)
            self.deadband[ti] = torch.as_tensor(v.deadband, dtype=self.q.dtype)

    def _pick_near(self, ti, q) -> None:
        """Give rollouts ti (starting at postures q) a pool hole whose collar's distance from the base is
        within near_radial_mm of the bit's, more than the alignment tolerance away (unchanged if none)."""
        if len(ti) == 0:
            return
        tip = forward(self.model, q, xp=torch).tip_mm
        radial = (self.pool_collar.norm(dim=1)[None, :] - tip.norm(dim=1)[:, None]).abs()
        for row, i in enumerate(ti.tolist()):
            choices = torch.nonzero(radial[row] <= self.cfg.near_radial_mm).flatten()
            choices = choices[(self.pool_collar[choices] - tip[row]).norm(dim=1) > ALIGN_TOL_MM]
            if len(choices):
                pick = int(choices[int(self.rng.integers(len(choices)))])
                self.collar[i], self.toe[i] = self.pool_collar[pick], self.pool_toe[pick]

    def _pick_replay(self, ti, q, rows) -> None:
        """Restart rollouts ti[rows] (q: the restart postures of all ti) on moves drawn from the slow-move
        pool, each taken out of it."""
        take = min(len(rows), len(self.replay_ratio))
        if take == 0:
            return
        drawn = torch.as_tensor(self.rng.choice(len(self.replay_ratio), size=take, replace=False))
        rows, i = rows[:take], ti[rows[:take]]
        q[rows] = self.replay_q[drawn]
        self.collar[i], self.toe[i] = self.replay_collar[drawn], self.replay_toe[drawn]
        kept = torch.ones(len(self.replay_ratio), dtype=torch.bool)
        kept[drawn] = False
        for name in ("replay_q", "replay_collar", "replay_toe", "replay_ratio"):
            setattr(self, name, getattr(self, name)[kept])

    def record_moves(self, idx: np.ndarray) -> None:
        """Episodes idx have ended: keep the slowest moves (steps to the 10 mm metric, the horizon if
        never, per step of the goal) among the pool's."""
        if self.cfg.replay_fraction <= 0.0 or len(idx) == 0:
            return
        idx = idx[self.started[idx] & self.goal_ok[torch.as_tensor(idx)].numpy()]
        if len(idx) == 0:
            return
        ti = torch.as_tensor(idx)
        steps = np.where(self.first_aligned[idx] >= 0, self.first_aligned[idx] + 1, self.cfg.horizon)
        ratio = torch.as_tensor(steps, dtype=self.replay_ratio.dtype) / torch.clamp(self.goal_steps[ti], min=1.0)
        q = torch.cat([self.replay_q, self.start_q[ti]])
        collar = torch.cat([self.replay_collar, self.collar[ti]])
        toe = torch.cat([self.replay_toe, self.toe[ti]])
        ratio = torch.cat([self.replay_ratio, ratio])
        top = torch.argsort(ratio, descending=True)[: self.cfg.replay_pool]
        self.replay_q, self.replay_collar, self.replay_toe, self.replay_ratio = q[top], collar[top], toe[top], ratio[top]

    def _set_goals(self, ti) -> None:
        """Each restarted rollout's reaching posture nearest its start, in steps of travel (no goal,
        hence no time cost, where the solve does not reach the hole)."""
        for i in ti.tolist():
            collar, toe, start = self.collar[i].numpy(), self.toe[i].numpy(), self.q[i].numpy()
            q, ec, ep, _ = ik.solve_batch(self.model, collar, toe, start[None], control_hz=self.cfg.control_hz)
            goal, ok = q[0], bool(ec[0] <= ALIGN_TOL_MM and ep[0] <= ALIGN_TOL_MM)
            if self.cfg.time_goal == "bound":
                try:
                    goal = time_optimal(self.model, collar, toe, start, known=q if ok else None, tol_mm=ALIGN_TOL_MM,
                                        control_hz=self.cfg.control_hz).q
                    ok = True
                except UnreachableHole:
                    ok = False
            self.goal[i] = torch.as_tensor(goal, dtype=self.goal.dtype)
            self.goal_ok[i] = ok
            self.goal_steps[i] = float(travel_steps(self.model, goal, start, self.cfg.control_hz))


class Trainer:
    def __init__(self, cfg: BpttConfig, model: BoomModel, out: Path):
        self.cfg, self.model, self.out = cfg, model, out
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.layout = ObservationLayout(cfg.representation, cfg.scaling, cfg.previous_command, cfg.face_observation)
        self.actor = Actor(self.layout.dim, model.n_joints, cfg.hidden, cfg.activation)
        self.opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr)
        final = cfg.lr * cfg.lr_final_fraction
        self.sched = torch.optim.lr_scheduler.CosineAnnealingLR(self.opt, T_max=max(1, cfg.iterations), eta_min=final)
        self.roll = Rollouts(model, cfg, self.rng)
        self.dt = 1.0 / cfg.control_hz
        limits, comp = packaged_output_stage(model, self.dt, cfg.output_settings)
        as_tensor = lambda a: torch.as_tensor(np.asarray(a, float), dtype=torch.float64)  # noqa: E731
        self.limits = limits.to(as_tensor)
        self.compensation = comp.to(as_tensor) if (cfg.compensation and comp is not None) else None
        self.iteration = 0
        self.wall_s = 0.0
        self.history: list[dict] = []
        eval_holes = sample_holes(np.random.default_rng(cfg.seed + EVAL_SEED_OFFSET), cfg.eval_targets)
        self.eval_collar = torch.tensor(np.array([h.collar_mm for h in eval_holes]))
        self.eval_toe = torch.tensor(np.array([h.toe_mm for h in eval_holes]))
        self.demos = None
        if cfg.imitate and cfg.imitate_weight > 0.0:
            keys = ("q", "collar", "toe", "face_x_mm", "previous", "rates")
            parts = {k: [] for k in keys}
            for path in cfg.imitate.split(","):  # several demonstration files, comma-separated
                with np.load(path) as data:
                    for k in keys:
                        parts[k].append(data[k])
            self.demos = {k: torch.as_tensor(np.concatenate(v), dtype=torch.float64) for k, v in parts.items()}
        self.expert = None
        if cfg.expert_weight > 0.0:
            if cfg.expert not in EXPERTS:
                raise BoomdError(f"expert {cfg.expert!r}: expected one of {', '.join(EXPERTS)}")
            self.expert = ResolvedRate(model, control_hz=cfg.control_hz)
        self.actor.gradient_floor = float(cfg.tanh_gradient_floor)
        if cfg.limit_gradient not in LIMIT_GRADIENTS:
            raise BoomdError(f"limit_gradient {cfg.limit_gradient!r}: expected one of {', '.join(LIMIT_GRADIENTS)}")
        self.guard = None  # (numpy limits, output section): the keep-out labels
        if cfg.keep_out_weight > 0.0:
            from boomd.config import load_config, with_settings

            if not cfg.limit_layer:
                raise BoomdError("keep_out_weight: the keep-out's labels are of the limit layer's rates (drop --no-limit-layer)")
            config = load_config(None)
            output = (with_settings(config, list(cfg.output_settings)) if cfg.output_settings else config).output
            if not output["keep_out"]:
                raise BoomdError("keep_out_weight: the output config's keep-out is off (output.keep_out), so there are no labels")
            self.guard = (limits, output)
        self.critic = self.critic_opt = None
        self.value_scale = None  # fixed at the first window: the critic's output unit, in summed cost
        if cfg.value_weight > 0.0:
            if not 0.0 < cfg.value_gamma < 1.0:
                raise BoomdError(f"value_gamma {cfg.value_gamma!r}: expected a discount in (0, 1)")
            n = model.n_joints
            extra = 3 * n + 3 + ((n + 1) if cfg.time_weight > 0.0 else 0)
            self.critic = Critic(self.layout.dim + extra, cfg.value_hidden).double()
            self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.value_lr)
        self._window = self._window_loss
        if cfg.compile:
            try:
                self._window = torch.compile(self._window_loss, dynamic=False)
            except Exception as exc:  # noqa: BLE001 - compile is an optimisation only
                print(f"torch.compile unavailable ({exc}); running eagerly", file=sys.stderr)

    # --- the cost --------------------------------------------------------------------------
    def step_cost(self, pose: Pose, collar, toe, rates):
        axis = toe - collar
        length = _norm(axis)
        dc = _norm(pose.tip_mm - collar)
        dp = _norm(pose.preview_point_mm(length) - toe)
        far = (dc + dp) if self.cfg.distance_form == "sum" else 2.0 * torch.maximum(dc, dp)
        paper = 3.0 * dc / 1000.0 + 3.0 * dp / 1000.0 + 0.005 * _norm(rates) + self.cfg.distance_weight * far / 1000.0
        s, w = self.cfg.precision_scale_mm, self.cfg.precision_weight
        if self.cfg.precision_form == "separate":
            return paper + w * (torch.log1p(dc / s) + torch.log1p(dp / s)), dc, dp
        # One log of the summed error: the same millimetre-scale signal once both are small, but an
        # error already at zero is not held there with a pull of w/s per mm while the other is still
        # far off (the separate form's trap here: toe exact, collar stalled ~0.2–0.5 m away).
        return paper + 2.0 * w * torch.log1p((dc + dp) / (2.0 * s)), dc, dp

    def extra_cost(self, pose: Pose, dc, u, prev_u, collar, start_x, q=None, request=None):
        """Smoothness (no jitter), the face keep-out (no rock before the collar) and, with q, the joints'
        range ends (none parked at a limit; with the policy's `request`, none pushed into one), per rollout."""
        jerk = (((u - prev_u) / self.roll.a_max) ** 2).sum(-1)
        plane = face_plane_x_mm(collar[:, 0], start_x, xp=torch)
        seeking = dc.detach() > ALIGN_TOL_MM
        past = torch.relu(pose.tip_mm[:, 0] - plane) * seeking
        cost = self.cfg.smooth_weight * jerk + self.cfg.face_weight * past
        if self.cfg.funnel_weight > 0.0:
            cost = cost + self.cfg.funnel_weight * self.cone_gap(pose, collar, collar[:, 0], self.cfg.funnel_slope) * seeking
        if self.cfg.face_margin_weight > 0.0:
            margin = self.cone_gap(pose, collar, plane, self.cfg.face_margin_slope, self.cfg.face_margin_mm)
            cost = cost + self.cfg.face_margin_weight * margin * seeking
        push = request is not None and self.cfg.range_push_weight > 0.0
        if q is not None and (self.cfg.range_weight > 0.0 or push):
            r = self.roll
            low, high = q - r.q_min, r.q_max - q
            depth = torch.relu(1.0 - torch.minimum(low, high) / (self.cfg.range_margin * (r.q_max - r.q_min)))
            if self.cfg.range_weight > 0.0:
                cost = cost + self.cfg.range_weight * depth.sum(-1)
            if push:
                toward = torch.where(low < high, -request, request) / r.a_max
                cost = cost + self.cfg.range_push_weight * (depth.detach() * torch.relu(toward)).sum(-1)
        return cost

    def expert_cost(self, q_seen, pose, collar, toe, request):
        """expert_weight × ‖(request − expert's rates)/a_max‖² per rollout, where the collar (at the posture
        before the step) is nearer than expert_radius_mm; the expert's rates are labels (no gradient)."""
        near = (_norm(pose.tip_mm.detach() - collar) < self.cfg.expert_radius_mm).double()
        length = _norm(toe - collar)
        fraction = self.expert.task_fraction(q_seen.numpy(), collar.numpy(), toe.numpy(), length.numpy())[0]
        wanted = torch.as_tensor(fraction, dtype=torch.float64)
        return self.cfg.expert_weight * near * ((request / self.roll.a_max - wanted) ** 2).sum(-1)

    def keep_out_cost(self, q, pose, flow, prev_u, collar, start_x, request, u):
        """keep_out_weight × ‖(u − the daemon's keep-out of the request)/a_max‖² per rollout, u the limit
        layer's rates (`limited`: before the compensation, as the daemon's keep-out takes them), the
        keep-out's from the exact posture and the rollout's valve flow; zero where it does not act."""
        from boomd.kinematics import tip_x_jacobian_from_frames
        from boomd.limits import KEEP_OUT, KEEP_OUT_TOLERANCE_MM, committed_travel, enforce, face_keep_out, keep_out_reach_mm

        limits, output = self.guard
        q, flow, prev_u = q.detach(), flow.detach(), prev_u.detach()
        frames, tips = pose.frames.detach().numpy(), pose.tip_mm.detach().numpy()
        qn, fn, pn, un, asked = q.numpy(), flow.numpy(), prev_u.numpy(), u.detach().numpy(), request.detach().numpy()
        collar_n, start_n = collar.numpy(), start_x.numpy()
        labels, acted = un.copy(), np.zeros(un.shape[0], dtype=bool)
        reach = keep_out_reach_mm(limits, tip_x_jacobian_from_frames(self.model, frames), un,
                                  committed_travel(limits, fn, pn))
        room = face_plane_x_mm(collar_n[:, 0], start_n) - tips[:, 0]
        for i in np.nonzero(room <= reach + KEEP_OUT_TOLERANCE_MM)[0]:
            k = face_keep_out(limits, output, self.model, collar_n[i, 0], Pose(frames[i]),
                              float(np.linalg.norm(tips[i] - collar_n[i])), float(start_n[i]), fn[i], pn[i])
            if k is None:
                continue
            res = enforce(limits, asked[i], qn[i], fn[i], pn[i], keep_out=k)  # the request, as the daemon's (its bound once)
            if (res.acted & KEEP_OUT).any():
                labels[i], acted[i] = res.rates, True
        wanted = torch.as_tensor(labels, dtype=u.dtype)
        mask = torch.as_tensor(acted, dtype=u.dtype)
        return self.cfg.keep_out_weight * mask * (((u - wanted) / self.roll.a_max) ** 2).sum(-1)

    @staticmethod
    def cone_gap(pose: Pose, collar, reference_x, slope: float, depth_mm: float = math.inf):
        """mm by which the bit is nearer `reference_x` than min(depth_mm, slope × its distance from the
        collar along the face) (0 further back): the funnel's cone (around the collar's x, unbounded) and
        the face margin (behind the seek's plane, at most face_margin_mm). The funnel takes the collar's x,
        not the seek's plane: a seek that starts further out than its collar (an uneven face) still comes
        in on the cone around the collar; the margin takes the seek's plane, so such a seek keeps its
        margin behind where it began, not hundreds of mm behind the collar."""
        along_face = _norm(pose.tip_mm[:, 1:] - collar[:, 1:])
        return torch.relu(pose.tip_mm[:, 0] - (reference_x - torch.clamp(slope * along_face, max=depth_mm)))

    def time_to_go(self, q, dc, dp):
        """Steps the slowest joint still needs to the rollout's goal posture (a soft max), where the time
        cost applies: zero near the hole (the Cartesian costs choose the final posture there)."""
        r, tau = self.roll, self.cfg.time_softness_steps
        steps = torch.abs(q - r.goal) / r.step_size
        soft = tau * torch.logsumexp(steps / tau, dim=-1) + self.cfg.time_every_joint * steps.mean(-1)
        return self.per_move(soft) * (r.goal_ok & ((dc + dp).detach() > self.cfg.time_gate_mm))

    def per_move(self, cost):
        """With time_per_move, a per-step cost divided by the move's length (the goal's steps from the
        start, at least MIN_MOVE_STEPS): the evaluation's steps / bound is a mean of per-hole ratios."""
        if not self.cfg.time_per_move:
            return cost
        return cost / torch.clamp(self.roll.goal_steps, min=MIN_MOVE_STEPS)

    def align_cost(self, dc, dp):
        """Soft count of a step outside the 10 mm metric (per move with time_per_move)."""
        cfg = self.cfg
        centre = ALIGN_TOL_MM - cfg.align_margin_mm
        return self.per_move(torch.sigmoid((torch.maximum(dc, dp) - centre) / cfg.align_softness_mm))

    def critic_features(self, q, pose, collar, toe, prev_u, flow, face):
        """What the critic sees: the actor's observation of the exact posture, the valves' flows and
        parameters, and (with the time cost) the goal posture in steps of travel."""
        r = self.roll
        obs = self.layout.build(self.model, q, collar, toe, xp=torch, pose=pose, previous=prev_u, face_x_mm=face)
        parts = [obs, flow / r.a_max, 10.0 * (r.gain - 1.0), r.deadband / r.a_max, 10.0 * r.lag, 10.0 * r.dead,
                 r.dr[:, None].double()]
        if self.cfg.time_weight > 0.0:
            ok = r.goal_ok[:, None].double()
            parts += [ok * (q - r.goal) / r.step_size / 100.0, ok * r.goal_steps[:, None] / 100.0]
        return torch.cat(parts, dim=-1)

    def value(self, features):
        return self.critic(features) * self.value_scale

    def limited(self, request, q, flow, prev_u):
        """The limit layer's bound of the requests (`boomd.limits.bound`), its gradient per `limit_gradient`."""
        u = bound(self.limits, request, q.detach(), flow.detach(), prev_u.detach(), xp=torch)[2]
        if self.cfg.limit_gradient == "straight-through":
            return u.detach() + (request - request.detach())  # the forward value exactly u
        return u

    def output_stage(self, u, q, flow, prev_u, engaged, through):
        """The daemon's output stage on the rollouts: the limit layer for all, the deadband compensation
        (then the final bound) for those `through` the valves. Returns (rates, engaged')."""
        if not self.cfg.limit_layer:
            return u, engaged
        return self.compensated(self.limited(u, q, flow, prev_u), q, flow, prev_u, engaged, through)

    def compensated(self, u, q, flow, prev_u, engaged, through):
        """The output stage after the limit layer (u: its rates): the deadband compensation, then the
        final bound, for the rollouts `through` the valves. Returns (rates, engaged')."""
        if self.compensation is None:
            return u, engaged
        st = self.cfg.dr_deadband_gradient == "straight-through"
        lifted, new = compensate(self.compensation, u, engaged, self.limits.rate_limit, xp=torch, straight_through=st)
        lifted = self.limited(lifted, q, flow, prev_u)
        through = through[:, None]
        return torch.where(through, lifted, u), torch.where(through, new, engaged * 0)

    def _window_loss(self, q, flow, prev_u, collar, toe, dr, gain, deadband, lag, dead, engaged):
        """H steps from q under the current actor; the summed cost and the end state."""
        model, cfg, r = self.model, self.cfg, self.roll
        a_max, q_min, q_max = r.a_max, r.q_min, r.q_max
        noisy = cfg.domain_randomization and cfg.noise_counts > 0
        total = q.new_zeros(q.shape[0])
        pose = forward(model, q, xp=torch)
        cost = dc = dp = total
        first = torch.full((q.shape[0],), -1, dtype=torch.long)  # the window's first step within the 10 mm metric
        face = face_plane_x_mm(collar[:, 0], r.start_x, xp=torch)
        critic = self.critic is not None
        seen, costs = [], []  # with the critic: each step's state (its features) and cost, detached
        for k in range(cfg.window):
            if critic:
                seen.append(self.critic_features(q.detach(), Pose(pose.frames.detach()), collar, toe, prev_u.detach(),
                                                 flow.detach(), face))
            q_seen = q.detach()
            if noisy:  # encoder counts with ±n counts of noise, on the randomised rollouts only
                n = cfg.noise_counts
                counts = torch.round(q_seen / r.resolution) + torch.randint(-n, n + 1, q_seen.shape, dtype=q.dtype)
                q_seen = torch.where(dr[:, None], counts * r.resolution, q_seen)
                obs = self.layout.build(model, q_seen, collar, toe, xp=torch, previous=prev_u.detach(), face_x_mm=face)
            else:
                obs = self.layout.build(model, q_seen, collar, toe, xp=torch, pose=Pose(pose.frames.detach()),
                                        previous=prev_u.detach(), face_x_mm=face)
            request = self.actor(obs.float()).double() * a_max
            expert_cost = self.expert_cost(q_seen, pose, collar, toe, request) if self.expert is not None else 0.0
            if self.guard is not None:  # (it needs the limit layer:) the layer's rates once, for the labels and the valves
                limited = self.limited(request, q, flow, prev_u)
                expert_cost = expert_cost + self.keep_out_cost(q, pose, flow, prev_u, collar, r.start_x, request, limited)
                u, engaged = self.compensated(limited, q, flow, prev_u, engaged, dr)
            else:
                u, engaged = self.output_stage(request, q, flow, prev_u, engaged, dr)
            step = u * self.dt
            if cfg.domain_randomization:
                valves = actuator.ValveDraw(gain=gain, deadband=deadband, limit=a_max, lag_s=lag, dead_time_s=dead)
                moved, new_flow = actuator.control_step(u, prev_u, flow, valves, self.dt, xp=torch,
                                                        straight_through=cfg.dr_deadband_gradient == "straight-through")
                step = torch.where(dr[:, None], moved, step)
                flow = torch.where(dr[:, None], new_flow, u)
            else:
                flow = u
            q = torch.maximum(torch.minimum(q + step, q_max), q_min)
            pose = forward(model, q, xp=torch)
            cost, dc, dp = self.step_cost(pose, collar, toe, u)
            cost = cost + self.extra_cost(pose, dc, u, prev_u, collar, r.start_x, q, request) + expert_cost
            if cfg.time_weight > 0.0:
                cost = cost + cfg.time_weight * self.time_to_go(q, dc, dp)
            if cfg.align_weight > 0.0:
                cost = cost + cfg.align_weight * self.align_cost(dc, dp)
            prev_u = u
            total = total + (cfg.value_gamma ** k * cost if critic else cost)
            if critic:
                costs.append(cost.detach())
            inside = (dc.detach() <= ALIGN_TOL_MM) & (dp.detach() <= ALIGN_TOL_MM)
            first = torch.where((first < 0) & inside, k, first)
        total = total + cfg.terminal_weight * cost
        window = None
        if critic:
            end = self.critic_features(q, pose, collar, toe, prev_u, flow, face)
            if self.value_scale is None:  # the unit: a window's mean step cost, summed over the discount's horizon
                self.value_scale = float(torch.stack(costs).mean()) / (1.0 - cfg.value_gamma)
            v_end = self.value(end)
            far = ((dc + dp).detach() > cfg.value_gate_mm).double()
            total = total + cfg.value_weight * cfg.value_gamma ** cfg.window * v_end * far
            window = (torch.stack(seen), torch.stack(costs), end.detach(), v_end.detach())
        return total.mean() / cfg.window, q, flow, prev_u, dc, dp, engaged, first, window

    def train_critic(self, seen, costs, end, v_end) -> float:
        """Fit V to the window's discounted costs plus the discounted value at its end (V's own estimate,
        before this update), on every state of the window."""
        g, gamma = v_end, self.cfg.value_gamma
        targets = []
        for k in range(costs.shape[0] - 1, -1, -1):
            g = costs[k] + gamma * g
            targets.append(g)
        targets = torch.stack(targets[::-1]).reshape(-1) / self.value_scale
        x = seen.reshape(-1, seen.shape[-1])
        for _ in range(self.cfg.value_steps):
            loss = ((self.critic(x) - targets) ** 2).mean()
            self.critic_opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), 10.0)
            self.critic_opt.step()
        return float(loss.detach())

    def train_step(self) -> dict:
        r, cfg = self.roll, self.cfg
        loss, q, flow, prev_u, dc, dp, engaged, first, window = self._window(
            r.q, r.flow, r.prev_u, r.collar, r.toe, r.dr, r.gain, r.deadband, r.lag, r.dead, r.engaged)
        imitation = None
        if self.demos is not None:
            imitation = self.imitation_loss()
            loss = loss + cfg.imitate_weight * imitation
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = float(torch.nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip))
        critic_loss = None
        if window is not None:
            critic_loss = self.train_critic(*window)  # (zeroes the actor's loss's gradient on the critic first)
        if window is not None and self.iteration < cfg.value_warmup:
            self.opt.zero_grad(set_to_none=True)  # the warm-up: the step below leaves the actor as it is
        self.opt.step()
        self.sched.step()
        r.q, r.flow, r.prev_u, r.engaged = q.detach(), flow.detach(), prev_u.detach(), engaged.detach()
        first = first.numpy()
        new = (r.first_aligned < 0) & (first >= 0)
        r.first_aligned[new] = r.t[new] + first[new]
        r.t += cfg.window
        done = np.flatnonzero(r.t >= cfg.horizon)
        r.record_moves(done)
        ended = done.size
        end_dc = float(dc.detach()[torch.as_tensor(done)].mean()) if ended else float("nan")
        end_dp = float(dp.detach()[torch.as_tensor(done)].mean()) if ended else float("nan")
        r.reset(done)
        self.iteration += 1
        return {"loss": float(loss.detach()), "grad_norm": grad_norm, "lr": self.sched.get_last_lr()[0],
                "window_current_mm": float(dc.detach().mean()), "window_preview_mm": float(dp.detach().mean()),
                "episode_end_current_mm": end_dc, "episode_end_preview_mm": end_dp,
                "replay_ratio_mean": float(r.replay_ratio.mean()) if len(r.replay_ratio) else None,
                "imitation": None if imitation is None else float(imitation.detach()),
                "critic_loss": critic_loss}

    def imitation_loss(self):
        """Mean squared difference (over a_max, summed over joints) between the actor's rates and the
        demonstrations' on a random batch of their steps."""
        d, r = self.demos, self.roll
        pick = torch.as_tensor(self.rng.integers(len(d["q"]), size=self.cfg.imitate_batch))
        obs = self.layout.build(self.model, d["q"][pick], d["collar"][pick], d["toe"][pick], xp=torch,
                                previous=d["previous"][pick], face_x_mm=d["face_x_mm"][pick])
        a = self.actor(obs.float()).double()
        return ((a - d["rates"][pick] / r.a_max) ** 2).sum(-1).mean()

    # --- evaluation: deterministic, ideal kinematics, from home, on held-out sampled targets ----
    @torch.no_grad()
    def evaluate(self, collar=None, toe=None, horizon: int | None = None, through_valves: bool = False) -> dict:
        """From home on the evaluation targets; `through_valves`: through the nominal actuator model
        (`boomd.actuator.ValveParams()`, each joint's gain and deadband drawn once, encoder counts with
        noise) instead of the ideal transition, with no daemon stopping the seek."""
        collar = self.eval_collar if collar is None else collar
        toe = self.eval_toe if toe is None else toe
        horizon = horizon or self.cfg.horizon
        n = collar.shape[0]
        q = torch.zeros(n, self.model.n_joints, dtype=torch.float64)
        r = self.roll
        face = face_plane_x_mm(collar[:, 0], forward(self.model, q, xp=torch).tip_mm[:, 0], xp=torch)
        if through_valves:
            g = torch.Generator().manual_seed(12345)
            drawn = actuator.draw_valves(ValveParams(), self.model.a_max, np.random.default_rng(12345), batch=(n,))
            valves = actuator.ValveDraw(**{k: torch.as_tensor(getattr(drawn, k), dtype=torch.float64)
                                           for k in ("gain", "deadband", "limit", "lag_s", "dead_time_s")})
            flow, prev_u = torch.zeros_like(q), torch.zeros_like(q)
        last_outside = np.full(n, -1)
        last_u = torch.zeros_like(q)
        engaged = torch.zeros_like(q)
        flow = torch.zeros_like(q) if not through_valves else flow
        ret = torch.zeros(n, dtype=torch.float64)
        dc = dp = None
        for t in range(horizon):
            seen = q
            if through_valves:
                counts = torch.round(q / r.resolution) + torch.randint(-1, 2, q.shape, generator=g, dtype=q.dtype)
                seen = counts * r.resolution
            obs = self.layout.build(self.model, seen, collar, toe, xp=torch, previous=last_u, face_x_mm=face)
            u = self.actor(obs.float()).double() * r.a_max
            u, engaged = self.output_stage(u, q, flow if through_valves else last_u, last_u, engaged,
                                           torch.full((n,), through_valves))
            last_u = u
            step = u * self.dt
            if through_valves:
                step, flow = actuator.control_step(u, prev_u, flow, valves, self.dt, xp=torch)
                prev_u = u
            q = torch.maximum(torch.minimum(q + step, r.q_max), r.q_min)
            pose = forward(self.model, q, xp=torch)
            _, dc, dp = self.step_cost(pose, collar, toe, u)
            ret -= 3.0 * dc / 1000.0 + 3.0 * dp / 1000.0 + 0.005 * _norm(u)
            outside = ((dc > ALIGN_TOL_MM) | (dp > ALIGN_TOL_MM)).numpy()
            last_outside[outside] = t
        aligned = last_outside < horizon - 1
        steps = last_outside[aligned] + 2
        return {"eval_current_mm": float(dc.mean()), "eval_preview_mm": float(dp.mean()),
                "eval_current_mm_max": float(dc.max()), "eval_preview_mm_max": float(dp.max()),
                "eval_aligned_fraction": float(aligned.mean()), "eval_return": float(ret.mean()),
                "eval_within_10mm": float(((dc <= ALIGN_TOL_MM) & (dp <= ALIGN_TOL_MM)).double().mean()),
                "eval_steps_to_align_mean": float(steps.mean()) if aligned.any() else None}

    # --- checkpoints -----------------------------------------------------------------------
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.pt"

    def save_checkpoint(self) -> None:
        r = self.roll
        state = {"config": self.cfg.to_dict(), "iteration": self.iteration, "wall_s": self.wall_s,
                 "actor": self.actor.state_dict(), "opt": self.opt.state_dict(), "sched": self.sched.state_dict(),
                 "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "history": self.history,
                 "critic": None if self.critic is None else self.critic.state_dict(),
                 "critic_opt": None if self.critic is None else self.critic_opt.state_dict(), "value_scale": self.value_scale,
                 "roll": {k: getattr(r, k) for k in ("q", "collar", "toe", "t", "flow", "prev_u", "lag", "dead", "gain", "deadband", "engaged",
                                                   "start_x", "goal", "goal_ok", "goal_steps", "start_q", "first_aligned", "started",
                                                   "replay_q", "replay_collar", "replay_toe", "replay_ratio")}}
        tmp = self.checkpoint_path().with_suffix(".tmp")
        torch.save(state, tmp)
        tmp.replace(self.checkpoint_path())

    def load_checkpoint(self, path: Path) -> None:
        state = torch.load(path, weights_only=False)
        self.actor.load_state_dict(state["actor"])
        self.opt.load_state_dict(state["opt"])
        self.sched.load_state_dict(state["sched"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.iteration, self.wall_s, self.history = state["iteration"], state["wall_s"], state["history"]
        if self.critic is not None:
            self.critic.load_state_dict(state["critic"])
            self.critic_opt.load_state_dict(state["critic_opt"])
            self.value_scale = state["value_scale"]
        for k, v in state["roll"].items():
            setattr(self.roll, k, v)


CSV_FIELDS = ["iteration", "wall_s", "loss", "grad_norm", "lr", "window_current_mm", "window_preview_mm",
              "episode_end_current_mm", "episode_end_preview_mm", "eval_current_mm", "eval_preview_mm",
              "eval_current_mm_max", "eval_preview_mm_max", "eval_aligned_fraction", "eval_steps_to_align_mean",
              "actuator_eval_current_mm", "actuator_eval_preview_mm", "actuator_eval_within_10mm",
              "replay_ratio_mean", "imitation", "critic_loss"]


def plot_curve(history: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = [h for h in history if h.get("eval_current_mm") is not None]
    tr = [h for h in history if h.get("loss") is not None]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.plot([h["iteration"] for h in tr], [h["loss"] for h in tr], lw=0.8)
    ax1.set_xlabel("gradient step")
    ax1.set_ylabel("window cost (per step, mean)")
    ax1.set_yscale("log")
    ax1.set_title("training cost")
    if ev:
        it = [h["iteration"] for h in ev]
        ax2.plot(it, [h["eval_current_mm"] for h in ev], label="ε_current (collar)")
        ax2.plot(it, [h["eval_preview_mm"] for h in ev], label="ε_preview (toe)")
        ax2.set_yscale("log")
        ax2.axhline(2.0, color="grey", ls=":", lw=0.8)
        ax2.legend()
    ax2.set_xlabel("gradient step")
    ax2.set_ylabel("mm after 600 steps from home (held-out targets)")
    ax2.set_title("deterministic evaluation")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def train_bptt(cfg: BpttConfig, out: Path, model: BoomModel | None = None, resume: Path | None = None,
               progress: bool = True, command: str | None = None, init_from: Path | None = None) -> dict:
    """Train, log (CSV, PNG), checkpoint, and write RUN/run.json + RUN/policy_layers.npz.

    `resume` continues a run exactly (its config); `init_from` starts a new run (this config)
    from another run's actor weights, e.g. to fine-tune with another cost.
    """
    model = model or load_model()
    revision = source_revision()  # the code that trains, not whatever is checked out at the end
    torch.set_num_threads(max(1, cfg.threads))
    out.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(cfg, model, out)
    if resume is not None:
        trainer.load_checkpoint(resume)
    elif init_from is not None and Path(init_from).suffix == ".npz":  # an exported policy file
        from boomd.policy import read_policy_file

        layers, _, _ = read_policy_file(init_from)
        linear = [m for m in trainer.actor.net if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for i, (m, (w, b)) in enumerate(zip(linear, layers, strict=True)):
                if i == 0 and w.shape[1] < m.weight.shape[1]:  # new inputs appended (e.g. the previous command): start at 0
                    m.weight.zero_()
                    m.weight[:, : w.shape[1]] = torch.as_tensor(w)
                else:
                    m.weight.copy_(torch.as_tensor(w))
                m.bias.copy_(torch.as_tensor(b))
    elif init_from is not None:
        trainer.actor.load_state_dict(torch.load(init_from, weights_only=False)["actor"])
    csv_path = out / "log.csv"
    new_csv = resume is None or not csv_path.exists()
    fh = csv_path.open("w" if new_csv else "a", newline="")
    writer = csv.DictWriter(fh, CSV_FIELDS, extrasaction="ignore")
    if new_csv:
        writer.writeheader()
    bar = Progress(cfg.iterations, "bptt", enabled=progress)
    bar.update(trainer.iteration)
    t_start = time.monotonic() - trainer.wall_s
    last = {}
    try:
        while trainer.iteration < cfg.iterations:
            row = trainer.train_step()
            it = trainer.iteration
            trainer.wall_s = time.monotonic() - t_start
            row.update(iteration=it, wall_s=round(trainer.wall_s, 2))
            if it % cfg.eval_every == 0 or it == cfg.iterations:
                row.update(trainer.evaluate())
                if cfg.domain_randomization:
                    row.update({"actuator_" + k: v for k, v in trainer.evaluate(through_valves=True).items()})
                last = row
            if it % cfg.log_every == 0 or "eval_current_mm" in row:
                writer.writerow(row)
                fh.flush()
                trainer.history.append(row)
            note = f"{it / max(trainer.wall_s, 1e-9):.1f} it/s cost {row['loss']:.4f}"
            if last:
                note += f" eval {last['eval_current_mm']:.3f}/{last['eval_preview_mm']:.3f} mm"
            bar.update(1, note)
            if it % cfg.checkpoint_every == 0:
                trainer.save_checkpoint()
    finally:
        fh.close()
        bar.close()
    trainer.save_checkpoint()
    final = trainer.evaluate()
    if cfg.domain_randomization:
        final.update({"actuator_" + k: v for k, v in trainer.evaluate(through_valves=True).items()})
    plot_curve(trainer.history, out / "learning_curve.png", f"bptt seed {cfg.seed}, {cfg.iterations} steps")
    meta = {"algo": "bptt", "seed": cfg.seed, "iterations": cfg.iterations, "control_hz": cfg.control_hz, "wall_time_s": round(trainer.wall_s, 1),
            "limits_slew": trainer.limits.slew if cfg.limit_layer else None,
            "cpu": cpu_name(), "command": command or command_line(), "source_revision": revision,
            "config": cfg.to_dict(), "init_from": str(init_from) if init_from else None, "eval": {"what": f"{cfg.eval_targets} sampled targets (seed {cfg.seed + EVAL_SEED_OFFSET}) "
                                                     f"from home, ideal kinematics, {cfg.horizon} steps", **final},
            "threads": torch.get_num_threads(), "torch": torch.__version__}
    write_run_policy(out, trainer.actor.export_layers(), cfg.activation, trainer.layout, model, meta)
    return meta


def train(cfg, out, resume=None, progress=None, command=None, iterations=None) -> dict:
    """`boomd train --algo bptt`: the off-policy CLI's trainer interface (learn.config.TrainConfig in).

    Takes representation, scaling, seed, domain randomisation, horizon, eval interval and threads
    from the shared config; iterations only when given on the command line (the RL default of
    5×10⁴ critic steps means nothing here); every other knob keeps BpttConfig's SPEC §12 value
    (`python -m learn.bptt --help` sets them all).
    """
    if resume is not None:
        state = torch.load(resume, weights_only=False)
        bcfg = BpttConfig.from_dict(state["config"])
        out = Path(out) if out else Path(resume).parent
    else:
        d = BpttConfig()
        bcfg = dataclasses.replace(
            d, seed=cfg.seed, representation=cfg.representation, scaling=cfg.scaling,
            domain_randomization=bool(cfg.domain_randomization), horizon=cfg.horizon, threads=cfg.threads,
            iterations=int(iterations) if iterations else d.iterations,
            eval_every=d.eval_every if cfg.eval_every == type(cfg)().eval_every else cfg.eval_every)
        out = Path(out)
    meta = train_bptt(bcfg, out, resume=Path(resume) if resume else None, progress=progress is not False, command=command)
    ev = meta["eval"]
    return {"run_dir": str(out), "iterations": meta["iterations"], "wall_time_s": meta["wall_time_s"],
            "episodes": bcfg.eval_targets, "return": ev["eval_return"], "current_mm": ev["eval_current_mm"],
            "preview_mm": ev["eval_preview_mm"], "within_10mm": ev["eval_within_10mm"]}


# --- command line --------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser) -> None:
    d = BpttConfig()
    p.add_argument("--out", default=None, help="run directory (default: runs/bptt-seed<N>)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--iterations", type=int, default=d.iterations, help="gradient steps (default %(default)s)")
    p.add_argument("--rollouts", type=int, default=d.rollouts)
    p.add_argument("--window", type=int, default=d.window)
    p.add_argument("--horizon", type=int, default=d.horizon)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--hidden", type=int, nargs="+", default=d.hidden)
    p.add_argument("--activation", choices=sorted(ACTIVATIONS), default=d.activation)
    p.add_argument("--repr", dest="representation", default=d.representation)
    p.add_argument("--scaling", default=d.scaling)
    p.add_argument("--terminal-weight", type=float, default=d.terminal_weight)
    p.add_argument("--precision-weight", type=float, default=d.precision_weight)
    p.add_argument("--precision-form", choices=("joint", "separate"), default=d.precision_form)
    p.add_argument("--domain-randomization", action="store_true", help="train part of the rollouts through the bridge's actuator model")
    p.add_argument("--dr-fraction", type=float, default=d.dr_fraction)
    p.add_argument("--dr-deadband-gradient", choices=("exact", "straight-through"), default=d.dr_deadband_gradient)
    p.add_argument("--tanh-gradient-floor", type=float, default=d.tanh_gradient_floor,
                   help="tanh's derivative in the actor's backward pass at least this (training only; 0: tanh's own)")
    p.add_argument("--limit-gradient", choices=LIMIT_GRADIENTS, default=d.limit_gradient,
                   help="the limit layer's gradient: exact (none through a clipped request) or as if it passed the request")
    p.add_argument("--smooth-weight", type=float, default=d.smooth_weight)
    p.add_argument("--compensation", action="store_true", help="randomised rollouts through the daemon's deadband compensation")
    p.add_argument("--previous-command", action="store_true", help="the observation carries the last sent rates")
    p.add_argument("--face-observation", action="store_true",
                   help="the observation carries the bit's gap to the seek's face plane (the plan's collar, the seek's start)")
    p.add_argument("--precision-scale-mm", type=float, default=d.precision_scale_mm)
    p.add_argument("--face-weight", type=float, default=d.face_weight)
    p.add_argument("--funnel-weight", type=float, default=d.funnel_weight,
                   help="cost per mm of the bit nearer the collar's x than --funnel-slope × its distance from the collar "
                        "along the face, while seeking (default %(default)s: off)")
    p.add_argument("--funnel-slope", type=float, default=d.funnel_slope)
    p.add_argument("--face-margin-weight", type=float, default=d.face_margin_weight,
                   help="cost per mm of the bit nearer the seek's face plane than min(--face-margin-mm, --face-margin-slope × "
                        "its distance from the collar along the face), while seeking (default %(default)s: off)")
    p.add_argument("--face-margin-mm", type=float, default=d.face_margin_mm)
    p.add_argument("--face-margin-slope", type=float, default=d.face_margin_slope)
    p.add_argument("--range-weight", type=float, default=d.range_weight,
                   help="cost per step and joint deep in its range's last --range-margin (no joint parked at a limit; default %(default)s)")
    p.add_argument("--range-margin", type=float, default=d.range_margin)
    p.add_argument("--short-reach-fraction", type=float, default=d.short_reach_fraction,
                   help="of the training targets, drawn with the face at the near 5 %% of its distances (default 0)")
    p.add_argument("--range-push-weight", type=float, default=d.range_push_weight,
                   help="cost per step of the requested rate toward a range end, in the range margin (default 0)")
    p.add_argument("--time-weight", type=float, default=d.time_weight,
                   help="cost per step of the slowest joint's steps to go to the reaching posture nearest the start")
    p.add_argument("--time-per-move", action="store_true",
                   help="the time cost as the fraction of each move still to go (short moves weigh as much as long ones)")
    p.add_argument("--time-goal", choices=TIME_GOALS, default=d.time_goal,
                   help="the time cost's goal posture: nearest the start (DLS) or the time-optimal bound's")
    p.add_argument("--time-every-joint", type=float, default=d.time_every_joint,
                   help="add this times the mean over joints of each joint's steps to its goal")
    p.add_argument("--time-softness-steps", type=float, default=d.time_softness_steps)
    p.add_argument("--time-gate-mm", type=float, default=d.time_gate_mm)
    p.add_argument("--distance-form", choices=DISTANCE_FORMS, default=d.distance_form,
                   help="the distance cost of the summed errors or of twice the larger one (default %(default)s)")
    p.add_argument("--distance-weight", type=float, default=d.distance_weight,
                   help="extra cost per step and metre of collar + toe error (time pressure; default %(default)s)")
    p.add_argument("--align-weight", type=float, default=d.align_weight,
                   help="cost per step outside the 10 mm metric (a logistic step in the larger error; default %(default)s)")
    p.add_argument("--align-margin-mm", type=float, default=d.align_margin_mm,
                   help="the step's centre this far inside the 10 mm tolerance (default %(default)s)")
    p.add_argument("--align-softness-mm", type=float, default=d.align_softness_mm)
    p.add_argument("--sequential-fraction", type=float, default=d.sequential_fraction,
                   help="of the non-home restarts, the fraction that keep the posture the last hole ended in")
    p.add_argument("--near-fraction", type=float, default=d.near_fraction,
                   help="of the sequential restarts, the fraction whose next hole is about as far from the base as the bit")
    p.add_argument("--near-radial-mm", type=float, default=d.near_radial_mm)
    p.add_argument("--replay-fraction", type=float, default=d.replay_fraction,
                   help="of the sequential restarts, the fraction that replay one of the slowest moves so far (needs --time-weight)")
    p.add_argument("--replay-pool", type=int, default=d.replay_pool, help="how many of the slowest moves are kept")
    p.add_argument("--imitate", default=d.imitate, help="face-respecting moves to learn from (python -m learn.face_bound demos; several files comma-separated)")
    p.add_argument("--imitate-weight", type=float, default=d.imitate_weight)
    p.add_argument("--imitate-batch", type=int, default=d.imitate_batch)
    p.add_argument("--expert", default=d.expert, choices=("",) + EXPERTS,
                   help="a feedback controller whose rates the actor learns on its own states near the hole")
    p.add_argument("--expert-weight", type=float, default=d.expert_weight)
    p.add_argument("--expert-radius-mm", type=float, default=d.expert_radius_mm,
                   help="the expert's rates count where the collar is nearer than this")
    p.add_argument("--keep-out-weight", type=float, default=d.keep_out_weight,
                   help="cost per step of the squared difference between the rates and the daemon's face keep-out of them (labels)")
    p.add_argument("--value-weight", type=float, default=d.value_weight,
                   help="a learned critic's value at each window's end, times this (0: none; then set --terminal-weight 0)")
    p.add_argument("--value-gamma", type=float, default=d.value_gamma)
    p.add_argument("--value-lr", type=float, default=d.value_lr)
    p.add_argument("--value-hidden", type=int, nargs="+", default=d.value_hidden)
    p.add_argument("--value-steps", type=int, default=d.value_steps)
    p.add_argument("--value-warmup", type=int, default=d.value_warmup,
                   help="iterations in which only the critic learns (default %(default)s)")
    p.add_argument("--value-gate-mm", type=float, default=d.value_gate_mm,
                   help="the value counts where the window ends with collar + toe error above this (default %(default)s)")
    p.add_argument("--no-limit-layer", dest="limit_layer", action="store_false", help="train without boomd.limits in the loop")
    p.add_argument("--set", dest="output_settings", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="a change to the packaged daemon config the limit layer is built from, e.g. limits.slew=direction "
                        "(repeatable; recorded, and the policy records the slew mode it trained behind)")
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--eval-targets", type=int, default=d.eval_targets)
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--compile", action="store_true", help="torch.compile the window (a long warm-up; not faster on this CPU)")
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads (default 1: the machine is shared)")
    p.add_argument("--resume", metavar="CHECKPOINT", help="continue from RUN/checkpoint.pt (its config wins)")
    p.add_argument("--init-from", metavar="CHECKPOINT", help="start from another run's actor weights (new config)")
    p.add_argument("--quiet", action="store_true")


def config_from_args(args) -> BpttConfig:
    keys = {f.name for f in dataclasses.fields(BpttConfig)}
    values = {k: getattr(args, k) for k in keys if hasattr(args, k)}
    values["compile"] = bool(args.compile)
    return BpttConfig(**values)


def run_args(args) -> int:
    if args.resume:
        state = torch.load(args.resume, weights_only=False)
        cfg = BpttConfig.from_dict(state["config"])
        out = Path(args.out) if args.out else Path(args.resume).parent
    else:
        cfg = config_from_args(args)
        out = Path(args.out or f"runs/bptt-seed{cfg.seed}")
    os.environ.setdefault("OMP_NUM_THREADS", str(cfg.threads))
    meta = train_bptt(cfg, out, load_model(getattr(args, "model", None)), Path(args.resume) if args.resume else None,
                      progress=not args.quiet, init_from=Path(args.init_from) if args.init_from else None)
    ev = meta["eval"]
    print(f"wrote {out}/run.json and {out}/policy_layers.npz in {meta['wall_time_s']:.0f} s; "
          f"eval ε_current {ev['eval_current_mm']:.3f} mm, ε_preview {ev['eval_preview_mm']:.3f} mm, "
          f"aligned {100 * ev['eval_aligned_fraction']:.0f} %")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learn.bptt", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    p.add_argument("--model", help="boom model YAML (default: the packaged one)")
    return run_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
