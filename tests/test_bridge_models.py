"""The bridge's valve and encoder models, its config file and the fault script format."""

import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from boomd.errors import ValidationError
from sim_bridge.config import (BridgeConfig, EncoderParams, ValveParams, load_bridge_config, parse_bridge_config,
                               parse_bus_spec)
from sim_bridge.faults import KINDS, FaultScript, load_faults
from sim_bridge.valves import EncoderBank, ValveBank

DT = 0.002


def _bank(model, **kw):
    kw.setdefault("deadband_spread", 0.0)  # the deadband exactly at its fraction of a_max
    return ValveBank(model.a_max, ValveParams(**kw), DT, np.random.default_rng(0))


def _run(bank, seconds, t0=0.0):
    flows = []
    for n in range(1, int(round(seconds / DT)) + 1):
        flows.append(bank.step(t0 + n * DT).copy())
    return np.array(flows)


# --- valves ---------------------------------------------------------------------------

def test_dead_time_delays_the_set_point(model):
    bank = _bank(model, gain_error=0.0, lag_s=0.0, dead_time_s=0.02)
    bank.command_all(0.5 * model.a_max, 0.0)
    flows = _run(bank, 0.05)
    assert np.all(flows[:9] == 0.0)  # up to 18 ms: nothing
    np.testing.assert_allclose(flows[10], 0.5 * model.a_max)  # at 22 ms it flows


def test_first_order_lag_reaches_63_percent_after_tau(model):
    bank = _bank(model, gain_error=0.0, lag_s=0.15, dead_time_s=0.0)
    bank.command_all(model.a_max, 0.0)
    flows = _run(bank, 0.6)
    at_tau = flows[int(round(0.15 / DT)) - 1]
    np.testing.assert_allclose(at_tau / model.a_max, 1 - math.exp(-1), rtol=1e-3)
    np.testing.assert_allclose(flows[-1] / model.a_max, 1 - math.exp(-4), rtol=1e-3)


def test_residual_deadband_blocks_small_commands(model):
    bank = _bank(model, gain_error=0.0, lag_s=0.0, dead_time_s=0.0, deadband_fraction=0.02)
    bank.command_all(0.019 * model.a_max, 0.0)
    assert np.all(_run(bank, 0.01) == 0.0)
    bank.command_all(-0.021 * model.a_max, 0.01)
    np.testing.assert_allclose(_run(bank, 0.01, 0.01)[-1], -0.021 * model.a_max)


def test_gain_error_is_seeded_and_bounded(model):
    a = _bank(model, gain_error=0.05).gain
    b = _bank(model, gain_error=0.05).gain
    np.testing.assert_array_equal(a, b)
    assert np.all(np.abs(a - 1) <= 0.05) and np.std(a) > 0
    other = ValveBank(model.a_max, ValveParams(gain_error=0.05), DT, np.random.default_rng(1)).gain
    assert not np.allclose(a, other)
    bank = _bank(model, gain_error=0.05, lag_s=0.0, dead_time_s=0.0)
    bank.command_all(0.5 * model.a_max, 0.0)
    np.testing.assert_allclose(_run(bank, 0.004)[-1], 0.5 * model.a_max * a)


def test_saturation_at_a_max(model):
    bank = _bank(model, gain_error=0.05, lag_s=0.0, dead_time_s=0.0)
    bank.command_all(10 * model.a_max, 0.0)
    np.testing.assert_allclose(_run(bank, 0.01)[-1], model.a_max)
    bank.command_all(-np.inf * np.ones(8), 0.01)
    np.testing.assert_allclose(_run(bank, 0.01, 0.01)[-1], -model.a_max)


def test_hold_stops_at_once_and_cancels_pending(model):
    bank = _bank(model, gain_error=0.0, lag_s=0.0, dead_time_s=0.02)
    bank.command(3, 0.05, 0.0)
    bank.hold(3)
    assert np.all(_run(bank, 0.05)[:, 3] == 0.0)


# --- encoders -------------------------------------------------------------------------

def test_encoder_resolutions_are_spec_6(model):
    enc = EncoderBank(model.prismatic, EncoderParams(noise_counts=0), np.random.default_rng(0))
    np.testing.assert_allclose(enc.resolution[~model.prismatic], 2 * np.pi / 2 ** 18)
    np.testing.assert_allclose(enc.resolution[model.prismatic], 0.05)
    q = np.array([0.1234567, -0.2, 123.456, 1.0, 0.3, -0.5, 2.0, 77.77])
    measured = enc.sample(q)
    assert np.all(np.abs(measured - q) <= enc.resolution / 2 + 1e-12)
    np.testing.assert_allclose(measured / enc.resolution, np.rint(measured / enc.resolution), atol=1e-6)


def test_encoder_noise_is_at_most_one_count_and_present(model):
    enc = EncoderBank(model.prismatic, EncoderParams(noise_counts=1), np.random.default_rng(0))
    exact = EncoderBank(model.prismatic, EncoderParams(noise_counts=0), np.random.default_rng(0))
    q = np.full(8, 0.3)
    diffs = np.array([enc.counts(q) - exact.counts(q) for _ in range(500)])
    assert set(np.unique(diffs)) == {-1, 0, 1}


# --- plant (MuJoCo) --------------------------------------------------------------------

def test_plant_follows_the_valve_with_lag_and_holds_end_stops(model):
    pytest.importorskip("mujoco")
    from sim_bridge.plant import Plant

    cfg = BridgeConfig(valve=ValveParams(gain_error=0.0, deadband_fraction=0.0))
    plant = Plant(model, cfg)
    rates = 0.5 * model.a_max
    rates[3] = -rates[3]
    plant.valves.command_all(rates, 0.0)
    plant.step(int(2.0 / plant.dt))
    # Ideal motion minus what dead time and lag cost: 2 s − 0.02 s − τ (0.15 s), within a few %.
    expected = rates * (2.0 - 0.02 - 0.15)
    np.testing.assert_allclose(plant.q, expected, rtol=0.05, atol=2e-3)
    assert plant.steps_per_sample == 5 and plant.dt == pytest.approx(0.002)
    # Telescope against its lower stop: it stays at the stop.
    plant.valves.command_all(-model.a_max, plant.t)
    plant.step(int(15.0 / plant.dt))
    assert plant.q[2] == pytest.approx(model.q_min[2], abs=0.1)


def test_stuck_joint_does_not_move(model):
    pytest.importorskip("mujoco")
    from sim_bridge.plant import Plant

    plant = Plant(model, BridgeConfig())
    plant.stuck[4] = True
    plant.valves.command_all(0.5 * model.a_max, 0.0)
    plant.step(500)
    assert abs(plant.q[4]) < 1e-4 and abs(plant.q[5]) > 0.02


# --- config -----------------------------------------------------------------------------

def test_default_config_carries_the_spec_figures():
    cfg = load_bridge_config()
    assert cfg.physics_hz >= 500 and cfg.gravity
    assert cfg.valve.deadband_fraction == 0.02 and cfg.valve.lag_s == 0.15
    assert cfg.valve.gain_error == 0.05 and cfg.valve.dead_time_s == 0.02
    assert cfg.encoder.period_s == 0.01 and cfg.encoder.revolute_counts_per_turn == 2 ** 18
    assert cfg.encoder.linear_resolution_mm == 0.05 and cfg.encoder.noise_counts == 1
    assert cfg.comm_lost_timeout_s == 0.3 and cfg.bus["interface"] == "virtual"


@pytest.mark.parametrize("data, where", [
    ({"physics": {"rate_hz": 200}}, "physics.rate_hz"),
    ({"physics": {"rate_hz": 550}}, "physics.rate_hz"),
    ({"valve": {"lag": 0.1}}, "valve.lag"),
    ({"valve": {"gain_error": -0.1}}, "valve.gain_error"),
    ({"encoder": {"noise_counts": 0.5}}, "encoder.noise_counts"),
    ({"encoder": {"period_s": 0.003}}, "encoder.period_s"),
    ({"node": {"comm_lost_timeout_s": "x"}}, "node.comm_lost_timeout_s"),
    ({"start_q": [0, 0]}, "start_q"),
    ({"speed": 2}, "speed"),
    ({"bus": {"channel": "x"}}, "bus"),
])
def test_bad_config_is_refused_with_the_key_path(data, where):
    with pytest.raises(ValidationError) as err:
        parse_bridge_config(data, "b.yaml")
    assert f"b.yaml: {where}" in str(err.value)


def test_bus_spec():
    assert parse_bus_spec("socketcan:vcan0") == {"interface": "socketcan", "channel": "vcan0"}
    assert parse_bus_spec("virtual") == {"interface": "virtual"}
    assert parse_bus_spec("udp_multicast:239.1.2.3,port=43200") == {
        "interface": "udp_multicast", "channel": "239.1.2.3", "options": {"port": 43200}}
    with pytest.raises(ValidationError, match="key=value"):
        parse_bus_spec("virtual:x,port")
    with pytest.raises(ValidationError, match="nosuchbus"):
        parse_bus_spec("nosuchbus:x")


# --- fault scripts ------------------------------------------------------------------------

ALL_KINDS = """
faults:
  - {at_s: 1.0, kind: node_silent, joint: 5, duration_s: 2.0}
  - {at_s: 2.0, kind: frozen_counter, joint: 1}
  - {at_s: 3.0, kind: bad_crc, joint: 2, duration_s: 0.5}
  - {at_s: 4.0, kind: stale_position, joint: 3, duration_s: 1}
  - {at_s: 5.0, kind: noise_burst, joint: 4, duration_s: 1, noise: 0.01}
  - {at_s: 6.0, kind: stuck_joint, joint: 6, duration_s: 1}
  - {at_s: 7.0, kind: encoder_drift, joint: 7, duration_s: 2, drift_per_s: 0.001}
  - {at_s: 8.0, kind: delay, joint: 8, duration_s: 1, delay_ms: 80}
  - {at_s: 9.0, kind: bus_flood, duration_s: 1, rate_hz: 2000}
  - {at_s: 1.5, kind: counter_skip, joint: 1, skip: 5}
  - {at_s: 1.5, kind: second_sender, joint: 2, offset: 0.2}
  - {at_s: 1.5, kind: position_jump, joint: 3, offset: 50}
  - {at_s: 1.5, kind: overspeed, joint: 4}
  - {at_s: 1.5, kind: out_of_range, joint: 5}
  - {at_s: 1.5, kind: node_fault, joint: 6}
"""


def _write(tmp_path, text):
    path = tmp_path / "faults.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def test_every_kind_parses_and_acts_when_scheduled(tmp_path):
    faults = load_faults(_write(tmp_path, ALL_KINDS))
    assert sorted(f.kind for f in faults) == sorted(KINDS)
    script = FaultScript(faults)
    assert script.has("node_silent", 4, 1.5) and not script.has("node_silent", 4, 3.0)
    assert not script.has("node_silent", 3, 1.5)
    assert script.has("frozen_counter", 0, 1e6)  # no duration: until the end
    assert script.noise_sigma(3, 5.5) == 0.01 and script.noise_sigma(3, 6.5) == 0.0
    assert script.drift(6, 8.0) == pytest.approx(0.001)
    assert script.delay_s(7, 8.5) == pytest.approx(0.08) and script.delay_s(6, 8.5) == 0.0
    assert script.flood_rate_hz(9.5) == 2000 and script.flood_rate_hz(10.5) == 0.0
    assert [t for t, _, _ in script.transitions()] == sorted(t for t, _, _ in script.transitions())


@pytest.mark.parametrize("entry, where, line", [
    ("{at_s: 1, kind: node_deaf, joint: 1}", "faults[2].kind", 4),
    ("{at_s: 1, kind: node_silent, joint: 1, colour: red}", "faults[2].colour", 4),
    ("{at_s: 1, kind: node_silent, joint: 1, noise: 0.1}", "faults[2].noise", 4),
    ("{at_s: 1, kind: noise_burst, joint: 1}", "faults[2].noise", 4),
    ("{at_s: 1, kind: node_silent}", "faults[2].joint", 4),
    ("{at_s: 1, kind: node_silent, joint: 9}", "faults[2].joint", 4),
    ("{at_s: 1, kind: bus_flood, joint: 1, rate_hz: 10}", "faults[2].joint", 4),
    ("{at_s: -1, kind: node_silent, joint: 1}", "faults[2].at_s", 4),
    ("{kind: node_silent, joint: 1}", "faults[2].at_s", 4),
    ("{at_s: 1, kind: delay, delay_ms: 10, duration_s: 0}", "faults[2].duration_s", 4),
])
def test_bad_fault_is_refused_with_its_position(tmp_path, entry, where, line):
    text = f"""\
faults:
  - {{at_s: 1, kind: node_silent, joint: 1}}
  - {{at_s: 2, kind: bad_crc, joint: 2}}
  - {entry}
"""
    path = _write(tmp_path, text)
    with pytest.raises(ValidationError) as err:
        load_faults(path)
    assert f"faults.yaml: {where}" in str(err.value)
    assert f"(line {line})" in str(err.value)


def test_block_style_fault_points_at_the_key_line(tmp_path):
    path = _write(tmp_path, """\
        faults:
          - at_s: 12.5
            kind: node_silent
            joint: 5
            duration_s: 2.0
            delay_ms: 3
        """)
    with pytest.raises(ValidationError, match=r"faults\[0\]\.delay_ms: .*\(line 6\)"):
        load_faults(path)


def test_top_level_must_be_faults(tmp_path):
    with pytest.raises(ValidationError, match=r"fault\.yaml: fault: unknown key"):
        from sim_bridge.faults import parse_faults
        parse_faults({"fault": []}, "fault.yaml")


def test_the_docs_table_of_fault_kinds_is_sim_bridge_faults_kinds():
    """docs/sim-bridge.md lists every kind with the daemon's code sim_bridge.faults.KINDS names,
    and every code is one of the DBC's FaultCode table: one vocabulary."""
    import re

    from boomd.can import FaultCode

    doc = (Path(__file__).resolve().parents[1] / "docs" / "sim-bridge.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \|.*\| (\S+)[^|]*\|$", doc, re.M))
    assert set(rows) == set(KINDS)
    for kind, (_, _, code) in KINDS.items():
        assert rows[kind].rstrip(";:") == (code or "none"), kind
        assert code is None or code in FaultCode.__members__
