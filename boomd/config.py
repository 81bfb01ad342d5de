"""The daemon's configuration: one YAML file, validated with the key path in every message.

`load_config(path)` → `Config`; `load_config(None)` reads the packaged boomd/data/boomd.yaml.
Every key must be present (the packaged file is the starting point: `boomd config show`),
unknown keys are refused, numbers are range-checked. Model, plan and controller files are
loaded by `resolve()` so that `boomd config check` reports a bad plan or policy file too.
`version:` says which layout of keys the file has; an older one is refused with one message
naming what changed since (`CONFIG_CHANGES`).
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from boomd import validate as v
from boomd.clock import CLOCKS
from boomd.limits import SLEW_MODES
from boomd.errors import BoomdError, ValidationError
from boomd.yamlfile import load_yaml_file


def default_config_path() -> Path:
    return Path(str(resources.files("boomd") / "data" / "boomd.yaml"))


@functools.lru_cache(maxsize=1)
def _packaged() -> dict:
    return yaml.safe_load(default_config_path().read_text())


def packaged_rate_hz() -> float:
    """`timing.rate_hz` of the packaged config: the one place the control rate is written. Everything
    that steps the task (controllers, environments, trainers, the bridge's expectation of the daemon)
    takes its rate from a config, or from here by default."""
    return float(_packaged()["timing"]["rate_hz"])


def packaged_precision_mm() -> tuple[float, float]:
    """(collar, toe) of the packaged `alignment`: the daemon's ALIGNED tolerances, which the
    evaluator's "steps to precision" uses too."""
    a = _packaged()["alignment"]
    return float(a["precision_collar_mm"]), float(a["precision_toe_mm"])


CONFIG_VERSION = 3  # the layout of keys this boomd reads; a file without `version:` is version 1

# What each version changed, for the one message a config of an older version gets. Whoever renames,
# adds or removes a required key adds an entry for the next version here (and raises CONFIG_VERSION
# and the packaged file's `version:`). New keys' defaults are read from the packaged file, not here.
#   renamed: (old key, (new key, …)): the old value now lives in the new key(s)
#   added:   new keys or whole new sections
#   implied: for added keys, the value that does what the boomd before them did (no such key = this):
#            a log written by that daemon replays under this one with them (`upgrade_logged`)
CONFIG_CHANGES: dict[int, dict[str, Any]] = {
    2: {
        "renamed": (
            ("limits.valve_lag_s", ("actuator.lag_s",)),
            ("limits.dead_time_s", ("actuator.dead_time_s", "actuator.feedback_age_s")),  # split in two
            ("limits.gain_margin", ("actuator.gain_error",)),
            ("alignment.tol_mm", ("alignment.precision_collar_mm", "alignment.precision_toe_mm")),
        ),
        "added": ("version", "actuator.deadband_fraction", "output", "alignment.time_limit_s",
                  "logging.keep_mb", "logging.keep_days", "foxglove", "rig_pose", "timing.clock",
                  "feedback.bad_window_ms", "feedback.max_bad_in_window", "feedback.motion_window_ms",
                  "feedback.motion_min_fraction"),  # foxglove: optional, off when absent
    },
    3: {
        "added": ("limits.slew",),
        "implied": {"limits.slew": "per_joint"},
    },
}


def upgrade_logged(data: Any) -> Any:
    """A config an older daemon wrote into its log, in this version's layout, where every version
    since only added keys whose earlier meaning is known (`implied`): replaying last month's log
    must not depend on the daemon having been upgraded since. Anything else is returned as it is, for
    parse_config's one message (a renamed key's value has moved; only the operator can say where)."""
    version = data.get("version", 1) if isinstance(data, dict) else None
    if not isinstance(version, int) or isinstance(version, bool) or not 2 <= version < CONFIG_VERSION:
        return data
    out = copy.deepcopy(data)
    for later in range(version + 1, CONFIG_VERSION + 1):
        change = CONFIG_CHANGES[later]
        implied = change.get("implied", {})
        if change.get("renamed") or set(change.get("added", ())) - set(implied):
            return data
        for dotted, value in implied.items():
            section, key = dotted.split(".")
            if isinstance(out.get(section), dict):
                out[section].setdefault(key, value)
    out["version"] = CONFIG_VERSION
    return out


def _packaged_value(dotted: str) -> str:
    """`section.key` (or a whole section) of the packaged file, as the message shows it."""
    node = _packaged()
    for part in dotted.split("."):
        node = node[part]
    if isinstance(node, dict):
        return "{" + ", ".join(f"{k}: {_shown_default(x)}" for k, x in node.items()) + "}"
    return _shown_default(node)


def _shown_default(value) -> str:
    if value is None:
        return "null"
    return str(value).lower() if isinstance(value, bool) else f"{value:g}" if isinstance(value, float) else str(value)


def version_changes(since: int) -> str:
    """What changed after version `since`, up to CONFIG_VERSION, in one sentence per version."""
    parts = []
    for version in range(since + 1, CONFIG_VERSION + 1):
        change = CONFIG_CHANGES[version]
        renamed = [f"{old} → " + " + ".join(f"{new} (packaged {_packaged_value(new)})" for new in news)
                   for old, news in change.get("renamed", ())]
        added = [f"{key} (packaged {_packaged_value(key)})" for key in change.get("added", ())]
        text = f"version {version} renamed " + "; ".join(renamed) if renamed else f"version {version}"
        if added:
            text += (" and added " if renamed else " added ") + ", ".join(added)
        parts.append(text)
    return ". ".join(parts)


def _check_version(data: Any, source: str) -> None:
    """One message for a config of another version, before any key is checked (an old file
    would otherwise read as a list of missing and unknown keys)."""
    if not isinstance(data, dict):
        return
    version = data.get("version", 1)
    if isinstance(version, bool) or not isinstance(version, int):
        raise ValidationError(f"{source}.version", f"expected a whole number (this boomd reads version {CONFIG_VERSION}), "
                              f"got {v.shown(version)}")
    if version > CONFIG_VERSION:
        raise ValidationError(f"{source}.version", f"version {version} is newer than this boomd reads "
                              f"({CONFIG_VERSION}); install the boomd it was written for")
    if version < CONFIG_VERSION:
        given = "version 1 (it has no `version:` key)" if "version" not in data else f"version {version}"
        raise ValidationError(source, f"this config is {given}; this boomd reads version {CONFIG_VERSION}: "
                              f"{version_changes(version)}. Move your values to the new keys (start from "
                              f"`boomd config show`) and set version: {CONFIG_VERSION}")


# section → key → (type, lo, hi); type is "number", "int", "bool", "str"
_SCHEMA: dict[str, dict[str, tuple]] = {
    "limits": {
        "rate_scale": ("number", 0.01, 1.0),
        "ramp_time_s": ("number", 0.05, 10.0),
        "position_margin_deg": ("number", 0.0, 10.0),
        "position_margin_mm": ("number", 0.0, 100.0),
        "slew": ("str",),  # boomd.limits.SLEW_MODES: per_joint | direction
    },
    # What the daemon assumes of the joint nodes' valves: boomd.actuator's names and meanings.
    "actuator": {
        "lag_s": ("number", 0.0, 2.0),
        "dead_time_s": ("number", 0.0, 1.0),
        "feedback_age_s": ("number", 0.0, 1.0),
        "gain_error": ("number", 0.0, 0.5),
        "deadband_fraction": ("per_joint", 0.0, 0.5),
    },
    "output": {
        "deadband_compensation": ("bool",),
        "compensation_margin": ("number", 0.0, 2.0),
        "engage_fraction": ("number", 0.0, 1.0),
        "release_fraction": ("number", 0.0, 1.0),
        "keep_out": ("bool",),
        "keep_out_until_mm": ("number", 0.0, 1000.0),
    },
    "feedback": {
        "max_age_ms": ("number", 5.0, 1000.0),
        "max_bad_in_row": ("int", 1, 100),
        "counter_max_delta": ("int", 1, 14),
        "range_margin_deg": ("number", 0.0, 30.0),
        "range_margin_mm": ("number", 0.0, 500.0),
        "jump_factor": ("number", 1.0, 100.0),
        "jump_counts": ("int", 0, 10000),
        "stale_position_ms": ("number", 50.0, 10000.0),
        "stale_position_counts": ("int", 0, 1000),
        "stale_rate_fraction": ("number", 0.01, 1.0),
        "comm_lost_grace_cycles": ("int", 0, 100),
        "bad_window_ms": ("number", 50.0, 60000.0),
        "max_bad_in_window": ("int", 1, 100000),
        "motion_window_ms": ("number", 100.0, 60000.0),
        "motion_min_fraction": ("number", 0.0, 1.0),
    },
    "alignment": {
        "precision_collar_mm": ("number", 0.01, 1000.0),
        "precision_toe_mm": ("number", 0.01, 1000.0),
        "hold_cycles": ("int", 1, 1000),
        "still_fraction": ("number", 0.0, 1.0),
        "time_limit_s": ("number", 1.0, 3600.0),
    },
    "timing": {
        "rate_hz": ("number", 1.0, 100.0),
        "time_scale": ("number", 0.01, 1000.0),
        "clock": ("str",),  # boomd.clock.CLOCKS: monotonic (the machine) | bus (the sim bridge's BusClock frames)
        "sched_fifo": ("bool",),
        "sched_priority": ("int", 1, 99),
        "status_every_cycles": ("int", 1, 100),
    },
    "logging": {
        "enabled": ("bool",),
        "dir": ("str",),
        "rotate_mb": ("number", 0.1, 100000.0),
        "rotate_s": ("number", 1.0, 7 * 86400.0),
        "keep_mb": ("number", 0.0, 1e9),     # retention: oldest logs removed past this total; 0 = no limit
        "keep_days": ("number", 0.0, 36500.0),  # ... and past this age; 0 = no limit
        "chunk_kb": ("int", 1, 65536),
        "flush_interval_s": ("number", 0.01, 10.0),
        "raw_frames": ("bool",),
        "transforms": ("bool",),
    },
    "systemd": {
        "notify": ("bool",),
    },
}
_TOP = {"version", "bus", "model", "plan", "controller", *_SCHEMA}
_BUS_KEYS = {"interface", "channel"}
_BUS_OPTIONAL = {"bitrate", "receive_own_messages", "preserve_timestamps", "fd", "options", "multicast_interfaces"}

# Optional sections: a key left out (or the whole section) takes the packaged file's value.
_OPTIONAL: dict[str, dict[str, tuple]] = {
    # The Foxglove live view (boomd.live, the `live` extra): off unless asked for; loopback unless told.
    "foxglove": {
        "enabled": ("bool",),
        "host": ("str",),
        "port": ("int", 0, 65535),  # 0: any free port (its number is in the log's events)
        "queue": ("int", 1, 100000),  # cycles waiting for the publisher thread; more are dropped
    },
    # The fine-positioning stage after the controller's approach (boomd.controllers.finish).
    "finish": {
        "enabled": ("bool",),
        "enter_collar_mm": ("number", 0.1, 1000.0),
        "enter_toe_mm": ("number", 0.1, 1000.0),
        "gain": ("number", 0.05, 1.0),
        "blend": ("number", 0.01, 1.0),
        "done_collar_mm": ("number", 0.0, 100.0),
        "done_toe_mm": ("number", 0.0, 100.0),
        "max_rate_fraction": ("number", 0.01, 1.0),
        "coarse_above_mm": ("number", 0.0, 1000.0),
    },
}


@dataclass
class Config:
    """Validated configuration. Sections are plain dicts with every key present."""

    bus: dict
    model: str | None
    plan: str | None
    controller: str
    limits: dict
    actuator: dict
    output: dict
    feedback: dict
    alignment: dict
    timing: dict
    logging: dict
    systemd: dict
    source: str = ""
    base_dir: Path = field(default_factory=Path.cwd)
    raw: dict = field(default_factory=dict)
    foxglove: dict = field(default_factory=dict)
    finish: dict = field(default_factory=dict)
    rig_pose: Any = None  # boomd.plans.RigPose: the boom base in the tunnel's frame, for `frame: tunnel` plans

    @property
    def dt(self) -> float:
        """Control period in daemon time, s."""
        return 1.0 / self.timing["rate_hz"]

    def path(self, value: str | None) -> Path | None:
        """A model/plan/policy path from the config, relative to the config file's folder."""
        if value is None:
            return None
        p = Path(value).expanduser()
        return p if p.is_absolute() else self.base_dir / p

    def controller_spec(self) -> str:
        """`policy:FILE` with FILE resolved against the config folder when it names a file."""
        head, sep, arg = self.controller.partition(":")
        if sep and head == "policy" and arg not in ("", "default") and not Path(arg).is_absolute():
            beside = self.path(arg)
            if beside.is_file():
                return f"policy:{beside}"
        return self.controller

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.raw, sort_keys=False)


def parse_config(data: Any, source: str, base_dir: Path | None = None) -> Config:
    _check_version(data, source)
    v.mapping(data, source, _TOP, set(_OPTIONAL) | {"rig_pose"})
    bus = v.mapping(data["bus"], f"{source}.bus", _BUS_KEYS, _BUS_OPTIONAL)
    import can

    interface = v.string(bus["interface"], f"{source}.bus.interface")
    if interface not in can.VALID_INTERFACES:
        raise ValidationError(f"{source}.bus.interface", f"{v.shown(interface)} is not a python-can interface "
                              f"(known: {', '.join(sorted(can.VALID_INTERFACES))})")
    if not isinstance(bus["channel"], (str, int)) or isinstance(bus["channel"], bool):
        raise ValidationError(f"{source}.bus.channel", f"expected a channel name, got {v.shown(bus['channel'])}")
    if "bitrate" in bus:
        v.typed(bus["bitrate"], f"{source}.bus.bitrate", ("int", 10000, 1000000))
    for key in ("receive_own_messages", "preserve_timestamps"):
        if key in bus:
            v.typed(bus[key], f"{source}.bus.{key}", ("bool",))
    if bus.get("fd"):
        raise ValidationError(f"{source}.bus.fd", "the boomd protocol is classic CAN; fd must be false")
    if "multicast_interfaces" in bus:
        from boomd.can.bus import MULTICAST_INTERFACES

        v.string(bus["multicast_interfaces"], f"{source}.bus.multicast_interfaces", MULTICAST_INTERFACES)
        if interface != "udp_multicast":
            raise ValidationError(f"{source}.bus.multicast_interfaces", f"only for interface udp_multicast, not {interface}")
    if "options" in bus:
        v.bus_options(interface, bus["options"], f"{source}.bus.options", _BUS_KEYS | _BUS_OPTIONAL - {"options"})
    for key in ("model", "plan"):
        if data[key] is not None:
            v.string(data[key], f"{source}.{key}")
    controller = v.string(data["controller"], f"{source}.controller")
    sections = {}
    for name, schema in _SCHEMA.items():
        sections[name] = v.section(data[name], f"{source}.{name}", schema)
    for name, schema in _OPTIONAL.items():
        given = v.section(data.get(name) or {}, f"{source}.{name}", schema, all_required=False)
        sections[name] = {**_packaged()[name], **given} if name in _packaged() else given
    o = sections["output"]
    if o["release_fraction"] > o["engage_fraction"]:
        raise ValidationError(f"{source}.output.release_fraction", f"{o['release_fraction']:g} is above engage_fraction "
                              f"({o['engage_fraction']:g}): the hysteresis needs release ≤ engage")
    t, a = sections["timing"], sections["actuator"]
    if a["dead_time_s"] + a["feedback_age_s"] > 1.0 / t["rate_hz"]:
        raise ValidationError(f"{source}.actuator.dead_time_s", f"{a['dead_time_s']:g} s + feedback_age_s {a['feedback_age_s']:g} s "
                              f"is longer than the control period ({1.0 / t['rate_hz']:g} s at timing.rate_hz {t['rate_hz']:g}): "
                              "braking and the face keep-out take the command in flight to be the last one sent")
    if t["sched_fifo"] and t["time_scale"] != 1.0:
        raise ValidationError(f"{source}.timing.time_scale", "must be 1.0 when sched_fifo is on (a real-time run)")
    v.string(t["clock"], f"{source}.timing.clock", CLOCKS)
    v.string(sections["limits"]["slew"], f"{source}.limits.slew", SLEW_MODES)
    if t["clock"] == "bus" and t["time_scale"] != 1.0:
        raise ValidationError(f"{source}.timing.time_scale", "must be 1.0 with clock: bus (the bus clock sets the pace)")
    if t["clock"] == "bus" and t["status_every_cycles"] != 1:
        raise ValidationError(f"{source}.timing.status_every_cycles", "must be 1 with clock: bus (the bridge advances "
                              "once it has each cycle's status and errors frames)")
    from boomd.plans import parse_rig_pose

    rig_pose = parse_rig_pose(data.get("rig_pose"), f"{source}.rig_pose")  # optional: absent = null
    return Config(bus=dict(bus), model=data["model"], plan=data["plan"], controller=controller,
                  source=source, base_dir=base_dir or Path.cwd(), raw=copy.deepcopy(data), rig_pose=rig_pose,
                  **sections)


def load_config(path: str | Path | None = None) -> Config:
    path = Path(path) if path is not None else default_config_path()
    data = load_yaml_file(path, "daemon config")
    if data is None:
        raise ValidationError(str(path), "empty file")
    return parse_config(data, str(path), path.resolve().parent)


@dataclass
class Resolved:
    """The files a config names, loaded and checked together."""

    config: Config
    model: Any
    plan: Any
    controller: Any


def resolve(config: Config) -> Resolved:
    """Load model, plan and controller; errors name the config key and the file."""
    from boomd.controllers import finish, make_controller
    from boomd.model import load_model
    from boomd.plans import load_plan

    model = load_model(config.path(config.model))
    deadband = config.actuator["deadband_fraction"]
    if isinstance(deadband, list) and len(deadband) != model.n_joints:
        raise ValidationError(f"{config.source}.actuator.deadband_fraction",
                              f"{len(deadband)} values for a boom of {model.n_joints} joints")
    plan = load_plan(config.path(config.plan), model, config.rig_pose)
    if len(plan) == 0:
        raise ValidationError(f"{config.source}.plan", "the plan has no holes")
    try:
        controller = make_controller(config.controller_spec(), model, control_hz=config.timing["rate_hz"])
        controller = finish.wrap(controller, config, model)
    except BoomdError as exc:
        raise ValidationError(f"{config.source}.controller", str(exc)) from None
    except (OSError, ValueError, KeyError) as exc:
        raise ValidationError(f"{config.source}.controller", f"cannot load {v.shown(config.controller)}: {v.cut(str(exc))}") from None
    return Resolved(config, model, plan, controller)


def with_settings(config: Config, settings: list[str]) -> Config:
    """The config with `SECTION.KEY=VALUE` settings applied (VALUE read as YAML) and validated again,
    e.g. `output.deadband_compensation=false`: one run's variation without a second config file."""
    raw = copy.deepcopy(config.raw)
    for item in settings:
        path, eq, value = item.partition("=")
        section, dot, key = path.partition(".")
        if not eq or not dot or not isinstance(raw.get(section), dict) or key not in raw[section]:
            raise ValidationError("--set", f"expected SECTION.KEY=VALUE with a key of the config, got {v.shown(item)}")
        raw[section][key] = yaml.safe_load(value)
    out = parse_config(raw, f"{config.source} (with --set {' '.join(settings)})", config.base_dir)
    return out
