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


def typed(value: Any, path: str, spec: tuple):
    """A value by its schema entry: ("number", lo, hi), ("int", lo, hi), ("bool",) or ("str",);
    lo and hi may be None."""
    kind = spec[0]
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValidationError(path, f"expected true or false, got {value!r}")
        return value
    if kind == "str":
        return string(value, path)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValidationError(path, f"expected an integer, got {value!r}")
        number(value, path, spec[1], spec[2])
        return int(value)
    return number(value, path, spec[1], spec[2])


def section(value: Any, path: str, schema: dict[str, tuple], all_required: bool = True) -> dict:
    """A mapping checked against `schema` (key → `typed` spec): every key required, or with
    `all_required=False` each optional; returns the keys present, validated."""
    m = mapping(value, path, set(schema) if all_required else set(), set(schema))
    return {k: typed(m[k], f"{path}.{k}", spec) for k, spec in schema.items() if k in m}
