"""The one way boomd reads a YAML file that a user hands it (daemon config, bridge config, drill
plan, fault script, boom model, training config).

Each limit is checked before the next stage can cost much: the file's size before it is read, UTF-8
before it is parsed, and the composed node graph (aliases, how far they expand, nesting depth)
before any Python object is built. So every bad file is one `ValidationError` naming it, and never
a traceback, a hang or a memory blow-up: a 1 kB alias bomb would otherwise expand to a structure
whose repr (or JSON, in the MCAP metadata) runs to gigabytes.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import yaml

from boomd.errors import ValidationError
from boomd.validate import cut

MAX_YAML_BYTES = 4 * 1024 * 1024  # the largest plan the protocol can address (4095 holes) is ~0.5 MB
MAX_YAML_ALIASES = 100  # `*name` references in one file
MAX_YAML_VALUES = 1_000_000  # nodes of the document with every alias expanded
MAX_YAML_DEPTH = 32  # nesting of mappings and sequences (our files use 4)
# An integer with more digits than the largest float has cannot be a number of ours.
MAX_INT_DIGITS = len(str(int(sys.float_info.max)))

_BaseLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's parser when installed


class _Refused(Exception):
    """A limit was hit; `mark` is where in the file (a yaml Mark) or None."""

    def __init__(self, message: str, mark=None):
        super().__init__(message)
        self.mark = mark


class _Loader(_BaseLoader):
    pass


def _bounded_int(loader, node):
    digits = sum(c.isdigit() for c in node.value)
    if digits > MAX_INT_DIGITS:
        raise _Refused(f"an integer of {digits} digits (no number of ours has more than {MAX_INT_DIGITS})", node.start_mark)
    return yaml.constructor.SafeConstructor.construct_yaml_int(loader, node)


_Loader.add_constructor("tag:yaml.org,2002:int", _bounded_int)


def _where(mark) -> str:
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""


def _children(node) -> list:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _check_graph(root) -> None:
    """Refuse a node graph that is recursive, nested too deep, uses too many aliases or expands
    (every alias replaced by what it names) to too many values. Iterative, memoised per node."""
    expanded: dict[int, int] = {}  # id(node) → its size with aliases expanded, once finished
    on_path: set[int] = set()
    aliases = 0
    stack = [(root, iter(_children(root)))]
    sizes = [1]
    on_path.add(id(root))
    while stack:
        node, children = stack[-1]
        child = next(children, None)
        if child is None:
            stack.pop()
            on_path.discard(id(node))
            size = sizes.pop()
            if size > MAX_YAML_VALUES:
                raise _Refused(f"it expands to more than {MAX_YAML_VALUES:,} values through its aliases "
                               f"({aliases} aliases); refused before building it", node.start_mark)
            expanded[id(node)] = size
            if sizes:
                sizes[-1] += size
            continue
        key = id(child)
        if key in on_path:
            raise _Refused("an alias refers to itself (a recursive structure)", child.start_mark)
        if key in expanded:  # a node met again: an alias to it
            aliases += 1
            if aliases > MAX_YAML_ALIASES:
                raise _Refused(f"uses more than {MAX_YAML_ALIASES} aliases", child.start_mark)
            sizes[-1] += expanded[key]
            continue
        if len(stack) >= MAX_YAML_DEPTH:
            raise _Refused(f"nested deeper than {MAX_YAML_DEPTH} levels", child.start_mark)
        stack.append((child, iter(_children(child))))
        sizes.append(1)
        on_path.add(key)


def _read_text(path: Path, what: str) -> str:
    name = cut(str(path))
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > MAX_YAML_BYTES:
                raise ValidationError(name, f"{what} is larger than {MAX_YAML_BYTES // 1024 ** 2} MiB ({size:,} bytes); refused unread")
            data = f.read(MAX_YAML_BYTES + 1)  # a special file's stat says 0
    except OSError as exc:
        raise ValidationError(name, f"cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > MAX_YAML_BYTES:
        raise ValidationError(name, f"{what} is larger than {MAX_YAML_BYTES // 1024 ** 2} MiB")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ValidationError(name, f"{what} is not UTF-8 text (byte 0x{data[exc.start]:02x} at line {line}, "
                                    f"column {column})") from None


def load_yaml_document(path: str | Path, what: str) -> tuple[Any, yaml.Node | None]:
    """The file's data and its node graph (for line numbers); `what` names the file's role in
    messages ("drill plan", "fault script", …). Raises `ValidationError` naming the file."""
    path = Path(path)
    name = cut(str(path))
    text = _read_text(path, what)
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None, None
        _check_graph(node)
        return loader.construct_document(node), node
    except _Refused as exc:
        raise ValidationError(name, f"{what}{_where(exc.mark)}: {exc}") from None
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc)
        where = _where(getattr(exc, "problem_mark", None))
        raise ValidationError(name, f"not valid YAML{where}: {cut(' '.join(str(problem).split()))}") from None
    except (ValueError, RecursionError) as exc:  # a value PyYAML's constructors cannot build
        raise ValidationError(name, f"{what}: cannot build a value: {cut(' '.join(str(exc).split()))}") from None
    finally:
        loader.dispose()


def load_yaml_file(path: str | Path, what: str) -> Any:
    """The file's data (None for an empty file), within the limits above."""
    return load_yaml_document(path, what)[0]
