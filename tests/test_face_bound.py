"""learn/face_bound.py: the fastest face-respecting move found, against the time-optimal bound."""

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from boomd import ik  # noqa: E402
from boomd.bound import time_optimal  # noqa: E402
from boomd.plans import load_plan  # noqa: E402
from learn.face_bound import FACE_TOL_MM, face_respecting_factor, search  # noqa: E402

PLAN = Path(__file__).resolve().parent.parent / "results" / "hil" / "heldout-seed606-n30.yaml"


@pytest.fixture(scope="module")
def lateral_move(model):
    """From the held-out plan's T021 to T022: a 4 m move across the face, whose straight joint-space
    move swings the bit hundreds of millimetres past the face plane."""
    torch.set_num_threads(1)
    holes = {h.id: h for h in load_plan(PLAN).holes}
    start, hole = holes["T021"], holes["T022"]
    q, *_ = ik.solve_batch(model, start.collar_mm, start.toe_mm, model.home[None])
    bound = time_optimal(model, hole.collar_mm, hole.toe_mm, q[0], tol_mm=10.0)
    return q[0][None], hole.collar_mm[None], hole.toe_mm[None], bound


def test_the_search_keeps_the_bit_behind_the_face_where_the_free_move_crosses_it(model, lateral_move):
    q0, collar, toe, bound = lateral_move
    steps = np.array([2 * bound.steps])
    _, free_c, free_p, free_over = search(model, q0, collar, toe, steps, bound.q[None], iterations=400, face_weight=0.0)
    ok, end_c, end_p, over = search(model, q0, collar, toe, steps, bound.q[None], iterations=400)
    assert free_c[0] <= 10.0 and free_p[0] <= 10.0 and free_over[0] > 100.0  # reaching alone: into the rock
    assert ok[0] and over[0] <= FACE_TOL_MM and end_c[0] <= 10.0 and end_p[0] <= 10.0


def test_fewer_steps_than_the_bound_never_reach_and_the_ladder_reports_the_first_rung_found(model, lateral_move):
    q0, collar, toe, bound = lateral_move
    below = np.array([int(0.7 * bound.steps)])
    _, end_c, end_p, _ = search(model, q0, collar, toe, below, bound.q[None], iterations=300, face_weight=0.0)
    assert max(end_c[0], end_p[0]) > 10.0  # the bound is a lower bound: the search cannot beat it
    found = face_respecting_factor(model, q0, collar, toe, [bound.steps], bound.q[None], ladder=(0.7, 2.0), iterations=400)
    assert found[0] == 2.0
