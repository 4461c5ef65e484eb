"""``reranker build-model``: which seed is shipped, and the card describes that seed's model."""

from __future__ import annotations

import pytest

from reranker.commands.model import _card_markdown, shipped_seed
from reranker.scorer.evaluate import RELIANCE_VARIANTS


def _seed(seed: int, val: float, tp: int) -> dict:
    reliance = {"accuracy": 0.8, **{v: {"accuracy": 0.5, "drop": 0.3} for v in RELIANCE_VARIANTS}}
    metrics = {"accuracy": 0.8, "roc_auc": 0.9, "ece": 0.03, "tp": tp, "tn": 1, "fp": 2, "fn": 3}
    return {"seed": seed, "best_val_accuracy": val,
            "val": {"metrics": metrics, "reliance": {**reliance, "accuracy": val}},
            "test": {"metrics": metrics, "reliance": reliance}}


def test_the_seed_with_the_best_validation_accuracy_is_shipped():
    runs = [_seed(0, 0.811, 10), _seed(1, 0.819, 11), _seed(3, 0.828, 13), _seed(4, 0.802, 14)]
    assert shipped_seed(runs) == 3
    assert shipped_seed(runs[::-1]) == 3  # not the first listed


def test_a_tie_goes_to_the_first_listed_seed():
    assert shipped_seed([_seed(5, 0.82, 1), _seed(2, 0.82, 2), _seed(7, 0.81, 3)]) == 5
    assert shipped_seed([_seed(2, 0.82, 2), _seed(5, 0.82, 1)]) == 2


def test_no_seed_is_a_clear_error():
    with pytest.raises(ValueError, match="--seeds is empty"):
        shipped_seed([])


@pytest.mark.parametrize("by", ["validation accuracy", "--ship-seed"])
def test_the_card_reports_the_shipped_seeds_own_model(by):
    runs = [_seed(0, 0.811, 10), _seed(3, 0.828, 13)]
    summary = {"test": {"accuracy": {"mean": 0.8, "std": 0.01}, "roc_auc": {"mean": 0.9, "std": 0.01},
                        "ece": {"mean": 0.03}}}
    card = {"command": "reranker build-model --seeds 0 3", "config": "c.yaml", "data": {}, "lexicon": {},
            "summary_mean_std": summary, "per_seed": runs, "shipped_seed": 3, "shipped_by": by,
            "calibration": {"temperature": 1.2, "val": {"ece_before": 0.03, "ece_after": 0.02}}}
    text = _card_markdown(card)
    assert "the seed-3 model" in text
    assert ("named by --ship-seed" in text) == (by == "--ship-seed")
    assert "(TP / TN / FP / FN): 13 / 1 / 2 / 3." in text  # seed 3's confusion matrix, not seed 0's
    assert "| val | 82.8% |" in text  # seed 3's reliance row
