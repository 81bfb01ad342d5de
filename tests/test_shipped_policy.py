"""The shipped policy (policies/, numpy only): loads as `policy:default` and meets the issue's
accuracy targets from home on the committed held-out plan (seed never used in training)."""

from pathlib import Path

import numpy as np
import pytest

from boomd.controllers import make_controller
from boomd.evaluate import evaluate
from boomd.kinematics import forward
from boomd.plans import Plan, load_plan
from boomd.policy import DEFAULT_POLICY_NAME
from boomd.task import CONTROL_HZ, HORIZON, face_plane_x_mm, hole_errors, steps_to_align

ROOT = Path(__file__).resolve().parent.parent
HELD_OUT = ROOT / "policies" / "heldout-seed31415-n100.yaml"


@pytest.fixture(scope="module")
def shipped(model):
    return make_controller("policy:default", model)


def test_default_alias_is_the_shipped_file(shipped, model):
    assert Path(shipped.policy.path).resolve() == (ROOT / "policies" / DEFAULT_POLICY_NAME).resolve()
    meta = shipped.policy.metadata
    assert meta["boom_fingerprint"] == model.fingerprint
    assert meta["algo"] == "bptt" and meta["seed"] == 440  # v8: v7 fine-tuned with resolved-rate's rates near the hole
    assert meta["config"]["expert"] == "resolved-rate" and meta["config"]["expert_radius_mm"] == 300.0
    assert "--init-from" in meta["command"] and meta["control_hz"] == CONTROL_HZ
    assert shipped.layout.representation == "dh-preview" and shipped.layout.scaling == "precision"


def rollout_from_home(model, policy, plan, steps=HORIZON):
    """All holes at once: the evaluator's transition (clip rates to ±a_max, q ← clip(q + a/f)), batched."""
    collar = np.array([h.collar_mm for h in plan.holes])
    toe = np.array([h.toe_mm for h in plan.holes])
    q = np.zeros((len(plan), model.n_joints))
    current, preview = np.empty((steps, len(plan))), np.empty((steps, len(plan)))
    rates = np.zeros_like(q)
    face_x = face_plane_x_mm(collar[:, 0], forward(model, q).tip_mm[:, 0]) if policy.layout.face_gap else None
    for t in range(steps):
        obs = policy.layout.build(model, q, collar, toe, previous=rates, face_x_mm=face_x)
        rates = np.clip(policy.rates(obs), -model.a_max, model.a_max)
        q = model.clip(q + rates / CONTROL_HZ)
        err = hole_errors(forward(model, q), collar, toe)
        current[t], preview[t] = err.current_norm_mm, err.preview_norm_mm
    aligned = [steps_to_align(current[:, i], preview[:, i]) for i in range(len(plan))]
    return current[-1], preview[-1], aligned


def test_held_out_plan_from_home_meets_the_targets(shipped, model):
    plan = load_plan(HELD_OUT, model)
    assert len(plan) >= 100
    current, preview, aligned = rollout_from_home(model, shipped.policy, plan)
    summary = {"eps_current_mm": current.mean(), "eps_preview_mm": preview.mean(),
               "aligned_fraction": np.mean([a is not None for a in aligned])}
    assert summary["eps_current_mm"] <= 0.05, summary  # issue 10: kinematic precision is not traded away
    assert summary["eps_preview_mm"] <= 0.05, summary
    assert summary["aligned_fraction"] == 1.0, summary
    # The rollout is the evaluator's episode: check it hole by hole on a few holes, each rolled out
    # alone (the shipped policy keeps moving near the target, so the batched matmul's different
    # summation order grows into mm-sized differences of the final error; one hole at a time is exact).
    few = Plan("few", plan.holes[:: len(plan) // 8])
    result = evaluate(model, few, shipped, start="home", progress=False, bound=False)
    index = {h.id: i for i, h in enumerate(plan.holes)}
    for hole in result["holes"]:
        one_current, one_preview, one_aligned = rollout_from_home(model, shipped.policy, Plan("one", [plan.holes[index[hole["id"]]]]))
        assert hole["current_mm"] == pytest.approx(one_current[0], abs=0.1)
        assert hole["preview_mm"] == pytest.approx(one_preview[0], abs=0.1)
        assert hole["steps_to_align"] == pytest.approx(one_aligned[0], abs=2)
