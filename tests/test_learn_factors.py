"""The factor study's skip rule and table: a run counts only with the job's whole configuration."""

import json

import pytest

pytest.importorskip("torch")

from learn import factors  # noqa: E402


def _write_run(runs, job, config, current=100.0):
    d = runs / job["name"]
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps({
        "config": config, "seed": job["seed"], "iterations": config["iterations"], "env_steps": 1,
        "wall_time_s": 10.0, "eval": {"current_mm": current, "preview_mm": 2 * current, "within_10mm": 0.0}}))


def test_finished_needs_the_whole_configuration(tmp_path, monkeypatch):
    monkeypatch.setattr(factors, "RUNS", tmp_path)
    job = next(j for j in factors.jobs() if j["factor"] == "tau")
    assert factors.finished(job) is None
    _write_run(tmp_path, job, {**job["config"], "tau": 0.005})  # the same name, another configuration
    assert factors.finished(job) is None
    (tmp_path / job["name"] / "run.json").unlink()
    (tmp_path / job["name"]).rmdir()
    old = {k: v for k, v in job["config"].items() if k not in ("reward_scale", "dsac_bias")}  # made before those keys
    _write_run(tmp_path, job, old)
    assert factors.finished(job)["config"] == old
    _write_run(tmp_path / "x", job, {**job["config"], "no_such_key": 1})
    monkeypatch.setattr(factors, "RUNS", tmp_path / "x")
    assert factors.finished(job) is None  # a key this code does not know: not this run


def test_finished_ignores_the_keys_rundir_calls_result_neutral(tmp_path, monkeypatch):
    from learn.rundir import RESULT_NEUTRAL_KEYS

    monkeypatch.setattr(factors, "RUNS", tmp_path)
    job = next(j for j in factors.jobs() if j["factor"] == "baseline")
    assert "log_every" in RESULT_NEUTRAL_KEYS
    _write_run(tmp_path, job, {**job["config"], "log_every": job["config"]["log_every"] + 7})
    assert factors.finished(job)  # how often it logged cannot change what it computed


def test_jobs_are_distinct_and_the_table_compares_with_the_baseline(tmp_path, monkeypatch):
    monkeypatch.setattr(factors, "RUNS", tmp_path)
    js = factors.jobs()
    assert len({j["name"] for j in js}) == len(js) == len(factors.FACTORS) * len(factors.SEEDS)
    assert len({json.dumps(j["config"], sort_keys=True) for j in js}) == len(js)
    for j in js:
        if j["factor"] == "baseline":
            _write_run(tmp_path, j, j["config"], 100.0)
        elif j["factor"] == "tau" and j["level"] == "0.02":
            _write_run(tmp_path, j, j["config"], 50.0)
    text = factors.write_results(tmp_path / "results")
    row = next(line for line in text.splitlines() if line.startswith("| tau | 0.02 |"))
    assert "-50 % / -50 %" in row  # against the baseline on the same seeds and "50.0 ± 0.0" in row
    assert "Missing (not run yet):" in text and "scaling-paper-s0" in text
    readme = (tmp_path / "results" / "README.md").read_text()
    (tmp_path / "results" / "README.md").write_text(readme.replace("# The DSAC-T factor study", "# Kept prose"))
    factors.write_results(tmp_path / "results")
    again = (tmp_path / "results" / "README.md").read_text()
    assert again.startswith("# Kept prose") and again.count(factors.BEGIN) == 1
    assert len(json.loads((tmp_path / "results" / "runs.json").read_text())["runs"]) == len(js)


def test_run_starts_nothing_while_the_stop_file_exists(tmp_path, monkeypatch):
    monkeypatch.setattr(factors, "RUNS", tmp_path)
    monkeypatch.setattr(factors, "_protocol_stale", lambda: False)
    monkeypatch.setattr(factors.subprocess, "call", lambda *a, **k: pytest.fail("a job was started"))
    (tmp_path / factors.STOP_FILE).touch()
    assert factors.run_all(tmp_path / "log") == 0
    assert "stopping with" in (tmp_path / "log").read_text()
