"""`boomd bench soak` (boomd/benchmarks/soak.py) on a short run: the log rotates, every cycle
record is read back across the files, and the gap check finds the cycles of a lost file."""

import pytest

pytest.importorskip("mujoco")

from boomd.benchmarks import soak  # noqa: E402


@pytest.fixture(scope="module")
def short_soak(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("soak")
    return soak.run_soak(20.0, log_dir, sample_s=5.0, rotate_mb=0.5), log_dir


def test_short_soak_rotates_without_gaps(short_soak):
    r, _ = short_soak
    g = r["gaps"]
    assert r["rotations"] >= 2, r
    assert g["records"] == r["cycles"] == g["last_cycle"] and g["first_cycle"] == 1
    assert g["missing_cycles"] == 0 and g["steps_over_1_5_periods"] == 0
    assert len(r["samples"]) >= 4 and all(s["rss_mb"] > 0 for s in r["samples"])


def test_gap_check_sees_a_lost_file(short_soak):
    _, log_dir = short_soak
    files = sorted(log_dir.glob("*.mcap"))
    assert len(files) >= 3
    g = soak.log_gaps([str(f) for f in files[:1] + files[2:]], 0.1)  # the second file lost
    assert g["missing_cycles"] > 0 and g["steps_over_1_5_periods"] == 1
