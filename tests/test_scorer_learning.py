"""Learning test: on a synthetic task whose label is decided by where the trajectory ends in the image
(on the instructed block or not), the model learns; with shuffled training labels it stays at chance.

Single-threaded on purpose: two OpenMP threads on a shared 2-core machine are slower than one.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reranker.scorer.config import load_config
from reranker.scorer.data import SyntheticAlignmentDataset
from reranker.scorer.evaluate import compute_metrics, predict
from reranker.scorer.model import PMAPScorer
from reranker.scorer.train import train

from .test_scorer_helpers import TINY

SIZE = (32, 32)
TASK = {"image_size": SIZE, "n_objects": 1, "T_range": (16, 32)}


@pytest.fixture(scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _test_accuracy(tmp_path, *, shuffle: bool, epochs: int) -> float:
    cfg = load_config(TINY, {"train": {"epochs": epochs, "lr_schedule": "cosine"}})
    tr = SyntheticAlignmentDataset(2500, seed=0, shuffle_labels=shuffle, **TASK)
    va = SyntheticAlignmentDataset(300, seed=1, shuffle_labels=shuffle, **TASK)
    te = SyntheticAlignmentDataset(400, seed=2, **TASK)  # true labels
    result = train(cfg, tr, va, tmp_path / ("shuffled" if shuffle else "real"), progress=False, log=lambda *a: None)
    scorer = PMAPScorer.from_checkpoint(result.best_dir)
    probs, labels, _ = predict(scorer.model, te, scorer.extractor, image_size=SIZE)
    return compute_metrics(labels, probs).accuracy


@pytest.mark.slow
def test_learns_the_trajectory_image_relation_and_shuffled_labels_do_not(tmp_path, one_thread) -> None:
    real = _test_accuracy(tmp_path, shuffle=False, epochs=16)
    shuffled = _test_accuracy(tmp_path, shuffle=True, epochs=3)
    assert real >= 0.9, f"test accuracy {real:.3f} after training on the real labels"
    assert shuffled <= 0.65, f"test accuracy {shuffled:.3f} after training on shuffled labels"
    assert np.isfinite(real) and np.isfinite(shuffled)
