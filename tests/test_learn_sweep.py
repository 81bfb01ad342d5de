"""`learn.sweep`: the grid (Table I + Table III, shared DSAC-T runs), worker processes, the
tables next to the paper's numbers, the confidence-band figure, continuing a sweep."""

import json

import pytest

pytest.importorskip("torch")

from learn import sweep  # noqa: E402

TINY = {"iterations": 6, "hidden": [16, 16], "batch_size": 16, "warmup": 32, "env_steps_per_iter": 4, "horizon": 10,
        "eval_every": 3, "eval_horizon": 5, "eval_episodes": 2, "final_eval_episodes": 3, "checkpoint_every": 6}


def test_grid_shares_dsac_t_dh_preview_between_the_tables():
    jobs = sweep.jobs(["table1", "table3"], range(5), {"iterations": 10})
    names = [sweep.run_name(j) for j in jobs]
    assert len(names) == len(set(names)) == 5 * (4 + 3)  # 40 table cells, 35 distinct runs
    assert "dsac-t-dh-preview-s4" in names and "ddpg-dh-preview-s0" in names and "dsac-t-cart-nonpreview-s2" in names
    assert not any(n.startswith("sac-cart") for n in names)


def test_sweep_runs_in_worker_processes_and_writes_tables_and_figure(tmp_path):
    jobs = sweep.jobs(["table1", "table3"], range(2), TINY)
    results = sweep.run_sweep(jobs, tmp_path, workers=2, log=lambda m: None)
    assert len(results) == 14 and (tmp_path / "results.json").exists()
    for r in results:
        assert r["iterations"] == 6 and [int(c["iteration"]) for c in r["curve"]] == [0, 3, 6]
        assert (tmp_path / "runs" / r["name"] / "run.json").exists()
    text = sweep.tables_markdown(results, "Budget: tiny")
    assert "Table I" in text and "Table III" in text and "4.29 ± 1.88" in text and "−22.0" not in text
    assert "-22.0 %" in text and "Ranking by final return" in text
    row = next(line for line in text.splitlines() if line.startswith("| td3 |"))
    td3 = [r["current_mm"] for r in results if r["job"]["algo"] == "td3"]
    assert f"{sum(td3) / 2:.2f} ±" in row  # the table is computed from the runs
    sweep.plot_curves(results, tmp_path / "curves.png", "tiny")
    assert (tmp_path / "curves.png").stat().st_size > 10_000
    # a second call finds every run finished and trains nothing
    seen = []
    again = sweep.run_sweep(jobs, tmp_path, workers=1, log=seen.append)
    assert len(again) == 14 and seen[0].startswith("14 runs already finished")
    assert json.loads((tmp_path / "results.json").read_text())[0]["name"]


def test_ray_address_submits_each_run_as_a_ray_task(tmp_path, monkeypatch):
    """The Ray path uses ray's own API (init, remote with one CPU, wait, get); a stand-in
    module records the calls, since a Ray cluster is not available here."""
    import sys
    import types

    calls = {"init": [], "num_cpus": [], "tasks": 0}

    class Ref:
        def __init__(self, value):
            self.value = value

    def remote(num_cpus):
        calls["num_cpus"].append(num_cpus)

        def wrap(fn):
            class Task:
                @staticmethod
                def remote(*args):
                    calls["tasks"] += 1
                    return Ref(fn(*args))
            return Task
        return wrap

    fake = types.SimpleNamespace(init=lambda address: calls["init"].append(address), remote=remote,
                                 wait=lambda refs, num_returns: (refs[:num_returns], refs[num_returns:]),
                                 get=lambda ref: ref.value)
    monkeypatch.setitem(sys.modules, "ray", fake)
    jobs = sweep.jobs(["table1"], [0, 1], TINY, algos=("td3",))
    results = sweep.run_sweep(jobs, tmp_path, ray_address="ray://head:10001", log=lambda m: None)
    assert calls == {"init": ["ray://head:10001"], "num_cpus": [1], "tasks": 2}
    assert sorted(r["name"] for r in results) == ["td3-dh-preview-s0", "td3-dh-preview-s1"]
