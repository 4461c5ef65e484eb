"""Training of the PMAP scorer on any ``PMAPDataset``, single- or multi-process through ``accelerate``.

Run as a library (``train(cfg, train_ds, val_ds, out_dir)``), through ``reranker scorer-train``, or under
``accelerate launch [--cpu] --num_processes K -m reranker.cli scorer-train ...``: the same code runs on
one or more GPUs or CPU processes; ``cfg.train.batch_size`` is the *global* batch, split over processes.

Per epoch: a permutation of the training set from ``Generator(seed, epoch)`` (so a resumed run sees the
same order), sharded over processes; cross-entropy on the 2-way logits (Eq. 10); Adam with the paper's
betas. Every ``val_every_epochs`` epochs the validation split is scored (sharded, then gathered) and the
model with the best validation accuracy is kept in ``out_dir/best``; ``out_dir/last`` (weights,
optimiser, RNG, epoch) is written after every epoch and is what ``resume=True`` continues from.
Randomness: model init and data order use explicit generators; dropout draws from torch's global RNG
inside ``torch.random.fork_rng``, seeded per run and process, so the caller's RNG state is untouched.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from reranker.errors import InvalidInputError
from reranker.scorer.attributes import attribute_loss, attribute_targets, intent_loss, intent_targets
from reranker.scorer.checkpoint import load_train_state, save_checkpoint
from reranker.scorer.config import ScorerConfig
from reranker.scorer.data import PMAPDataset, as_sample, collate, resize_images
from reranker.scorer.encoders import FeatureExtractor
from reranker.scorer.evaluate import compute_metrics, evaluate_checkpoint, predict, summarize_seeds
from reranker.scorer.model import PMAPModel, build_extractor, feature_spec, load_model


@dataclass
class TrainResult:
    best_dir: Path
    last_dir: Path
    best_val_accuracy: float
    history: list[dict[str, Any]] = field(default_factory=list)


def lr_factor(t, step: int, total_steps: int) -> float:
    """Multiplier of ``t.lr`` at ``step``: constant (the paper), or linear warmup then cosine decay."""
    if t.warmup_steps and step < t.warmup_steps:
        return (step + 1) / t.warmup_steps
    if t.lr_schedule == "constant":
        return 1.0
    progress = (step - t.warmup_steps) / max(1, total_steps - t.warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def trajectory_statistics(ds: PMAPDataset, *, seed: int, max_samples: int = 2048) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-dimension mean and std (J,) over the waypoints of up to ``max_samples`` training samples."""
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(len(ds), generator=g)[:max_samples].tolist()
    x = torch.cat([torch.as_tensor(np.asarray(as_sample(ds[i]).trajectory, dtype=np.float32))
                   for i in idx])  # (sum T, J)
    return x.mean(0), x.std(0)


class ResizeCache:
    """Training images resized for the image encoder (``resize_images``), computed once per sample index."""

    def __init__(self, size: tuple[int, int]) -> None:
        self.size = cast(tuple[int, int], tuple(size))
        self.images: dict[int, torch.Tensor] = {}

    def get(self, indices: list[int], images: torch.Tensor) -> torch.Tensor:
        """The resized ``images`` (B, H, W, 3) of samples ``indices``, from the cache where it has them."""
        missing = [k for k, i in enumerate(indices) if i not in self.images]
        if missing:
            for k, small in zip(missing, resize_images(images[missing], self.size), strict=True):
                self.images[indices[k]] = small
        return torch.stack([self.images[i] for i in indices])


def ranking_groups(ds: PMAPDataset) -> list[str]:
    """Per sample of ``ds``, the decision it belongs to (``ds.ranking_groups()``), for ``train.ranking_weight``."""
    fn = getattr(ds, "ranking_groups", None)
    if fn is None:
        raise InvalidInputError(f"train.ranking_weight > 0 needs a dataset with ranking_groups() (the decision each "
                                f"sample belongs to, e.g. reranker.dataset.pmap.PMAPLeRobotDataset); "
                                f"{type(ds).__name__} has none: set train.ranking_weight: 0")
    groups = list(fn())
    if len(groups) != len(ds):
        raise InvalidInputError(f"ranking_groups() gave {len(groups)} keys for {len(ds)} samples")
    return groups


def ranking_order(groups: Sequence[str], generator: torch.Generator) -> list[int]:
    """A permutation of the samples in which each group's samples are contiguous: the groups in a random order,
    the samples of a group in a random order (both from ``generator``)."""
    members: dict[str, list[int]] = {}
    for i in torch.randperm(len(groups), generator=generator).tolist():
        members.setdefault(groups[i], []).append(i)
    keys = list(members)
    return [i for g in torch.randperm(len(keys), generator=generator).tolist() for i in members[keys[g]]]


def ranking_loss(logits: torch.Tensor, labels: torch.Tensor, groups: Sequence[str]) -> torch.Tensor:
    """Mean over the (aligned i, misaligned j) pairs of one group in the batch of ``softplus(s_j - s_i)``, with
    ``s = logit_1 - logit_0`` (B,): a pairwise logistic (RankNet) loss on the order the reranker acts on. Zero,
    with a gradient path, when the batch has no such pair."""
    s = logits[:, 1] - logits[:, 0]  # (B,)
    ids = {g: k for k, g in enumerate(dict.fromkeys(groups))}
    gid = torch.tensor([ids[g] for g in groups], device=s.device)
    y = labels.to(s.device).bool()
    pairs = (gid[:, None] == gid[None, :]) & y[:, None] & ~y[None, :]  # (B, B) i aligned, j misaligned
    if not bool(pairs.any()):
        return s.sum() * 0.0
    return F.softplus(s[None, :] - s[:, None])[pairs].mean()


def _training_loss(model, extractor, batch, cfg: ScorerConfig, dev, groups: list[str] | None) -> torch.Tensor:
    """Cross-entropy on the 2-way logits (Eq. 10), plus the ranking loss over the batch's ``groups``
    (``train.ranking_weight``) and the attribute and intent heads' losses (``model.attributes.weight``) where they
    are on."""
    attr = cfg.model.attributes
    logits, aux = model(*extractor.model_inputs(batch, dev), with_aux=True)
    loss = F.cross_entropy(logits, batch.labels.to(dev))
    if groups is not None:
        loss = loss + cfg.train.ranking_weight * ranking_loss(logits, batch.labels, groups)
    if attr.enabled:
        targets = attribute_targets(batch.metadata, aux["glimpse_uv"], attr, cfg.model.glimpse)
        loss = loss + attr.weight * attribute_loss(aux, targets)
        if attr.intent:
            loss = loss + attr.weight * intent_loss(aux, intent_targets(batch.metadata, batch.labels, attr))
    return loss


def _epoch_shard(n: int, groups: Sequence[str] | None, generator: torch.Generator, rank: int, world: int,
                 n_local: int) -> list[int]:
    """This process's sample indices for one epoch: a random permutation dealt out over the processes, or with
    ranking groups a contiguous slice of the group-contiguous order (``ranking_order``); ``n_local`` each, as
    equal shard sizes keep DDP in step."""
    if groups is None:
        return torch.randperm(n, generator=generator)[rank::world][:n_local].tolist()
    return ranking_order(groups, generator)[rank * n_local:(rank + 1) * n_local]


def _validate(model, val_ds, extractor, cfg, accelerator) -> dict[str, Any]:
    # accelerate is imported where it is used (ARCHITECTURE.md)
    from accelerate.utils import gather_object

    rank, world = accelerator.process_index, accelerator.num_processes
    idx = list(range(rank, len(val_ds), world))
    probs, labels, _ = predict(accelerator.unwrap_model(model), val_ds, extractor, image_size=cfg.input_image_size,
                               batch_size=cfg.train.eval_batch_size, indices=idx, device=accelerator.device)
    rows = gather_object([(i, float(p), int(y)) for i, p, y in zip(idx, probs, labels, strict=True)])
    rows = sorted(set(rows))
    return compute_metrics([r[2] for r in rows], [r[1] for r in rows]).as_dict()


def train(cfg: ScorerConfig, train_ds: PMAPDataset, val_ds: PMAPDataset, out_dir: str | Path, *,
          resume: bool = False, extractor: FeatureExtractor | None = None, progress: bool = True,
          log=print) -> TrainResult:
    """Train, validate, checkpoint; see the module docstring. Returns where the best and last models are."""
    # accelerate is imported where it is used (ARCHITECTURE.md)
    from accelerate import Accelerator

    if len(train_ds) == 0 or len(val_ds) == 0:
        raise InvalidInputError(f"training needs non-empty splits; got train={len(train_ds)}, val={len(val_ds)}")
    accelerator = Accelerator()
    rank, world, is_main = accelerator.process_index, accelerator.num_processes, accelerator.is_main_process
    t = cfg.train
    if t.batch_size % world:
        raise InvalidInputError(f"train.batch_size {t.batch_size} must be divisible by the {world} processes")
    out_dir = Path(out_dir)
    best_dir, last_dir = out_dir / "best", out_dir / "last"
    extractor = (extractor or build_extractor(cfg)).to(accelerator.device)
    spec = feature_spec(cfg, extractor)
    log_ = log if is_main else (lambda *a, **k: None)

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(t.seed * 1000 + rank)
        model = PMAPModel(cfg, spec, seed=t.seed)
        model.set_trajectory_normalization(*trajectory_statistics(train_ds, seed=t.seed))
        if model.attributes is not None:  # the colour and category words' prototypes, from the frozen text encoder
            model.attributes.set_prototypes(extractor.text_encoder.encode)
        optimizer = torch.optim.Adam(model.parameters(), lr=t.lr, betas=t.betas, weight_decay=t.weight_decay)
        start_epoch, step, best, history = 0, 0, -1.0, []
        if resume and (last_dir / "model.safetensors").is_file():
            _, build = load_model(last_dir, expected=cfg)
            model = build(spec)
            optimizer = torch.optim.Adam(model.parameters(), lr=t.lr, betas=t.betas, weight_decay=t.weight_decay)
            state, rng = load_train_state(last_dir, optimizer)
            start_epoch, step = state["epoch"], state["step"]
            best, history = state["best_val_accuracy"], state["history"]
            torch.set_rng_state(rng)
            log_(f"resumed from {last_dir} at epoch {start_epoch} (best val accuracy {best:.4f})")
        # with glimpses the CNN sees the input resized (the model's own resize_images): once per sample
        resize_cache = ResizeCache(cfg.encoders.image_size) if cfg.input_image_size != cfg.encoders.image_size \
            and cfg.encoders.image == "cnn" else None
        groups = ranking_groups(train_ds) if t.ranking_weight > 0 else None
        n_local = len(train_ds) // world
        total_steps = t.epochs * -(-n_local // (t.batch_size // world))
        model, optimizer = accelerator.prepare(model, optimizer)
        for epoch in range(start_epoch, t.epochs):
            model.train()
            shard = _epoch_shard(len(train_ds), groups, torch.Generator().manual_seed(t.seed * 100003 + epoch),
                                 rank, world, n_local)
            local_bs = t.batch_size // world
            losses, t0 = [], time.perf_counter()
            bar = tqdm(range(0, len(shard), local_bs), desc=f"epoch {epoch + 1}/{t.epochs}",
                       disable=not (progress and is_main),
                       leave=False)
            for start in bar:
                idx = shard[start : start + local_bs]
                batch = collate([train_ds[i] for i in idx], cfg.input_image_size)
                if resize_cache is not None:
                    batch.encoder_images = resize_cache.get(idx, batch.images)
                loss = _training_loss(model, extractor, batch, cfg, accelerator.device,
                                      None if groups is None else [groups[i] for i in idx])
                accelerator.backward(loss)
                if t.grad_clip:
                    accelerator.clip_grad_norm_(model.parameters(), t.grad_clip)
                for group in optimizer.param_groups:
                    group["lr"] = t.lr * lr_factor(t, step, total_steps)
                optimizer.step()
                optimizer.zero_grad(set_to_none=True)
                step += 1
                losses.append(loss.item())
                bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
            row: dict[str, Any] = {"epoch": epoch + 1, "step": step, "train_loss": float(np.mean(losses)),
                                   "epoch_time_s": time.perf_counter() - t0}
            if (epoch + 1) % t.val_every_epochs == 0 or epoch + 1 == t.epochs:
                val = _validate(model, val_ds, extractor, cfg, accelerator)
                row.update({f"val_{k}": v for k, v in val.items() if k in ("accuracy", "roc_auc", "ece")})
                if is_main and val["accuracy"] > best:
                    best = val["accuracy"]
                    save_checkpoint(best_dir, accelerator.unwrap_model(model), cfg)
            history.append(row)
            log_(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}))
            if is_main:
                save_checkpoint(last_dir, accelerator.unwrap_model(model), cfg, optimizer=optimizer,
                                train_state={"epoch": epoch + 1, "step": step, "best_val_accuracy": best,
                                             "history": history})
            accelerator.wait_for_everyone()
    if is_main:
        (out_dir / "history.json").write_text(json.dumps(history, indent=2) + "\n")
    return TrainResult(best_dir, last_dir, best, history)


def multiseed(cfg, train_ds: PMAPDataset, val_ds: PMAPDataset, test_ds: PMAPDataset, out_dir: str | Path,
              seeds: Sequence[int] = (0, 1, 2, 3, 4), *, progress: bool = True, log=print) -> dict[str, Any]:
    """Train once per seed (model selection on val), evaluate each best model on test; mean +- std (Table 2)."""
    out_dir = Path(out_dir)
    runs = []
    for seed in seeds:
        run_cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=int(seed)))
        result = train(run_cfg, train_ds, val_ds, out_dir / f"seed{seed}", progress=progress, log=log)
        ev = evaluate_checkpoint(result.best_dir, test_ds)
        runs.append({"seed": int(seed), **ev["metrics"]})
        log(f"seed {seed}: test accuracy {ev['metrics']['accuracy'] * 100:.1f}%")
    summary: dict[str, Any] = {
        "runs": runs, "summary": summarize_seeds([{k: v for k, v in r.items() if k != "seed"} for r in runs])}
    (out_dir / "multiseed.json").write_text(json.dumps(summary, indent=2) + "\n")
    acc = summary["summary"]["accuracy"]
    log(f"accuracy over {len(runs)} seeds: {acc['mean'] * 100:.1f} +- {acc['std'] * 100:.2f} %")
    return summary
