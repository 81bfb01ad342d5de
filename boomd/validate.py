"""Small helpers for validating parsed YAML with the key path in every message."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from boomd.errors import ValidationError


def load_yaml(path: str | Path) -> Any:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValidationError(str(path), f"cannot read: {exc.strerror or exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ValidationError(str(path), f"not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None


def mapping(value: Any, path: str, required: set[str], optional: set[str] = frozenset()) -> dict:
    """Check that `value` is a mapping with exactly the allowed keys."""
    if not isinstance(value, dict):
        raise ValidationError(path, f"expected a mapping, got {type(value).__name__}")
    unknown = sorted(set(map(str, value)) - required - set(optional))
    if unknown:
        raise ValidationError(f"{path}.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(required | set(optional)))})")
    missing = sorted(required - set(value))
    if missing:
        raise ValidationError(f"{path}.{missing[0]}", "missing key")
    return value


def number(value: Any, path: str, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValidationError(path, f"expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValidationError(path, f"not a finite number: {value}")
    if lo is not None and value < lo:
        raise ValidationError(path, f"{value:g} is below the minimum {lo:g}")
    if hi is not None and value > hi:
        raise ValidationError(path, f"{value:g} is above the maximum {hi:g}")
    return value


def vector(value: Any, path: str, length: int) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ValidationError(path, f"expected a list of {length} numbers, got {value!r}")
    return [number(v, f"{path}[{i}]") for i, v in enumerate(value)]


def string(value: Any, path: str, choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(value, str) or not value:
        raise ValidationError(path, f"expected a non-empty string, got {value!r}")
    if choices is not None and value not in choices:
        raise ValidationError(path, f"{value!r} is not one of {', '.join(choices)}")
    return value
