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


def test_limited_backend_puts_the_limit_layer_between_the_controller_and_the_kinematic_boom(model):
    """`--backend limited`: a controller pushing the telescope down at full rate is slewed from rest and
    braked short of its end by the packaged config's position margin, where the plain kinematic
    transition runs it onto the clamp; the metrics count the rates the limit layer let through."""
    from boomd.config import load_config
    from boomd.evaluate import LimitedKinematicBoom, make_backend
    from boomd.limits import LimitParams

    limited, plain = make_backend("limited", model), make_backend("kinematic", model)
    assert isinstance(limited, LimitedKinematicBoom)
    config = load_config()
    p = LimitParams.from_config(config, model)
    start = np.array(model.home, float)
    start[2] = 100.0  # the telescope 100 mm out
    limited.reset(start)
    plain.reset(start)
    push = np.zeros(model.n_joints)
    push[2] = -model.a_max[2]
    limited.step(push)
    assert limited.applied[2] == pytest.approx(-p.slew_step[2])  # from rest: one slew step, not a_max
    for _ in range(200):
        q_lim, q_plain = limited.step(push), plain.step(push)
    assert q_plain[2] == model.q_min[2]  # the plain transition: on the clamp
    margin = config.limits["position_margin_mm"]
    assert q_lim[2] >= model.q_min[2] + 0.5 * margin and limited.applied[2] == 0.0  # braked short of it
    # and in the evaluator's metrics the moving steps are the limited ones
    from boomd.controllers.base import Controller
    from boomd.evaluate import run_hole
    from boomd.plans import Hole

    class Push(Controller):
        name = "push"

        def command(self, q, hole, pose=None, previous=None):
            return push

    hole = Hole("H", np.array([6800.0, 0.0, 0.0]), np.array([9800.0, 0.0, 0.0]))
    _, _, trace = run_hole(model, Push(model), make_backend("limited", model), hole, start, max_steps=60)
    assert trace["rates"][0, 2] == pytest.approx(-p.slew_step[2]) and trace["rates"][-1, 2] == 0.0


def test_set_changes_the_limited_backends_limit_layer_and_is_refused_where_it_would_do_nothing(model):
    """`boomd eval --set`: the limited backend's limit layer with the change (recorded in the result);
    on another backend, or for a section the limit layer is not built from, a clear refusal."""
    from boomd.evaluate import make_backend

    assert make_backend("limited", model, ["limits.slew=direction"]).limits.slew == "direction"
    assert make_backend("limited", model).limits.slew == "per_joint"
    with pytest.raises(BoomdError, match="only the limited and guarded backends"):
        make_backend("kinematic", model, ["limits.slew=direction"])
    with pytest.raises(BoomdError, match="output.keep_out=false.*no effect"):
        make_backend("limited", model, ["output.keep_out=false"])
    plan = Plan("one", load_plan().holes[:1])
    result = evaluate(model, plan, make_controller("resolved-rate", model), backend="limited", max_steps=20,
                      progress=False, bound=False, settings=["limits.slew=direction"])
    assert result["settings"] == ["limits.slew=direction"]


def test_the_guarded_backend_keeps_the_bit_behind_the_face_where_the_limit_layer_alone_does_not(model):
    """`--backend guarded`: the limit layer and the daemon's face keep-out on the kinematic model.
    Resolved-rate, sequential from held-out T008 to T009 (the seek starts on T008's collar, 68 mm out
    from T009's): behind the limit layer alone it cuts through the face plane on the way; guarded, the
    bit stays behind it and the hole is still reached."""
    from pathlib import Path

    from boomd.evaluate import make_backend

    held_out = load_plan(str(Path(__file__).resolve().parent.parent / "results/hil/heldout-seed606-n30.yaml"))
    plan = Plan("t8t9", [h for h in held_out.holes if h.id in ("T008", "T009")])
    rr = make_controller("resolved-rate", model)
    got = {b: evaluate(model, plan, rr, start="sequential", backend=b, max_steps=400, progress=False, bound=False)
           for b in ("limited", "guarded")}
    limited, guarded = (got[b]["holes"][1] for b in ("limited", "guarded"))
    assert limited["face_overshoot_mm"] > 10.0
    assert guarded["face_overshoot_mm"] <= 0.5 and guarded["steps_to_align"] is not None
    assert make_backend("guarded", model, ["output.keep_out=false"]).output["keep_out"] is False
    with pytest.raises(BoomdError, match="finish.enabled=false.*no effect"):
        make_backend("guarded", model, ["finish.enabled=false"])
    with pytest.raises(BoomdError, match="deadband_compensation=false.*no effect"):
        make_backend("guarded", model, ["output.deadband_compensation=false"])  # no valves, no compensation
