"""Small helpers for validating parsed YAML with the key path in every message, and the rejected
value shown cut (`shown`), so that one bad value is one short line."""

from __future__ import annotations

import importlib
import inspect
import math
import reprlib
from typing import Any, Iterable

from boomd.errors import ValidationError


MESSAGE_VALUE_CHARS = 80  # an error message shows at most this much of a rejected value
_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxdict, _REPR.maxlist, _REPR.maxtuple, _REPR.maxset = 3, 4, 6, 6, 6
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = MESSAGE_VALUE_CHARS


def cut(text: str, limit: int = MESSAGE_VALUE_CHARS) -> str:
    """`text` cut to `limit` characters, "…" marking the cut."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def shown(value: Any) -> str:
    """A rejected value as a message shows it: its repr, cut, and never built in full (a
    1 MB string, a 400-digit integer, a structure an alias multiplies)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 128:
        try:
            digits = str(abs(value))
        except ValueError:  # beyond Python's int-to-text limit
            return "an integer of thousands of digits"
        return f"{'-' if value < 0 else ''}{digits[:12]}…({len(digits)} digits)"
    if isinstance(value, str):
        return cut(repr(value[: MESSAGE_VALUE_CHARS + 1]))
    return cut(_REPR.repr(value))


def mapping(value: Any, path: str, required: set[str], optional: set[str] = frozenset()) -> dict:
    """Check that `value` is a mapping with exactly the allowed keys."""
    if not isinstance(value, dict):
        raise ValidationError(path, f"expected a mapping, got {type(value).__name__}")
    unknown = sorted(set(map(str, value)) - required - set(optional))
    if unknown:
        raise ValidationError(f"{path}.{cut(unknown[0])}", f"unknown key (allowed: {', '.join(sorted(required | set(optional)))})")
    missing = sorted(required - set(value))
    if missing:
        raise ValidationError(f"{path}.{missing[0]}", "missing key")
    return value


def number(value: Any, path: str, lo: float | None = None, hi: float | None = None) -> float:
    """A finite number within [lo, hi]. Integers are compared exactly, so one too large for a
    float is refused by its range (or as too large) rather than by an OverflowError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValidationError(path, f"expected a number, got {shown(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValidationError(path, f"not a finite number: {value}")
    text = f"{value:g}" if isinstance(value, float) or value.bit_length() < 64 else shown(value)
    if lo is not None and value < lo:
        raise ValidationError(path, f"{text} is below the minimum {lo:g}")
    if hi is not None and value > hi:
        raise ValidationError(path, f"{text} is above the maximum {hi:g}")
    try:
        return float(value)
    except OverflowError:
        raise ValidationError(path, f"{text} is too large for a number") from None


def vector(value: Any, path: str, length: int) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ValidationError(path, f"expected a list of {length} numbers, got {shown(value)}")
    return [number(v, f"{path}[{i}]") for i, v in enumerate(value)]


def string(value: Any, path: str, choices: Iterable[str] | None = None) -> str:
    if not isinstance(value, str) or not value:
        raise ValidationError(path, f"expected a non-empty string, got {shown(value)}")
    if choices is not None and value not in choices:
        raise ValidationError(path, f"{shown(value)} is not one of {', '.join(choices)}")
    return value


def label(value: Any, path: str, max_chars: int) -> str:
    """A name that travels on: into logs, status lines, systemd's notify datagram (where a newline
    starts a new field). A non-empty printable string without surrounding spaces, at most
    `max_chars` long; anything else (null, a number YAML read from `id: 010`, a list) is refused."""
    if not isinstance(value, str):
        hint = " (quote it to make it text)" if isinstance(value, (int, float)) and not isinstance(value, bool) else ""
        raise ValidationError(path, f"expected a string, got {shown(value)}{hint}")
    if not value:
        raise ValidationError(path, "empty")
    if len(value) > max_chars:
        raise ValidationError(path, f"{len(value):,} characters, at most {max_chars} allowed: {shown(value)}")
    bad = next((i for i, c in enumerate(value) if not c.isprintable()), None)
    if bad is not None:
        raise ValidationError(path, f"must be printable text, has {value[bad]!r} at position {bad}: {shown(value)}")
    if value != value.strip():
        raise ValidationError(path, f"leading or trailing space in {shown(value)}")
    return value


def typed(value: Any, path: str, spec: tuple):
    """A value by its schema entry: ("number", lo, hi), ("int", lo, hi), ("bool",) or ("str",);
    lo and hi may be None."""
    kind = spec[0]
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValidationError(path, f"expected true or false, got {shown(value)}")
        return value
    if kind == "str":
        return string(value, path)
    if kind == "per_joint":  # one number for every joint, or a list with one per joint (checked by the caller)
        if isinstance(value, list):
            return [number(x, f"{path}[{i}]", spec[1], spec[2]) for i, x in enumerate(value)]
        return number(value, path, spec[1], spec[2])
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValidationError(path, f"expected an integer, got {shown(value)}")
        number(value, path, spec[1], spec[2])
        return int(value)
    return number(value, path, spec[1], spec[2])


def section(value: Any, path: str, schema: dict[str, tuple], all_required: bool = True) -> dict:
    """A mapping checked against `schema` (key → `typed` spec): every key required, or with
    `all_required=False` each optional; returns the keys present, validated."""
    m = mapping(value, path, set(schema) if all_required else set(), set(schema))
    return {k: typed(m[k], f"{path}.{k}", spec) for k, spec in schema.items() if k in m}


def bus_options(interface: str, options: Any, path: str, top_level: Iterable[str]) -> dict:
    """`bus.options`: python-can hands unknown keyword arguments on silently (every interface
    takes **kwargs), so a misspelt option would be ignored on the machine. Accepted are the
    parameters the interface's class (or python-can's BusABC) names, less the keys of the bus
    mapping itself (`top_level`), which belong there."""
    if not isinstance(options, dict):
        raise ValidationError(path, f"expected a mapping of python-can arguments, got {shown(options)}")
    if not options:
        return options
    import can

    try:
        module_name, class_name = can.interfaces.BACKENDS[interface]
        bus_class = getattr(importlib.import_module(module_name), class_name)
    except (KeyError, ImportError, AttributeError) as exc:
        raise ValidationError(path, f"cannot check: python-can cannot load interface {shown(interface)} "
                                    f"({cut(str(exc))})") from None
    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    top = set(top_level) | {"interface", "channel"}
    accepted = {name for cls in (bus_class, can.BusABC) for name, p in inspect.signature(cls.__init__).parameters.items()
                if name != "self" and p.kind in named} - top
    for key in options:
        where = f"{path}.{cut(str(key))}"
        if key in top:
            raise ValidationError(where, "belongs in the bus mapping itself, not under options")
        if key not in accepted:
            raise ValidationError(where, f"not an argument of python-can's {interface} interface "
                                         f"({bus_class.__name__} takes: {', '.join(sorted(accepted))})")
    return options
