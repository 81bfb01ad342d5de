"""results/hil/README.md is generated: its figures come from the JSON files, and the verdict
names the targets a run misses."""

import json

from sim_bridge import hil_report


def _summary(current, preview, aligned):
    return {"holes": 2, "eps_current_mm": current, "eps_current_mm_std": 0.5, "eps_preview_mm": preview,
            "eps_preview_mm_std": 0.25, "eps_current_mm_max": current + 1, "eps_preview_mm_max": preview + 1,
            "steps_to_align_mean": 123.4, "aligned_fraction": aligned, "moving_steps_integrated_mean": 130.0,
            "moving_steps_hierarchical_mean": 900.0, "decision_ms_per_step": 1.0, "steps_ratio_to_bound_mean": 1.5}


def _result(summary, holes):
    return {"plan": "p", "controller": {"name": "resolved-rate"}, "start": "sequential", "tol_mm": 10.0,
            "summary": summary, "holes": holes}


def test_verdict_names_each_missed_target():
    aligned = [{"id": "T001", "aligned": True, "daemon_aligned": True}]
    assert hil_report.verdict(_result(_summary(0.2, 0.3, 1.0), aligned)).startswith("meets all six")
    text = hil_report.verdict(_result(_summary(0.7, 0.3, 1.0), aligned + [{"id": "T002", "daemon_aligned": False}]))
    missed = text.split(" — meets ")[0]
    assert "ε_current 0.7" in missed and "ALIGNED at precision 50.0 %" in missed and "worst 1.7" in missed
    assert "ε_preview" not in missed and "steps / bound" not in missed


def test_the_policy_is_compared_with_resolved_rate_on_each_must_show():
    policy = hil_report.Run("p", hil_report.CANDIDATE, "p")
    rr = hil_report.Run("r", "resolved-rate", "r")
    holes = [{"id": "T001", "aligned": True, "daemon_aligned": True}]
    fast, slow = _summary(0.2, 0.3, 1.0), _summary(0.1, 0.2, 1.0)
    slow["steps_to_align_mean"] = 200.0
    lines = "\n".join(hil_report.comparison([(policy, _result(fast, holes)), (rr, _result(slow, holes))]))
    assert "| as fast (steps to align) | yes |" in lines and "| as accurate (ε_current) | **no** |" in lines
    assert "| moves no more (moving steps ≤ 1.1×) | yes | 1.00× |" in lines


def test_the_paired_difference_matches_holes_by_id_and_brackets_its_mean():
    first = {"holes": [{"id": "T001", "current_mm": 0.3}, {"id": "T002", "current_mm": 0.5},
                       {"id": "T003", "current_mm": None}]}
    second = {"holes": [{"id": "T002", "current_mm": 0.2}, {"id": "T001", "current_mm": 0.2},
                        {"id": "T003", "current_mm": 0.1}]}
    mean, low, high, n = hil_report.paired_difference(first, second, "current_mm")
    assert n == 2 and abs(mean - 0.2) < 1e-12  # (0.1 + 0.3) / 2; T003 has no figure for the first
    assert abs(low - 0.1) < 1e-12 and abs(high - 0.3) < 1e-12  # two holes: resamples are 0.1, 0.2 or 0.3
    same = hil_report.paired_difference(second, second, "current_mm")
    assert same[:3] == (0.0, 0.0, 0.0)
    assert hil_report.paired_difference(first, {"holes": []}, "current_mm") is None


def test_the_comparison_gives_each_must_show_its_per_hole_interval():
    policy = hil_report.Run("p", hil_report.CANDIDATE, "p")
    rr = hil_report.Run("r", "resolved-rate", "r")
    holes_p = [{"id": f"T{i:03d}", "aligned": True, "daemon_aligned": True, "current_mm": 0.3, "preview_mm": 0.4,
                "steps_to_align": 100 + i, "moving_steps_integrated": 110} for i in range(10)]
    holes_r = [dict(h, current_mm=0.2, steps_to_align=100 + i) for i, h in enumerate(holes_p)]
    lines = hil_report.comparison([(policy, _result(_summary(0.3, 0.4, 1.0), holes_p)),
                                   (rr, _result(_summary(0.2, 0.4, 1.0), holes_r))])
    row = next(line for line in lines if line.startswith("| as accurate (ε_current)"))
    assert row.endswith("| +0.1 [+0.1, +0.1] (10 holes) |")
    assert next(line for line in lines if line.startswith("| as fast")).endswith("| +0 [+0, +0] (10 holes) |")


def test_page_is_built_from_the_json_files(tmp_path):
    run = hil_report.RUNS[0]
    holes = [{"id": "T001", "aligned": True, "daemon_aligned": True},
             {"id": "T002", "aligned": False, "daemon_aligned": False}]
    (tmp_path / f"{run.stem}.json").write_text(json.dumps(_result(_summary(3.217, 6.5, 0.5), holes)))
    page = hil_report.build(tmp_path)
    assert "3.22 ± 0.5" in page and "6.5 ± 0.25" in page and "50.0 %" in page
    assert "misses ε_current 3.22 mm" in page and "T002" in page
    assert run.command() in page  # the commands are the run list's


def test_a_row_made_with_another_policy_file_under_the_same_name_is_marked_stale(tmp_path):
    """Shipping a new policy:default leaves the old rows' JSON behind until they are rerun: the page says which."""
    first, second = hil_report.RUNS[0], hil_report.RUNS[1]
    assert first.controller == second.controller
    holes = [{"id": "T001", "aligned": True, "daemon_aligned": True}]

    def write(run, weights):
        r = _result(_summary(0.2, 0.3, 1.0), holes)
        r["controller"] = {"name": "policy:x", "path": "p.npz", "sha256": weights * 8, "weights_sha256": weights * 8}
        (tmp_path / f"{run.stem}.json").write_text(json.dumps(r))

    write(first, "a")
    write(second, "a")
    assert "Stale rows" not in hil_report.build(tmp_path)
    write(second, "b")
    page = hil_report.build(tmp_path)
    assert "Stale rows" in page and f"`{second.stem}`" in page.split("Stale rows")[1].split("\n")[0]
    # The kinematic face rows (boomd eval) are checked against the HIL rows of the same spec as well.
    kin = next(k for k in hil_report.KINEMATIC_RUNS if k.controller == first.controller)
    write(kin, "a")
    row = next(line for line in hil_report.build(tmp_path).splitlines() if f"`{kin.stem}.*`" in line)
    assert "stale" not in row
    write(kin, "c")
    row = next(line for line in hil_report.build(tmp_path).splitlines() if f"`{kin.stem}.*`" in line)
    assert "stale: rerun" in row


def test_with_ratio_gives_each_hole_the_ratio_the_summary_averages():
    """sim_bridge.hil_report.with_ratio: per-hole steps / bound on the holes boomd.evaluate's summary uses."""
    import json
    from pathlib import Path

    import numpy as np
    import pytest

    from sim_bridge.hil_report import with_ratio

    result = json.loads((Path(__file__).resolve().parent.parent / "results/hil/policy-default-hil.json").read_text())
    ratios = [h["ratio"] for h in with_ratio(result)["holes"] if h["ratio"] is not None]
    assert len(ratios) == sum(h["aligned"] and bool(h["time_optimal_steps"]) for h in result["holes"])
    assert np.mean(ratios) == pytest.approx(result["summary"]["steps_ratio_to_bound_mean"], rel=1e-12)
    unaligned = dict(result["holes"][0], steps_to_align=None)
    assert with_ratio({"holes": [unaligned]})["holes"][0]["ratio"] is None
