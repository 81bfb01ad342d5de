"""The pause witness of `boomd bench demo`: a process that was not run for a while says so."""

import os
import signal
import time

import pytest

from boomd.benchmarks.pauses import PauseWitness


def test_witness_reports_the_time_it_was_stopped():
    with PauseWitness(threshold_s=0.01) as witness:
        stopped = time.monotonic()
        os.kill(witness._proc.pid, signal.SIGSTOP)
        time.sleep(0.15)
        os.kill(witness._proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        time.sleep(0.5)  # time to run again and say so, on a busy machine too
    pauses = witness.result
    long = pauses.longer_than(0.1)
    assert long, pauses.spans
    assert pauses.overlapping(stopped + 0.05, resumed - 0.05)
    assert not pauses.overlapping(resumed + 1.0, resumed + 2.0)
    assert 0.1 / pauses.watched_s <= pauses.paused_fraction <= 1.0


def test_overruns_are_attributed_to_the_pauses_they_overlap():
    from boomd.benchmarks.pauses import Pauses, attribute_overruns, overrun_table

    pauses = Pauses([(10.0, 10.05), (11.0, 11.006), (11.5, 11.501)], watched_s=10.0, cpu=1)
    spans = [[10.01, 10.06, 10], [12.0, 12.006, 1]]
    a = attribute_overruns(spans, pauses, period_s=0.005)  # one daemon period at 20×
    assert a["overruns_in_machine_pauses"] == 10 and a["overruns_outside_pauses"] == 1
    assert a["pauses_over_period"] == 2 and a["pauses_over_10ms"] == 1
    assert a["longest_pause_ms"] == pytest.approx(50.0) and a["pause_interval_median_ms"] == pytest.approx(1000.0)
    assert a["paused_fraction"] == pytest.approx(0.057 / 10.0)
    assert attribute_overruns([[10.0505, 10.06, 3]], pauses, 0.005)["overruns_in_machine_pauses"] == 3  # within 1 ms
    assert attribute_overruns([[10.0505, 10.06, 3]], pauses, 0.005, margin_s=0.0)["overruns_in_machine_pauses"] == 0

    table = overrun_table([{"case": "scaled", "overruns": 11, **a}], 0.005, "at 20×")
    assert "machine pauses > 5 ms" in table and "one daemon period at 20×" in table
    assert "| scaled | 11 | 10 | 1 | 2 | 1 | 50.0 | 0.57 % | 1000 |" in table


def test_the_benches_take_the_daemon_period_from_the_packaged_rate():
    from boomd.benchmarks import demo, vcan
    from boomd.config import packaged_rate_hz

    assert vcan.PERIOD_S == pytest.approx(1 / packaged_rate_hz())
    assert demo.DAEMON_PERIOD_S == pytest.approx(vcan.PERIOD_S / demo.TIME_SCALE)
