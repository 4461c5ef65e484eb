"""Metrics against hand-computed values and naive references; per-family accuracy; seed summaries."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from reranker.scorer.evaluate import (
    compute_metrics,
    error_breakdown,
    expected_calibration_error,
    per_family_accuracy,
    roc_auc,
    summarize_seeds,
)


def test_confusion_matrix_and_rates() -> None:
    m = compute_metrics([1, 1, 0, 0, 1], [0.9, 0.2, 0.7, 0.1, 0.6])
    assert (m.tp, m.tn, m.fp, m.fn) == (2, 1, 1, 1)
    assert m.accuracy == pytest.approx(3 / 5)
    assert m.precision == pytest.approx(2 / 3) and m.recall == pytest.approx(2 / 3)


def test_roc_auc_matches_pairwise_definition() -> None:
    rng = np.random.default_rng(0)
    y = rng.integers(0, 2, 60)
    s = np.round(rng.uniform(size=60), 1)  # many ties
    pos, neg = s[y == 1], s[y == 0]
    ref = np.mean([1.0 if a > b else 0.5 if a == b else 0.0 for a, b in itertools.product(pos, neg)])
    assert roc_auc(y, s) == pytest.approx(ref)
    assert np.isnan(roc_auc([1, 1], [0.2, 0.3]))


def test_ece() -> None:
    assert expected_calibration_error([1, 0], [1.0, 0.0]) == pytest.approx(0.0)
    # all predicted aligned with confidence 0.8, half right: |0.5 - 0.8| = 0.3
    assert expected_calibration_error([1, 0, 1, 0], [0.8] * 4) == pytest.approx(0.3)


def test_per_family() -> None:
    meta = [{"failure_family": f} for f in ("none", "object_grounding", "object_grounding", "none")]
    out = per_family_accuracy([1, 0, 0, 1], [0.9, 0.8, 0.1, 0.7], meta)
    assert out == {"none": {"n": 2, "accuracy": 1.0}, "object_grounding": {"n": 2, "accuracy": 0.5}}
    assert error_breakdown([1, 0, 0, 1], [0.9, 0.8, 0.1, 0.7], meta) == {"object_grounding": 1}


def test_seed_summary() -> None:
    s = summarize_seeds([{"accuracy": 0.8}, {"accuracy": 0.82}, {"accuracy": 0.78}])
    assert s["accuracy"]["mean"] == pytest.approx(0.8) and s["accuracy"]["std"] == pytest.approx(0.02)


def test_multiseed_reports_mean_and_std(tmp_path) -> None:
    from reranker.scorer.config import load_config
    from reranker.scorer.data import SyntheticAlignmentDataset
    from reranker.scorer.train import multiseed

    from .test_scorer_helpers import TINY

    cfg = load_config(TINY, {"train": {"epochs": 1, "batch_size": 16}})
    ds = [SyntheticAlignmentDataset(n, seed=s, image_size=(32, 32)) for n, s in ((32, 0), (16, 1), (16, 2))]
    out = multiseed(cfg, *ds, tmp_path, seeds=(0, 1), progress=False, log=lambda *a: None)
    assert [r["seed"] for r in out["runs"]] == [0, 1] and set(out["summary"]["accuracy"]) == {"mean", "std"}
    assert (tmp_path / "multiseed.json").is_file()


def test_within_scene_ranking_ignores_between_scene_offsets():
    from reranker.scorer.evaluate import within_scene_ranking

    # scene a ranks perfectly but all its scores are low; scene b is inverted; scene c has one class only
    y = [1, 0, 1, 0, 1]
    p = [0.2, 0.1, 0.7, 0.9, 0.5]
    meta = [{"scene_seed": s} for s in "aabbc"]
    r = within_scene_ranking(y, p, meta)
    assert r["pairs"] == 2 and r["scenes"] == 2
    assert r["pairwise_accuracy"] == 0.5 and r["top1_aligned"] == 0.5
    assert np.isnan(within_scene_ranking([1, 1], [0.1, 0.2], [{"scene_seed": 1}] * 2)["pairwise_accuracy"])


def test_input_reliance_is_zero_for_an_input_the_model_cannot_see() -> None:
    """A scorer whose image path is cut (image projection and positions zero: every image gives the same
    tokens) loses nothing when images are shuffled or blanked; instructions still matter to it."""
    import torch

    from reranker.scorer.config import load_config
    from reranker.scorer.data import SyntheticAlignmentDataset
    from reranker.scorer.evaluate import RELIANCE_VARIANTS, input_reliance, substituted
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec

    from .test_scorer_helpers import TINY

    cfg = load_config(TINY)
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0).eval()
    with torch.no_grad():
        model.img_proj.weight.zero_()
        model.img_proj.bias.zero_()
        model.img_pos.zero_()
    ds = SyntheticAlignmentDataset(64, seed=0, image_size=(32, 32))
    r = input_reliance(model, ds, ex, image_size=(32, 32), seed=1)
    assert set(RELIANCE_VARIANTS) <= set(r) and r["n"] == 64
    for v in ("images_shuffled", "image_blank"):
        assert r[v]["drop"] == 0.0 and r[v]["mean_abs_dp"] < 1e-6, (v, r[v])
    assert r["instructions_shuffled"]["mean_abs_dp"] > 1e-4 and r["trajectory_blank"]["mean_abs_dp"] > 1e-4
    # the variants replace exactly one input
    sh = substituted(ds, "images_shuffled", seed=1)
    assert sum(not np.array_equal(sh[i].image, ds[i].image) for i in range(64)) > 50
    assert all(sh[i].instruction == ds[i].instruction and sh[i].label == ds[i].label for i in range(64))
    blank = substituted(ds, "trajectory_blank")[3].trajectory
    assert (blank == ds[3].trajectory[0]).all() and len(blank) == len(ds[3].trajectory)
    with pytest.raises(Exception, match="unknown input-reliance variant"):
        substituted(ds, "images_rotated")
