"""What the finish stage costs on the cycles it runs (boomd/controllers/finish.py): the prediction
of where the boom will settle, the share solve, and the whole-pulse search (3⁸ combinations), each
timed alone, best of `--repeat`. No target: the cycle benchmark (`boomd bench cycle`) judges the
whole cycle; this says what a finishing cycle adds to it, and which part.

The whole-pulse case is the posture a scaled real-time HIL run stalled at before the search existed
(STALLED_Q, a vertical millimetre straight ahead of home: no joint's own share is worth a pulse);
the share case a sub-millimetre offset there that the short-lever joints carry.
"""

from __future__ import annotations

import json
import os

import numpy as np

from boomd.benchmarks.policy import _best_ms_per_call
from boomd.config import load_config
from boomd.controllers import make_controller
from boomd.controllers.finish import Finisher, wrap
from boomd.ik import error_and_jacobian
from boomd.kinematics import forward
from boomd.model import default_model
from boomd.plans import Hole

# Where resolved-rate's approach left the boom on a hole straight ahead of home (logged in a scaled
# real-time HIL run that then timed out): the collar ~0.95 mm and the toe ~1.1 mm too low.
STALLED_Q = np.array([0.0, 0.000192, 145.95, 0.00003, 0.0, -0.000144, -0.000035, 154.05])
STRAIGHT_AHEAD = Hole("N1", np.array([6800.0, 0.0, 300.0]), np.array([9800.0, 0.0, 300.0]))


def finisher(config=None, model=None) -> Finisher:
    """The packaged daemon config's finish stage around resolved-rate."""
    model = model or default_model()
    f = wrap(make_controller("resolved-rate", model), config or load_config(), model)
    assert isinstance(f, Finisher), "the packaged config has finish.enabled"
    return f


def run(args) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    model = default_model()
    f = finisher(model=model)
    repeat = max(1, getattr(args, "repeat", 5))
    q = STALLED_Q
    err, jac = (a[0] for a in error_and_jacobian(model, q[None], STRAIGHT_AHEAD.collar_mm, STRAIGHT_AHEAD.toe_mm,
                                                    STRAIGHT_AHEAD.length_mm))
    pose = forward(model, q)
    offset = Hole("N2", pose.tip_mm + [0.0, 0.3, 0.2], pose.tip_mm + [0.0, 0.3, 0.2] + 3000.0 * pose.direction)
    err_fine, jac_fine = (a[0] for a in error_and_jacobian(model, q[None], offset.collar_mm, offset.toe_mm, offset.length_mm))
    moving = np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 5.0])  # the last cycle's rates (mm/s on the prismatics)
    share = f.fine_rates(err_fine, jac_fine, q)
    search = f.fine_rates(err, jac, q)
    rows = [
        ("prediction: ramp-down and valves still to come (pending)", _best_ms_per_call(lambda: f.pending(moving), 200, repeat),
         ""),
        ("Jacobian at the settled posture (error_and_jacobian)",
         _best_ms_per_call(lambda: error_and_jacobian(model, q[None], offset.collar_mm, offset.toe_mm, offset.length_mm),
                           200, repeat), ""),
        ("share solve: a 0.36 mm offset (fine_rates)", _best_ms_per_call(lambda: f.fine_rates(err_fine, jac_fine, q), 200, repeat),
         f"{np.count_nonzero(share)} joints sent"),
        ("whole-pulse search: the stalled posture (fine_rates → pulse_combination)",
         _best_ms_per_call(lambda: f.fine_rates(err, jac, q), 20, repeat), f"{np.count_nonzero(search)} joints sent"),
        ("the search alone (pulse_combination, 3⁸ combinations)",
         _best_ms_per_call(lambda: f.pulse_combination(err, jac, q), 20, repeat), ""),
    ]
    print(f"finish stage (packaged config, around resolved-rate), best of {repeat}; ms per call, one thread")
    print("| part | ms per call | what it sent |")
    print("|---|---:|---|")
    for name, ms, note in rows:
        print(f"| {name} | {ms:.4f} | {note} |")
    if getattr(args, "json", None):
        with open(args.json, "w") as fh:
            json.dump({"rows": [{"part": n, "ms": ms, "sent": note} for n, ms, note in rows]}, fh, indent=2)
    return 0
