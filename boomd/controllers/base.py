"""The one controller interface and its registry."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Callable

import numpy as np

from boomd.errors import BoomdError
from boomd.kinematics import Pose
from boomd.model import BoomModel
from boomd.plans import Hole
from boomd.validate import shown


class Controller(ABC):
    """Maps the measured joint posture and the target hole to joint rates (rad/s, mm/s).

    `reset` is called once per new target (a planning controller solves its IK there);
    `command` once per control cycle. The output is a request: the caller (the evaluator's
    action clip, the daemon's limit layer) decides what is applied.
    """

    name: str = "controller"

    def __init__(self, model: BoomModel):
        self.model = model

    def reset(self, q: np.ndarray, hole: Hole) -> None:  # noqa: B027 - optional hook
        """Start a new target from posture q."""

    @abstractmethod
    def command(self, q: np.ndarray, hole: Hole, pose: Pose | None = None, previous: np.ndarray | None = None) -> np.ndarray:
        """Joint rates for this cycle. `pose` is forward(model, q) when the caller has it already
        (the daemon computes it every cycle for its errors and log), so FK runs once a cycle;
        `previous` is the rate command sent last cycle (what the valves are still acting on)."""

    def trained_behind(self) -> dict:
        """The limit layer's settings a learned controller was trained behind (e.g. {"slew": "per_joint"}),
        as far as it records them; {} for one that was not trained (or records nothing)."""
        return {}

    def describe(self) -> dict:
        return {"name": self.name}


_REGISTRY: dict[str, Callable[..., Controller]] = {}
_PREFIXES: dict[str, Callable[..., Controller]] = {}


def register(name: str, prefix: bool = False):
    """Class decorator: make a controller selectable by `name` (or by `name:ARG` with prefix)."""
    def wrap(factory):
        (_PREFIXES if prefix else _REGISTRY)[name] = factory
        return factory
    return wrap


def available() -> list[str]:
    return sorted(_REGISTRY) + [f"{p}:PATH" for p in sorted(_PREFIXES)]


def make_controller(spec: str, model: BoomModel, **options) -> Controller:
    """Build a controller from its name, e.g. `resolved-rate` or `policy:policies/x.npz`."""
    if spec in _REGISTRY:
        return _REGISTRY[spec](model, **options)
    head, sep, arg = spec.partition(":")
    if sep and head in _PREFIXES:
        return _PREFIXES[head](model, arg, **options)
    raise BoomdError(f"unknown controller {shown(spec)}; available: {', '.join(available())}")
