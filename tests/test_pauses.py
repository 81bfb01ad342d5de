"""The pause witness of `boomd bench demo`: a process that was not run for a while says so."""

import os
import signal
import time

from boomd.benchmarks.pauses import PauseWitness


def test_witness_reports_the_time_it_was_stopped():
    with PauseWitness(threshold_s=0.01) as witness:
        stopped = time.monotonic()
        os.kill(witness._proc.pid, signal.SIGSTOP)
        time.sleep(0.15)
        os.kill(witness._proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        time.sleep(0.05)
    pauses = witness.result
    long = pauses.longer_than(0.1)
    assert long, pauses.spans
    assert pauses.overlapping(stopped + 0.05, resumed - 0.05)
    assert not pauses.overlapping(resumed + 1.0, resumed + 2.0)
    assert 0.1 / pauses.watched_s <= pauses.paused_fraction <= 1.0
