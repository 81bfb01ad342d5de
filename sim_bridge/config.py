"""The bridge's configuration: one YAML file with every physical and timing parameter.

Like the daemon's config, unknown, missing or out-of-range keys are refused with the key path
(through boomd.validate). The packaged default (`sim_bridge/data/bridge.yaml`) carries the
SPEC §9 figures; `load_bridge_config(None)` returns it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from boomd import validate as v
from boomd.actuator import ENCODER_SCHEMA, VALVE_SCHEMA, EncoderParams, ValveParams
from boomd.errors import ValidationError
from boomd.limits import Compensation
from boomd.model import load_model
from boomd.yamlfile import load_yaml_file


def default_bridge_config_path() -> Path:
    return Path(__file__).resolve().parent / "data" / "bridge.yaml"


@dataclass(frozen=True)
class BridgeConfig:
    boom: str | None = None  # boom model YAML; None: the packaged one
    seed: int = 0
    time_scale: float = 1.0
    physics_hz: float = 500.0
    gravity: bool = True
    valve: ValveParams = field(default_factory=ValveParams)
    encoder: EncoderParams = field(default_factory=EncoderParams)
    comm_lost_timeout_s: float = 0.3
    start_q: tuple[float, ...] | None = None  # boomd units; None: home
    bus: dict = field(default_factory=lambda: {"interface": "virtual", "channel": "boomd"})
    source: str = ""

    def with_overrides(self, **changes) -> "BridgeConfig":
        return replace(self, **{k: val for k, val in changes.items() if val is not None})


_TOP = {"boom", "seed", "time_scale", "physics", "valve", "encoder", "node", "start_q", "bus"}
# section → key → boomd.validate.typed spec; every key optional (the dataclass defaults stand)
_PHYSICS = {"rate_hz": ("number", 500.0, 20000.0), "gravity": ("bool",)}
_NODE = {"comm_lost_timeout_s": ("number", 0.05, 10.0)}


def parse_bridge_config(data, source: str = "bridge.yaml") -> BridgeConfig:
    if data is None:
        data = {}
    v.mapping(data, source, set(), _TOP)
    out: dict = {"source": source}
    if data.get("boom") is not None:
        out["boom"] = v.string(data["boom"], f"{source}.boom")
    if "seed" in data:
        out["seed"] = v.typed(data["seed"], f"{source}.seed", ("int", 0, None))
    if "time_scale" in data:
        out["time_scale"] = v.number(data["time_scale"], f"{source}.time_scale", 0.01, 1000.0)
    if "physics" in data:
        p = v.section(data["physics"], f"{source}.physics", _PHYSICS, all_required=False)
        if "rate_hz" in p:
            rate = p["rate_hz"]
            # The encoder period and the daemon's 10 Hz must be whole numbers of physics steps.
            if abs(rate / 100.0 - round(rate / 100.0)) > 1e-9:
                raise ValidationError(f"{source}.physics.rate_hz", f"{rate:g} Hz must be a multiple of 100 Hz")
            out["physics_hz"] = rate
        if "gravity" in p:
            out["gravity"] = p["gravity"]
    if "valve" in data:
        out["valve"] = ValveParams(**v.section(data["valve"], f"{source}.valve", VALVE_SCHEMA, all_required=False))
    if "encoder" in data:
        out["encoder"] = EncoderParams(**v.section(data["encoder"], f"{source}.encoder", ENCODER_SCHEMA, all_required=False))
    if "node" in data:
        out.update(v.section(data["node"], f"{source}.node", _NODE, all_required=False))
    if data.get("start_q") is not None:
        out["start_q"] = tuple(v.vector(data["start_q"], f"{source}.start_q", 8))
    if "bus" in data:
        bus = data["bus"]
        if not isinstance(bus, dict) or "interface" not in bus:
            raise ValidationError(f"{source}.bus", "expected a mapping of python-can arguments with at least `interface`")
        v.string(bus["interface"], f"{source}.bus.interface")
        if "options" in bus:
            v.bus_options(bus["interface"], bus["options"], f"{source}.bus.options", set(bus) - {"options"})
        out["bus"] = dict(bus)
    cfg = BridgeConfig(**out)
    physics_dt = 1.0 / cfg.physics_hz
    ratio = cfg.encoder.period_s / physics_dt
    if abs(ratio - round(ratio)) > 1e-6:
        raise ValidationError(f"{source}.encoder.period_s", f"{cfg.encoder.period_s:g} s is not a whole number of physics steps ({physics_dt:g} s)")
    return cfg


def load_bridge_config(path: str | Path | None = None) -> BridgeConfig:
    path = Path(path) if path is not None else default_bridge_config_path()
    return parse_bridge_config(load_yaml_file(path, "bridge config"), str(path))


def parse_bus_spec(spec: str) -> dict:
    """`interface:channel[,key=value…]` (e.g. `socketcan:vcan0`, `udp_multicast:239.74.163.2,port=43200`)
    → python-can arguments; the extra keys go to `options` (interface-specific arguments)."""
    head, *extra = spec.split(",")
    interface, sep, channel = head.partition(":")
    if not interface:
        raise ValidationError("--bus", f"expected INTERFACE[:CHANNEL][,key=value…], got {v.shown(spec)}")
    import can

    if interface not in can.VALID_INTERFACES:
        raise ValidationError("--bus", f"unknown python-can interface {v.shown(interface)}; known: {', '.join(sorted(can.VALID_INTERFACES))}")
    out: dict = {"interface": interface}
    if sep and channel:
        out["channel"] = channel
    options = {}
    for item in extra:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValidationError("--bus", f"expected key=value after the channel, got {v.shown(item)}")
        try:
            options[key] = int(value)
        except ValueError:
            options[key] = {"true": True, "false": False}.get(value.lower(), value)
    if options:
        out["options"] = v.bus_options(interface, options, "--bus", out)
    return out


def actuator_assumption_warnings(daemon_config, bridge: BridgeConfig, model=None) -> list[str]:
    """Where the daemon's config assumes a gentler valve than the bridge simulates: its braking
    would stop a joint late, or its compensation fall short of the deadband. One line each.
    `model`: the daemon's boom (loaded from the config's `model` when not given); the
    compensation's lift is the daemon's own (boomd.limits.Compensation) as a fraction of a_max."""
    a, v, out = daemon_config.actuator, bridge.valve, []
    for key, bridge_value in (("lag_s", v.lag_s), ("dead_time_s", v.dead_time_s), ("gain_error", v.gain_error),
                              ("feedback_age_s", bridge.encoder.period_s)):
        if a[key] < bridge_value - 1e-12:
            where = "encoder.period_s" if key == "feedback_age_s" else f"valve.{key}"
            out.append(f"the daemon's actuator.{key} ({a[key]:g}) assumes less than the bridge's {where} "
                       f"({bridge_value:g}): its braking may stop a joint late")
    if model is None:
        model = load_model(daemon_config.path(daemon_config.model))
    compensation = Compensation.from_config(daemon_config, model)
    if compensation is not None:
        lifted = float(np.min(compensation.floor / np.asarray(model.a_max, float)))
        worst = v.deadband_fraction * (1.0 + v.deadband_spread)
        if lifted < worst - 1e-12:
            out.append(f"the daemon's compensation lifts to {lifted:.4g} of a_max but the bridge's deadband reaches "
                       f"{worst:.4g} (valve.deadband_fraction · (1 + deadband_spread)): small commands may stall")
    return out
