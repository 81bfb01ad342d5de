import json
import subprocess
import sys

import numpy as np
import pytest

from boomd.controllers import make_controller
from boomd.errors import BoomdError
from boomd.evaluate import evaluate
from boomd.plans import Plan, load_plan

SUMMARY_KEYS = {"holes", "eps_current_mm", "eps_current_mm_std", "eps_preview_mm", "eps_preview_mm_std",
                "steps_to_align_mean", "aligned_fraction", "moving_steps_integrated_mean",
                "moving_steps_hierarchical_mean", "decision_ms_per_step"}
HOLE_KEYS = {"id", "current_mm", "preview_mm", "steps_to_align", "aligned", "moving_steps_integrated",
             "moving_steps_hierarchical"}


def test_eval_cli_writes_the_json_for_the_default_plan(tmp_path):
    out = tmp_path / "eval.json"
    proc = subprocess.run([sys.executable, "-m", "boomd", "eval", "--controller", "resolved-rate", "--json", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert SUMMARY_KEYS <= set(result["summary"])
    plan = load_plan()
    assert result["summary"]["holes"] == len(plan) == len(result["holes"])
    for hole, planned in zip(result["holes"], plan.holes):
        assert HOLE_KEYS <= set(hole)
        assert hole["id"] == planned.id
        assert hole["aligned"] == (hole["steps_to_align"] is not None)
    # The summary is computed from the holes.
    assert result["summary"]["eps_current_mm"] == pytest.approx(np.mean([h["current_mm"] for h in result["holes"]]))
    assert "eps_current" in proc.stdout and plan.holes[0].id in proc.stdout


def test_never_aligned_hole_has_null_steps(model):
    plan = load_plan()
    short = Plan("short", plan.holes[:2])
    result = evaluate(model, short, make_controller("resolved-rate", model), max_steps=5, progress=False)
    assert all(h["steps_to_align"] is None and not h["aligned"] for h in result["holes"])
    assert result["summary"]["steps_to_align_mean"] is None and result["summary"]["aligned_fraction"] == 0.0


def test_sequential_start_chains_postures(model):
    plan = Plan("two", load_plan().holes[:2])
    result = evaluate(model, plan, make_controller("resolved-rate", model), start="sequential", progress=False)
    assert result["holes"][1]["start_q"] == result["holes"][0]["final_q"]


def test_resolved_rate_aligns_default_plan(model):
    result = evaluate(model, load_plan(), make_controller("resolved-rate", model), progress=False)
    assert result["summary"]["aligned_fraction"] == 1.0
    assert result["summary"]["eps_current_mm"] < 0.5 and result["summary"]["eps_preview_mm"] < 0.5


def test_unknown_controller_names_the_choices(model):
    with pytest.raises(BoomdError, match="unknown controller 'magic'.*resolved-rate"):
        make_controller("magic", model)
