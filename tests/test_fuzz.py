"""The daemon's receive path against arbitrary frames (hypothesis; `boomd bench fuzz` sends 10⁵):
the daemon, seeking through the sim bridge in lock step, never raises, counts every frame that
fails E2E on a feedback or operator id in Stats.drops, and sends no RateCommand outside a_max
or the slew limit."""

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("mujoco")

from boomd.benchmarks import faults, fuzz  # noqa: E402
from boomd.can import Codec  # noqa: E402

CODEC = Codec()
DBC_IDS = sorted(CODEC.ids)


@pytest.fixture(scope="module")
def rig():
    """One lock-step session, opened and seeking its first hole; examples step it on."""
    r = faults._Rig(faults.Case("fuzz", "hypothesis", at_s=0.0, run_s=1e9), max_holes=None)
    r.daemon.open()
    r.limits = faults.LimitCheck(r.daemon.limit_params, r.codec, r.daemon.n)
    r.checked = 0
    _cycles(r, 30)
    assert r.daemon.state.name == "SEEKING"
    yield r
    r.daemon.shutdown("test done")
    r.monitor.shutdown()
    r.bridge.close()


def _cycles(r, n):
    s, bridge = r.session, r.bridge
    for _ in range(n):
        for _ in range(10):
            bridge.tick()
            s.panel.poll(bridge.t)
        s.clock.sleep_until(bridge.t)
        r.daemon.step()  # raises if the receive path does


@st.composite
def frames(draw):
    fid = draw(st.one_of(st.sampled_from(DBC_IDS), st.integers(0, 0x7FF)))
    extended = draw(st.booleans()) and draw(st.booleans())
    if extended:
        fid = draw(st.integers(0, (1 << 29) - 1))
    data = bytearray(draw(st.binary(min_size=0, max_size=8)))
    if draw(st.booleans()) and len(data) == 8 and not extended and fid in CODEC.ids:
        # valid E2E: the codec's CRC over the drawn payload (valid-looking, wrong content)
        data = bytearray(CODEC._protect(CODEC.db.get_message_by_frame_id(fid), bytes(data)).data)
    return can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=extended)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(batch=st.lists(frames(), min_size=1, max_size=60))
def test_receive_path_survives_arbitrary_frames(rig, batch):
    drops = rig.daemon.stats.drops
    keys = ("bad_crc", "bad_length", "operator_bad", "error_frames")
    before = {k: drops[k] for k in keys}
    expected = dict.fromkeys(keys, 0)
    for msg in batch:
        key = fuzz.must_count(CODEC, msg)
        if key is not None:
            expected[key] += 1
        rig.monitor.send(msg)
    _cycles(rig, 2)
    assert {k: drops[k] - before[k] for k in keys} == expected
    for _, commands, _ in rig.watch.cycles[rig.checked:]:
        for f in commands:
            assert rig.limits.check(f), rig.limits.violations[-1]
    rig.checked = len(rig.watch.cycles)


def test_fuzz_bench_counts_and_limits_hold():
    """A short run of the bench itself (every class)."""
    r = fuzz.run_fuzz(3000)
    assert all(fuzz.verdicts(r).values()), fuzz.verdicts(r)
    assert r["frames"] == 3000 and r["command_frames_checked"] > 0
