"""The model card quotes the paper's DSAC figures from learn.sweep's copy of Table I."""

import json

from boomd.policy import resolve_policy_path
from learn.model_card import render


def test_the_card_quotes_the_papers_dsac_errors_as_table1_prints_them():
    text = render(resolve_policy_path("default"), evals=[], commands=[], notes=[])
    assert "ε_current / ε_preview = 4.291 ± 1.882 / 6.263 ± 2.588 mm" in text  # Yan et al., Table I


def test_the_card_says_which_slew_mode_the_policy_was_trained_behind_and_whether_the_file_records_it(tmp_path):
    """A learn.bptt policy exported before the record (v7 and earlier): the card says per_joint, inferred; one
    that records direction says so; an RL policy trained behind no limit layer."""
    import numpy as np

    from boomd.policy import trained_slew

    with np.load(resolve_policy_path("default"), allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["metadata"]))
    assert meta["algo"] == "bptt"

    def card(**change):
        edited = {k: v for k, v in meta.items() if k != "limits_slew"} | change
        path = tmp_path / f"policy-{len(change)}.npz"
        np.savez(path, **(arrays | {"metadata": np.array(json.dumps(edited))}))
        return render(path, evals=[], commands=[], notes=[])

    assert "`limits.slew: per_joint` (not recorded in the file" in card()
    assert "`limits.slew: direction` (recorded in the file)" in card(limits_slew="direction")
    assert trained_slew({"algo": "dsac-t", "config": {}}) is None
