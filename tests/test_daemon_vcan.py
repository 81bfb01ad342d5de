"""The daemon over real SocketCAN (vcan0): a separate process with kernel receive filters and
socketcan's wall-clock timestamps (which the daemon maps to its own clock for feedback age)."""

import pytest

from daemon_harness import sigterm_run

pytestmark = pytest.mark.vcan


def test_daemon_over_socketcan_seeks_and_stops_safely_on_sigterm(tmp_path, model, vcan_channel):
    sigterm_run(tmp_path, model, {"interface": "socketcan", "channel": vcan_channel}, scale=1.0)
