"""Evaluation of the scorer: metrics, prediction over a dataset, per-family error analysis, seed summaries
(the multi-seed runs themselves: ``reranker.scorer.train.multiseed``).

Metrics (``compute_metrics``) at the decision threshold 0.5 on p(aligned): accuracy, precision,
recall, F1, ROC-AUC (the Mann-Whitney U statistic, ties counted 1/2), the expected calibration error
(ECE: 15 equal-width bins of the predicted class's confidence, weighted ``|accuracy - confidence|``),
and the confusion matrix TP / TN / FP / FN with positive = aligned (the paper's Sec. 6.4 counts).
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from reranker.errors import UnknownNameError
from reranker.scorer.data import PMAPDataset, as_sample, collate
from reranker.scorer.encoders import FeatureExtractor
from reranker.scorer.model import PMAPScorer

ECE_BINS = 15

# The paper's Table 6 error categories, as ``metadata["failure_family"]`` values where a dataset has them.
TABLE6_CATEGORIES = ("object_grounding", "action_comprehension", "referring_expression", "partial_visibility",
                     "annotation")


@dataclass
class Metrics:
    n: int
    accuracy: float
    precision: float
    recall: float
    f1: float
    roc_auc: float
    ece: float
    tp: int
    tn: int
    fp: int
    fn: int

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def roc_auc(labels: np.ndarray, scores: np.ndarray) -> float:
    """P(score of a random positive > score of a random negative), ties 1/2 (NaN if one class is absent)."""
    labels, scores = np.asarray(labels), np.asarray(scores, dtype=np.float64)
    n_pos, n_neg = int((labels == 1).sum()), int((labels == 0).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    s = scores[order]
    i = 0
    while i < len(s):  # average ranks over ties
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return float((ranks[labels == 1].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def expected_calibration_error(labels: np.ndarray, probs: np.ndarray, n_bins: int = ECE_BINS) -> float:
    """``sum_b |B_b|/n * |acc(B_b) - conf(B_b)|`` over bins of the predicted class's confidence."""
    labels, probs = np.asarray(labels), np.asarray(probs, dtype=np.float64)
    pred = (probs >= 0.5).astype(int)
    conf = np.where(pred == 1, probs, 1.0 - probs)  # in [0.5, 1]
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    ece = 0.0
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (conf > lo) & (conf <= hi)
        if sel.any():
            ece += sel.mean() * abs((pred[sel] == labels[sel]).mean() - conf[sel].mean())
    return float(ece)


def compute_metrics(labels: Sequence[int], probs: Sequence[float], threshold: float = 0.5) -> Metrics:
    y = np.asarray(labels, dtype=int)
    p = np.asarray(probs, dtype=np.float64)
    pred = (p >= threshold).astype(int)
    tp, tn = int(((pred == 1) & (y == 1)).sum()), int(((pred == 0) & (y == 0)).sum())
    fp, fn = int(((pred == 1) & (y == 0)).sum()), int(((pred == 0) & (y == 1)).sum())
    n = len(y)
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return Metrics(n, (tp + tn) / n if n else float("nan"), precision, recall, f1, roc_auc(y, p),
                   expected_calibration_error(y, p), tp, tn, fp, fn)


@torch.no_grad()
def predict(model: torch.nn.Module, dataset: PMAPDataset, extractor: FeatureExtractor, *, image_size,
            batch_size: int = 256, indices: Sequence[int] | None = None, device: torch.device | str = "cpu"):
    """p(aligned), labels and metadata of ``dataset`` (or of ``indices`` of it), in order."""
    was_training = model.training
    model.eval()
    idx = list(range(len(dataset))) if indices is None else list(indices)
    probs, labels, metadata = [], [], []
    for start in range(0, len(idx), batch_size):
        batch = collate([dataset[i] for i in idx[start : start + batch_size]], image_size)
        logits = model(*extractor.model_inputs(batch, device))
        probs.append(torch.softmax(logits.float(), -1)[:, 1].cpu())
        labels.append(batch.labels)
        metadata += batch.metadata
    model.train(was_training)
    if not idx:
        return np.zeros(0), np.zeros(0, dtype=int), []
    return torch.cat(probs).numpy(), torch.cat(labels).numpy(), metadata


# --- input reliance: what the scorer's accuracy owes to each input -------------------------------------------

BLANK_GREY = 127  # the blank image: uniform grey, 0 after the scorer's [-1, 1] scaling
BLANK_TEXT = "."  # the blank instruction: one punctuation token (an empty one is refused)
RELIANCE_VARIANTS = {  # name: (the sample field replaced, how)
    "images_shuffled": ("image", "shuffled"), "image_blank": ("image", "blank"),
    "instructions_shuffled": ("instruction", "shuffled"), "instruction_blank": ("instruction", "blank"),
    "trajectories_shuffled": ("trajectory", "shuffled"), "trajectory_blank": ("trajectory", "blank"),
}


class _Substituted:
    """``dataset`` with one input of every sample replaced: ``field`` in image / instruction / trajectory,
    ``value(i, sample)`` its new value."""

    def __init__(self, dataset: PMAPDataset, field: str, value) -> None:
        self.dataset, self.field, self.value = dataset, field, value

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int):
        s = as_sample(self.dataset[i])
        return dataclasses.replace(s, **{self.field: self.value(i, s)})


def substituted(dataset: PMAPDataset, variant: str, seed: int = 0) -> PMAPDataset:
    """``dataset`` under one ``RELIANCE_VARIANTS`` entry: an input shuffled across samples (a permutation
    from ``seed``) or blanked (grey image, instruction ``"."``, the first waypoint held: no motion)."""
    if variant not in RELIANCE_VARIANTS:
        raise UnknownNameError(f"unknown input-reliance variant {variant!r}; valid: {list(RELIANCE_VARIANTS)}")
    field, how = RELIANCE_VARIANTS[variant]
    perm = np.random.default_rng(seed).permutation(len(dataset))
    if how == "shuffled":
        return _Substituted(dataset, field, lambda i, s: getattr(as_sample(dataset[int(perm[i])]), field))
    if field == "image":
        return _Substituted(dataset, field, lambda i, s: np.full_like(np.asarray(s.image), BLANK_GREY))
    if field == "instruction":
        return _Substituted(dataset, field, lambda i, s: BLANK_TEXT)
    return _Substituted(dataset, field, lambda i, s: np.repeat(np.asarray(s.trajectory)[:1], len(s.trajectory), 0))


def input_reliance(model: torch.nn.Module, dataset: PMAPDataset, extractor: FeatureExtractor, *, image_size,
                   batch_size: int = 256, device: torch.device | str = "cpu", seed: int = 0,
                   variants: Sequence[str] = tuple(RELIANCE_VARIANTS),
                   reference: tuple | None = None) -> dict[str, Any]:
    """Accuracy and ROC-AUC with the real inputs and under each variant (``substituted``), and the drop
    ``accuracy - accuracy(variant)`` [points of accuracy as a fraction]. A scorer that does not read an
    input loses nothing when it is shuffled; the grounding target is a drop of >= 0.20 for shuffled images.
    ``reference``: ``(probs, labels)`` of the real inputs if already predicted."""
    probs, labels = reference if reference is not None else predict(
        model, dataset, extractor, image_size=image_size, batch_size=batch_size, device=device)[:2]
    base = compute_metrics(labels, probs)
    out: dict[str, Any] = {"n": base.n, "seed": seed, "accuracy": base.accuracy, "roc_auc": base.roc_auc}
    for v in variants:
        p, y, _ = predict(model, substituted(dataset, v, seed), extractor, image_size=image_size,
                          batch_size=batch_size, device=device)
        m = compute_metrics(y, p)
        out[v] = {"accuracy": m.accuracy, "roc_auc": m.roc_auc, "drop": base.accuracy - m.accuracy,
                  "mean_abs_dp": float(np.abs(np.asarray(p) - np.asarray(probs)).mean())}
    return out


def per_family_accuracy(labels: Sequence[int], probs: Sequence[float], metadata: Sequence[dict[str, str]],
                        key: str = "failure_family") -> dict[str, dict[str, float]]:
    """Accuracy (and count) per value of ``metadata[key]`` (e.g. ``failure_family`` or ``task_family``)."""
    groups: dict[str, list[int]] = defaultdict(list)
    for i, m in enumerate(metadata):
        groups[str(m.get(key, "unknown"))].append(i)
    y, pred = np.asarray(labels), (np.asarray(probs) >= 0.5).astype(int)
    return {g: {"n": len(ix), "accuracy": float((pred[ix] == y[ix]).mean())} for g, ix in sorted(groups.items())}


def within_scene_ranking(labels, probs, metadata, key: str = "scene_seed") -> dict[str, float]:
    """How well the scores rank candidates *of the same scene* (what a reranker needs; accuracy and ROC-AUC
    also reward telling scenes apart): the share of (aligned, misaligned) pairs from one scene in which the
    aligned one scores higher (ties 1/2), and the share of scenes with both kinds whose top-scored sample
    is aligned. NaN when no scene has both."""
    y, p = np.asarray(labels), np.asarray(probs, dtype=np.float64)
    groups: dict[str, list[int]] = defaultdict(list)
    for i, m in enumerate(metadata):
        if key in m:
            groups[str(m[key])].append(i)
    good = pairs = top = mixed = 0.0
    for members in groups.values():
        ix = np.asarray(members)
        pos, neg = p[ix][y[ix] == 1], p[ix][y[ix] == 0]
        if len(pos) and len(neg):
            d = pos[:, None] - neg[None, :]
            good += (d > 0).sum() + 0.5 * (d == 0).sum()
            pairs += d.size
            mixed += 1
            top += float(y[ix][np.argmax(p[ix])] == 1)
    nan = float("nan")
    return {"pairwise_accuracy": good / pairs if pairs else nan, "top1_aligned": top / mixed if mixed else nan,
            "pairs": int(pairs), "scenes": int(mixed)}


def error_breakdown(labels, probs, metadata, key: str = "failure_family") -> dict[str, int]:
    """Number of wrong predictions per ``metadata[key]`` value (the paper's Table 6 layout)."""
    y, pred = np.asarray(labels), (np.asarray(probs) >= 0.5).astype(int)
    out: dict[str, int] = defaultdict(int)
    for i in np.flatnonzero(pred != y):
        out[str(metadata[i].get(key, "unknown"))] += 1
    return dict(sorted(out.items()))


def evaluate_checkpoint(checkpoint: str | Path, dataset: PMAPDataset, *, family_key: str | None = "failure_family",
                        cache_dir: str | Path | None = None, batch_size: int = 256,
                        reliance: bool = True) -> dict[str, Any]:
    """Metrics (and the per-family accuracy when the data carries ``family_key``) of a checkpoint, with
    ``input_reliance`` (accuracy with each input shuffled and blanked) unless ``reliance`` is False."""
    scorer = PMAPScorer.from_checkpoint(checkpoint, cache_dir=cache_dir)
    probs, labels, metadata = predict(scorer.model, dataset, scorer.extractor, image_size=scorer.image_size,
                                      batch_size=batch_size, device=scorer.device)
    out: dict[str, Any] = {"metrics": compute_metrics(labels, probs).as_dict()}
    if reliance:
        out["reliance"] = input_reliance(scorer.model, dataset, scorer.extractor, image_size=scorer.image_size,
                                         batch_size=batch_size, device=scorer.device, reference=(probs, labels))
    if any("scene_seed" in m for m in metadata):
        out["within_scene"] = within_scene_ranking(labels, probs, metadata)
    if family_key and any(family_key in m for m in metadata):
        out["per_family"] = per_family_accuracy(labels, probs, metadata, family_key)
        out["errors_per_family"] = error_breakdown(labels, probs, metadata, family_key)
    return out


def summarize_seeds(results: Sequence[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Mean and sample standard deviation (ddof = 1) of every metric over seeds."""
    keys = [k for k in results[0] if isinstance(results[0][k], (int, float))]
    out = {}
    for k in keys:
        v = np.array([r[k] for r in results], dtype=np.float64)
        out[k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0}
    return out
