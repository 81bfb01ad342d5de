"""The model card quotes the paper's DSAC figures from learn.sweep's copy of Table I."""

import json

from boomd.policy import resolve_policy_path
from learn.model_card import render


def test_the_card_quotes_the_papers_dsac_errors_as_table1_prints_them():
    text = render(resolve_policy_path("default"), evals=[], commands=[], notes=[])
    assert "ε_current / ε_preview = 4.291 ± 1.882 / 6.263 ± 2.588 mm" in text  # Yan et al., Table I


def test_the_card_says_which_slew_mode_the_policy_was_trained_behind_and_whether_the_file_records_it(tmp_path):
    """v7 predates the record: the card says per_joint, inferred; a policy that records direction says so."""
    import numpy as np

    from boomd.policy import trained_slew

    path = resolve_policy_path("default")
    text = render(path, evals=[], commands=[], notes=[])
    assert "`limits.slew: per_joint` (not recorded in the file" in text
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["metadata"]))
    meta["limits_slew"] = "direction"
    arrays["metadata"] = np.array(json.dumps(meta))
    recorded = tmp_path / "recorded.npz"
    np.savez(recorded, **arrays)
    assert "`limits.slew: direction` (recorded in the file)" in render(recorded, evals=[], commands=[], notes=[])
    assert trained_slew({"algo": "dsac-t", "config": {}}) is None
