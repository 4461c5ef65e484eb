"""Checkpoints: round trip, refusal of corrupt or mismatched files, resumable training, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from reranker.cli import main as cli_main
from reranker.errors import CheckpointError
from reranker.scorer.checkpoint import MODEL_FILE, save_checkpoint
from reranker.scorer.config import load_config
from reranker.scorer.data import SyntheticAlignmentDataset
from reranker.scorer.model import PMAPModel, PMAPScorer, build_extractor, feature_spec, load_model
from reranker.scorer.train import train

from .test_scorer_helpers import TINY


@pytest.fixture()
def saved(tmp_path):
    cfg = load_config(TINY)
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=4)
    model.set_trajectory_normalization(torch.full((8,), 0.1), torch.full((8,), 0.5))
    return cfg, model, save_checkpoint(tmp_path / "ckpt", model, cfg)


def test_round_trip_gives_the_same_scores(saved) -> None:
    cfg, model, path = saved
    ds = SyntheticAlignmentDataset(4, seed=0, image_size=(32, 32))
    cands = [ds[i].trajectory for i in range(4)]
    before = PMAPScorer(model, build_extractor(cfg)).score(ds[0].image, ds[0].instruction, cands)
    after = PMAPScorer.from_checkpoint(path).score(ds[0].image, ds[0].instruction, cands)
    np.testing.assert_array_equal(before, after)


def test_corrupt_file_is_refused(saved) -> None:
    _, _, path = saved
    data = bytearray((path / MODEL_FILE).read_bytes())
    data[-10] ^= 0xFF  # flip bits inside the last tensor
    (path / MODEL_FILE).write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_model(path)
    (path / MODEL_FILE).write_bytes(bytes(data[:100]))  # truncated
    with pytest.raises(CheckpointError, match="readable"):
        load_model(path)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_model(path.parent / "nowhere")


def test_mismatched_config_is_refused(saved) -> None:
    cfg, _, path = saved
    side = json.loads((path / "config.json").read_text())
    side["model"]["d_model"] = 128
    (path / "config.json").write_text(json.dumps(side))
    with pytest.raises(CheckpointError, match="model.d_model"):
        load_model(path)
    (path / "config.json").unlink()
    other = load_config(TINY, {"model": {"mtf": {"use_s4": False}}})
    with pytest.raises(CheckpointError, match="another config"):
        load_model(path, expected=other)
    _, build = load_model(path)
    spec = feature_spec(cfg, build_extractor(load_config(TINY, {"encoders": {"hash_dim": 16}})))
    with pytest.raises(CheckpointError, match="other encoder features"):
        build(spec)


def test_training_resumes_and_selects_on_validation(tmp_path) -> None:
    cfg = load_config(TINY, {"train": {"epochs": 1, "batch_size": 16}})
    tr = SyntheticAlignmentDataset(48, seed=0, image_size=(32, 32))
    va = SyntheticAlignmentDataset(16, seed=1, image_size=(32, 32))
    r1 = train(cfg, tr, va, tmp_path / "run", progress=False, log=lambda *a: None)
    assert (r1.best_dir / MODEL_FILE).is_file() and len(r1.history) == 1
    cfg2 = load_config(TINY, {"train": {"epochs": 2, "batch_size": 16}})
    logs = []
    r2 = train(cfg2, tr, va, tmp_path / "run", resume=True, progress=False, log=logs.append)
    assert "resumed" in logs[0] and [h["epoch"] for h in r2.history] == [1, 2] and r2.history[1]["step"] == 6


def test_cli_train_and_evaluate(tmp_path, capsys) -> None:
    common = ["--config", str(TINY), "--set", "train.epochs=1", "--set",
              "data.options.sizes={train: 32, val: 16, test: 16}"]
    assert cli_main(["scorer-train", *common, "--out", str(tmp_path / "r"), "--quiet"]) == 0
    out_json = tmp_path / "eval.json"
    assert cli_main(["scorer-eval", "--scorer", str(tmp_path / "r" / "best"), "--split", "test",
                     "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert "accuracy" in text and "TP" in text and "failure_family=" in text
    assert json.loads(out_json.read_text())["metrics"]["n"] == 16
