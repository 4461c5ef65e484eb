"""The ranking loss (train.ranking_weight): the group-contiguous order, the loss's value, training with it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from reranker.errors import InvalidInputError
from reranker.scorer.config import TrainConfig, load_config
from reranker.scorer.data import SyntheticAlignmentDataset
from reranker.scorer.train import ranking_loss, ranking_order, train
from tests.test_scorer_checkpoint import TINY


def test_ranking_order_is_a_seeded_permutation_with_contiguous_groups():
    rng = np.random.default_rng(0)
    groups = [f"g{k}" for k in rng.integers(0, 12, 60)]
    order = ranking_order(groups, torch.Generator().manual_seed(1))
    assert sorted(order) == list(range(60))
    seq = [groups[i] for i in order]
    runs = [g for k, g in enumerate(seq) if k == 0 or seq[k - 1] != g]
    assert len(runs) == len(set(groups))  # each group appears as one run
    assert order == ranking_order(groups, torch.Generator().manual_seed(1))
    assert order != ranking_order(groups, torch.Generator().manual_seed(2))


def test_ranking_loss_is_the_mean_pairwise_logistic_within_groups():
    s = torch.tensor([2.0, 0.5, -1.0, 3.0, 1.0], requires_grad=True)
    logits = torch.stack([torch.zeros(5), s], 1)  # s = logit_1 - logit_0
    labels = torch.tensor([1, 0, 0, 1, 0])
    groups = ["a", "a", "a", "b", "c"]  # pairs: (0, 1), (0, 2); b and c have no pair
    expected = (math.log1p(math.exp(0.5 - 2.0)) + math.log1p(math.exp(-1.0 - 2.0))) / 2
    loss = ranking_loss(logits, labels, groups)
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    assert s.grad is not None and s.grad[0] < 0 < s.grad[1] and s.grad[3] == s.grad[4] == 0
    # a misaligned sample scored above the aligned one costs more than one below it
    flipped = ranking_loss(torch.stack([torch.zeros(2), torch.tensor([0.0, 2.0])], 1), torch.tensor([1, 0]), ["a"] * 2)
    assert flipped.item() > math.log(2) > ranking_loss(torch.stack([torch.zeros(2), torch.tensor([2.0, 0.0])], 1),
                                                       torch.tensor([1, 0]), ["a"] * 2).item()
    none = ranking_loss(logits, labels, ["a", "b", "c", "d", "e"])
    assert none.item() == 0.0 and none.requires_grad


class GroupedSynthetic(SyntheticAlignmentDataset):
    """The synthetic task with its samples in decisions of 4 (consecutive indices)."""

    def ranking_groups(self) -> list[str]:
        return [f"scene{i // 4}" for i in range(len(self))]


def test_training_with_the_ranking_loss_and_bad_settings(tmp_path):
    cfg = load_config(TINY, {"train": {"epochs": 1, "batch_size": 16, "ranking_weight": 0.5}})
    tr = GroupedSynthetic(48, seed=0, image_size=(32, 32))
    va = SyntheticAlignmentDataset(16, seed=1, image_size=(32, 32))
    r = train(cfg, tr, va, tmp_path / "run", progress=False, log=lambda *a: None)
    assert math.isfinite(r.history[0]["train_loss"]) and r.history[0]["step"] == 3
    with pytest.raises(InvalidInputError, match="ranking_groups"):
        train(cfg, va, va, tmp_path / "bad", progress=False, log=lambda *a: None)
    for bad in (-0.1, float("nan")):
        with pytest.raises(InvalidInputError, match="ranking_weight"):
            TrainConfig(ranking_weight=bad)
