"""`learn.sweep`: the grid (Table I + Table III, shared DSAC-T runs), worker processes, the
tables next to the paper's numbers, the confidence-band figure, continuing a sweep."""

import json

import numpy as np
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
    rank = next(line for line in text.splitlines() if line.startswith("Ranking by ε_current: ")).split(": ")[1].split(" (")[0]
    first, second = rank.split(" < ")[:2]
    worst = max(r["current_mm"] for r in results if r["job"]["algo"] == first and r["job"]["representation"] == "dh-preview")
    best = min(r["current_mm"] for r in results if r["job"]["algo"] == second)
    assert f"{first}'s worst seed ({worst:.1f} mm) against {second}'s best ({best:.1f} mm): " + (
        f"every {first} seed is below every {second} seed." if worst < best else "their seeds overlap.") in text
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


def test_sweep_continues_an_interrupted_run_and_refuses_runs_of_another_configuration(tmp_path):
    from boomd.errors import BoomdError
    from learn.config import TrainConfig
    from learn.loop import train
    from learn.rundir import checkpoints

    base = dict(TINY, iterations=12, checkpoint_every=4, log_every=4)
    jobs = sweep.jobs(["table1"], [0, 1], base, algos=("td3",))

    class Stop(Exception):
        pass

    def stop_after_8(trainer, rate):
        if trainer.iteration == 8:  # after the checkpoint at 8
            raise Stop

    stopped = tmp_path / "runs" / sweep.run_name(jobs[0])
    with pytest.raises(Stop):
        train(TrainConfig.from_dict(jobs[0]), stopped, progress=stop_after_8, keep_checkpoints=1)
    assert [it for it, _ in checkpoints(stopped)] == [8]
    seen = []
    results = sweep.run_sweep(jobs, tmp_path, workers=1, log=seen.append)
    assert "continuing from a checkpoint: td3-dh-preview-s0 (iter_0000008.pt)" in seen[0]
    by = {r["name"]: r for r in results}
    assert by["td3-dh-preview-s0"]["resumed_at"] == [8] and by["td3-dh-preview-s1"]["resumed_at"] == []
    assert all(r["iterations"] == 12 for r in results)
    # a sweep keeps only each run's newest checkpoint (it holds the replay buffer)
    assert [it for it, _ in checkpoints(stopped)] == [12]
    # the same grid with another setting into the same directory: refused before anything runs
    other = sweep.jobs(["table1"], [0, 1], dict(base, gamma=0.9), algos=("td3",))
    with pytest.raises(BoomdError) as err:
        sweep.run_sweep(other, tmp_path, workers=1, log=lambda m: None)
    msg = str(err.value)
    assert "2 of 2 runs" in msg and "nothing was run" in msg and "gamma: 0.99 there, 0.9 requested" in msg
    assert str(stopped) in msg
    # keys that cannot change a result (threads, log_every, checkpoint_every) do not stop reuse
    same = sweep.jobs(["table1"], [0, 1], dict(base, log_every=3, checkpoint_every=6, threads=2), algos=("td3",))
    seen.clear()
    assert len(sweep.run_sweep(same, tmp_path, workers=1, log=seen.append)) == 2
    assert seen[0].startswith("2 runs already finished")


@pytest.fixture
def ray_head(tmp_path):
    """A real local Ray cluster (two CPUs) owned by a process of its own; stopping that process
    stops the cluster's processes (and only those)."""
    import subprocess
    import sys
    import tempfile

    pytest.importorskip("ray")
    temp = tempfile.mkdtemp(prefix="boomd-ray-")  # short: Ray's socket paths must fit in 107 bytes
    head = subprocess.Popen(
        [sys.executable, "-c", "import ray, sys; ctx = ray.init(num_cpus=2, include_dashboard=False, object_store_memory=10**8, "
         f"_temp_dir={temp!r}); print(ctx.address_info['address'], flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env={**__import__("os").environ,
                                                                         "RAY_USAGE_STATS_ENABLED": "0"})
    try:
        address = head.stdout.readline().strip()
        assert address, "the Ray head did not start"
        yield address
    finally:
        head.stdin.close()
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            head.terminate()
            head.wait(timeout=30)
        import shutil

        shutil.rmtree(temp, ignore_errors=True)


def test_boomd_sweep_ray_address_runs_the_grid_on_a_real_local_ray_cluster(tmp_path, ray_head, capsys):
    """`boomd sweep --ray-address`: each run a Ray task on the cluster, results collected, tables written."""
    from boomd.cli import main

    out = tmp_path / "sweep"
    argv = ["sweep", "table1", "--algos", "td3", "--seeds", "2", "--iterations", "200", "--env-steps-per-iter", "4",
            "--warmup", "256", "--horizon", "50", "--eval-every", "100", "--eval-episodes", "2",
            "--final-eval-episodes", "3", "--ray-address", ray_head, "--out", str(out)]
    assert main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert sorted(r["name"] for r in results) == ["td3-dh-preview-s0", "td3-dh-preview-s1"]
    for r in results:
        assert r["iterations"] == 200 and [int(c["iteration"]) for c in r["curve"]] == [0, 100, 200]
        assert json.loads((out / "runs" / r["name"] / "run.json").read_text())["eval"]["current_mm"] == r["current_mm"]
    tables = (out / "tables.md").read_text()
    row = next(line for line in tables.splitlines() if line.startswith("| td3 | 2 |"))
    assert f"{sum(r['current_mm'] for r in results) / 2:.2f} ±" in row
    assert (out / "learning_curves.png").stat().st_size > 10_000
    assert f"ray {ray_head}" in capsys.readouterr().err


def test_boomd_sweep_config_sets_the_base_of_every_job(tmp_path, monkeypatch, capsys):
    import yaml

    from boomd.cli import main

    seen = {}
    monkeypatch.setattr(sweep, "run_sweep", lambda jobs, *a, **k: seen.setdefault("jobs", jobs) and [])
    monkeypatch.setattr(sweep, "tables_markdown", lambda *a: "")
    monkeypatch.setattr(sweep, "plot_curves", lambda *a: None)
    cfg = tmp_path / "base.yaml"
    cfg.write_text(yaml.safe_dump({"scaling": "paper", "tau": 0.001, "iterations": 7}))
    (tmp_path / "o").mkdir()
    main(["sweep", "table1", "--seeds", "1", "--iterations", "40", "--config", str(cfg), "--out", str(tmp_path / "o")])
    assert len(seen["jobs"]) == 4
    assert all(j["scaling"] == "paper" and j["tau"] == 0.001 and j["iterations"] == 40 for j in seen["jobs"])  # flags win
    cfg.write_text(yaml.safe_dump({"seed": 3}))
    capsys.readouterr()
    assert main(["sweep", "table1", "--config", str(cfg), "--list"]) != 0
    assert "seed come from the grid" in capsys.readouterr().err


def test_boomd_sweep_collect_writes_the_tables_so_far_and_runs_nothing(tmp_path, capsys):
    """A grid spanning sittings: --collect tables the finished runs (each seed's figures, wall
    time) and names the missing ones, without training them."""
    import yaml

    from boomd.cli import main

    base = {k: v for k, v in TINY.items() if k not in ("iterations", "eval_every", "checkpoint_every")}
    cfg = tmp_path / "base.yaml"
    cfg.write_text(yaml.safe_dump(base))
    flags = ["--seeds", "2", "--iterations", "6", "--eval-every", "3", "--checkpoint-every", "6", "--config", str(cfg),
             "--out", str(tmp_path)]
    jobs = sweep.jobs(["table1"], range(2), dict(TINY, reward="paper", threads=1))
    done = [j for j in jobs if j["algo"] == "dsac-t"]
    sweep.run_sweep(done, tmp_path, workers=1, log=lambda m: None)
    assert main(["sweep", "table1", "--collect", *flags]) == 0
    text = (tmp_path / "tables.md").read_text()
    assert "PARTIAL: 2 of 8 runs finished" in text and "sac-dh-preview-s0" in text
    row = next(line for line in text.splitlines() if line.startswith("| dsac-t |"))
    for r in json.loads((tmp_path / "results.json").read_text()):
        assert f"s{r['job']['seed']}: {r['current_mm']:.1f} / {r['preview_mm']:.1f}" in row
    assert "Wall time: 2 runs" in text
    assert not (tmp_path / "runs" / "sac-dh-preview-s0").exists()  # nothing was trained


def test_boomd_sweep_reuse_takes_committed_results_for_their_own_jobs_only(tmp_path, capsys):
    """A grid whose run directories are gone (another machine): --reuse takes the finished runs of
    a results.json for exactly the jobs they were made with; the rest are run, and a summary made
    with another configuration is refused before anything trains."""
    import yaml

    from boomd.cli import main

    base = {k: v for k, v in TINY.items() if k not in ("iterations", "eval_every", "checkpoint_every")}
    cfg = tmp_path / "base.yaml"
    cfg.write_text(yaml.safe_dump(base))
    flags = ["--seeds", "1", "--iterations", "6", "--eval-every", "3", "--checkpoint-every", "6", "--config", str(cfg)]
    first = tmp_path / "first"
    jobs = sweep.jobs(["table1"], range(1), dict(TINY, reward="paper", threads=1), algos=("dsac-t", "td3"))
    done = sweep.run_sweep(jobs, first, workers=1, log=lambda m: None)
    committed = tmp_path / "committed.json"
    committed.write_text((first / "results.json").read_text())
    # a new grid directory: DSAC-T and TD3 are reused, SAC and DDPG are trained
    second = tmp_path / "second"
    assert main(["sweep", "table1", *flags, "--out", str(second), "--reuse", str(committed)]) == 0
    assert "2 runs already finished" in capsys.readouterr().err
    assert sorted(p.name for p in (second / "runs").iterdir()) == ["ddpg-dh-preview-s0", "sac-dh-preview-s0"]
    rows = {r["name"]: r for r in json.loads((second / "results.json").read_text())}
    assert len(rows) == 4
    for r in done:
        assert rows[r["name"]]["current_mm"] == r["current_mm"] and rows[r["name"]]["curve"] == r["curve"]
    # reused rows count in --collect too; one made with another configuration is refused
    assert main(["sweep", "table1", "--collect", *flags, "--out", str(tmp_path / "empty"), "--reuse", str(committed)]) == 0
    assert "PARTIAL: 2 of 4 runs finished" in (tmp_path / "empty" / "tables.md").read_text()
    halves = []  # --reuse repeated: each file's runs count (a grid spanning sittings and tables)
    for i, row in enumerate(json.loads(committed.read_text())):
        halves += [tmp_path / f"half{i}.json"]
        halves[-1].write_text(json.dumps([row]))
    assert main(["sweep", "table1", "--collect", *flags, "--out", str(tmp_path / "halves"),
                 "--reuse", str(halves[0]), "--reuse", str(halves[1])]) == 0
    assert "PARTIAL: 2 of 4 runs finished" in (tmp_path / "halves" / "tables.md").read_text()
    other = json.loads(committed.read_text())
    other[0]["job"]["gamma"] = 0.5
    committed.write_text(json.dumps(other))
    capsys.readouterr()
    assert main(["sweep", "table1", *flags, "--out", str(tmp_path / "third"), "--reuse", str(committed)]) != 0
    assert "dsac-t-dh-preview-s0 (reused results: gamma differ)" in capsys.readouterr().err
    assert not any((tmp_path / "third" / "runs").iterdir())  # nothing was trained
    (tmp_path / "bad.json").write_text("{}")
    assert main(["sweep", "table1", *flags, "--out", str(tmp_path / "fourth"), "--reuse", str(tmp_path / "bad.json")]) != 0
    assert "bad.json: not a sweep's results.json" in capsys.readouterr().err


def test_a_grid_with_an_averaged_actor_tables_the_online_actor_beside_it(tmp_path):
    jobs = sweep.jobs(["table1"], range(2), {**TINY, "actor_average_iterations": 3}, algos=["dsac-t"])
    results = sweep.run_sweep(jobs, tmp_path, workers=1, log=lambda m: None)
    online = [r["online"]["current_mm"] for r in sorted(results, key=lambda r: r["job"]["seed"])]
    assert [r["online"]["current_mm"] for r in sweep.collect(jobs, tmp_path)[0]] == online  # read back from run.json
    text = sweep.tables_markdown(results, "Budget: tiny")
    line = next(x for x in text.splitlines() if x.startswith("dsac-t: the figures above are the actor averaged over about 3"))
    assert f"s0: {online[0]:.1f} / " in line and f"s1: {online[1]:.1f} / " in line
    plain = sweep.run_sweep(sweep.jobs(["table1"], range(1), TINY, algos=["dsac-t"]), tmp_path / "plain", log=lambda m: None)
    assert "online" not in plain[0] and "averaged" not in sweep.tables_markdown(plain, "Budget: tiny")


def test_the_budget_note_counts_gradient_steps_and_transitions_against_the_papers():
    from boomd.commands.sweep import budget_note
    from learn.config import TrainConfig

    assert budget_note(TrainConfig()).endswith("The paper's budget.")
    assert budget_note(TrainConfig(iterations=3000)).endswith("REDUCED from the paper's 50000 × 20.")
    more = budget_note(TrainConfig(grad_steps_per_iter=2))  # 5e4 iterations of 2: twice the paper's gradient steps
    assert "100,000 gradient steps" in more and more.endswith("MORE than the paper's 50,000 gradient steps and 1,000,000 transitions.")
    equal_grads = budget_note(TrainConfig(grad_steps_per_iter=2, iterations=25_000))
    assert "50,000 gradient steps" in equal_grads and "REDUCED" in equal_grads and "500,000 transitions" in equal_grads


def test_a_grid_comparing_averaging_windows_tables_each_and_chooses_on_the_validation_targets(tmp_path):
    jobs = sweep.jobs(["table1"], range(2), {**TINY, "actor_average_iterations": 3,
                                             "actor_average_candidates": [2, 6, "uniform:2"]}, algos=["dsac-t"])
    results = sweep.run_sweep(jobs, tmp_path, workers=1, log=lambda m: None)
    assert [c["actor_average_iterations"] for c in results[0]["candidates"]] == [0, 2, 3, 6, 2]
    assert sweep.collect(jobs, tmp_path)[0][0]["candidates"] == results[0]["candidates"]  # read back from run.json
    text = sweep.tables_markdown(results, "Budget: tiny")
    rows = [x.split("|") for x in text.splitlines() if x.startswith("| dsac-t dh-preview |")]
    labels = ["0", "2", "3", "6", "uniform:2"]
    assert [r[2].strip() for r in rows] == labels
    score = {label: np.mean([c["validation"]["current_mm"] + c["validation"]["preview_mm"] for r in results
                             for c in r["candidates"] if (f"uniform:{c['actor_average_iterations']}" if c.get("average")
                                                          else str(c["actor_average_iterations"])) == label])
             for label in labels}
    assert [r[2].strip() for r in rows if "chosen" in r[9]] == [min(score, key=score.get)]
    assert "Averaging windows" not in sweep.tables_markdown(
        [{k: v for k, v in r.items() if k != "candidates"} for r in results], "Budget: tiny")


def test_the_ranking_says_whether_the_first_two_are_apart_seed_by_seed():
    def runs(*mm):
        return [{"current_mm": m} for m in mm]

    apart = sweep._separation({"dsac-t": runs(10.9, 13.1), "sac": runs(28.5, 40.0)}, "dsac-t", "sac")
    assert apart == "dsac-t's worst seed (13.1 mm) against sac's best (28.5 mm): every dsac-t seed is below every sac seed."
    assert sweep._separation({"dsac-t": runs(10.9, 30.0), "sac": runs(28.5, 40.0)}, "dsac-t", "sac").endswith("their seeds overlap.")


def test_boomd_sweep_first_seed_gives_fresh_seeds(capsys):
    """A confirmation grid on seeds the recipe was not chosen on: --first-seed 5 --seeds 5 is s5…s9."""
    from boomd.cli import main

    assert main(["sweep", "table1", "--algos", "dsac-t", "--seeds", "5", "--first-seed", "5", "--list"]) == 0
    assert capsys.readouterr().out.split() == [f"dsac-t-dh-preview-s{s}" for s in range(5, 10)]
    assert main(["sweep", "table1", "--first-seed", "-1", "--list"]) != 0
    assert "need a first seed ≥ 0" in capsys.readouterr().err
