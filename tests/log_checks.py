"""Checks of a log as a standard reader sees it: the mcap library's own reader, a strict JSON
parser (no NaN/Infinity, RFC 8259) and each channel's JSON schema (the keywords boomd's
schemas use: type, properties, items)."""

from __future__ import annotations

import json

from mcap.reader import NonSeekingReader

JSON_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def _refuse_constant(name):
    raise ValueError(f"not JSON: {name}")


def strict_loads(data: bytes):
    return json.loads(data, parse_constant=_refuse_constant)


def _is(value, kind: str) -> bool:
    if kind == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, JSON_TYPES[kind])


def schema_errors(value, schema: dict, where: str = "") -> list[str]:
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        if not any(_is(value, k) for k in kinds):
            return [f"{where or '/'}: {value!r} is not {' or '.join(kinds)}"]
    out = []
    if isinstance(value, dict):
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                out += schema_errors(value[key], sub, f"{where}/{key}")
    if isinstance(value, list) and "items" in schema:
        for i, item in enumerate(value):
            out += schema_errors(item, schema["items"], f"{where}/{i}")
    return out


def check_standard(path) -> dict[str, int]:
    """Every message of a whole file, read by the mcap library, parses as strict JSON and fits
    its channel's schema; returns the message count per topic (AssertionError otherwise)."""
    counts: dict[str, int] = {}
    bad = []
    with open(path, "rb") as f:
        for schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            try:
                value = strict_loads(message.data)
            except ValueError as exc:
                bad.append(f"{channel.topic} #{message.sequence}: {exc}")
                continue
            assert schema is not None and schema.encoding == "jsonschema", channel.topic
            bad += [f"{channel.topic} #{message.sequence} {e}" for e in schema_errors(value, json.loads(schema.data))]
    assert not bad, f"{len(bad)} messages fail a standard reader, e.g. {bad[:3]}"
    return counts
