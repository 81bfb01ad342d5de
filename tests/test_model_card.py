"""The model card quotes the paper's DSAC figures from learn.sweep's copy of Table I."""

from boomd.policy import resolve_policy_path
from learn.model_card import render


def test_the_card_quotes_the_papers_dsac_errors_as_table1_prints_them():
    text = render(resolve_policy_path("default"), evals=[], commands=[], notes=[])
    assert "ε_current / ε_preview = 4.291 ± 1.882 / 6.263 ± 2.588 mm" in text  # Yan et al., Table I
