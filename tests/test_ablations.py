"""Success-rate studies: Wilson intervals, output files, resumption, the oracle as the ceiling."""

import csv
import dataclasses
import shutil

import pytest
from safetensors import safe_open
from safetensors.numpy import save_file

from reranker.ablations import StudyConfig, run_study, wilson_interval
from reranker.errors import InvalidInputError, ResumeError


def test_wilson_interval_matches_known_values():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_bad_study_configs_are_rejected():
    with pytest.raises(InvalidInputError, match="unknown strategies"):
        StudyConfig("x", strategies=("best",))
    with pytest.raises(InvalidInputError, match="N must be >= 1"):
        StudyConfig("x", n_values=(0,))


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoint):
    return tiny_checkpoint


def test_small_strategy_study_writes_outputs_and_oracle_is_the_ceiling(tmp_path, checkpoint):
    cfg = StudyConfig("tiny", episodes=2, seed=1_000_000, strategies=("first", "random", "reranker", "oracle"),
                      n_values=(3,), checkpoints={"tiny": str(checkpoint)}, threshold=0.0)
    out = run_study(cfg, tmp_path / "study", progress=False)
    for name in ("results.csv", "results.md", "results.png", "config.json"):
        assert (out / name).stat().st_size > 0
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 2 * 4
    by_seed = {}
    for r in rows:
        by_seed.setdefault(r["seed"], {})[r["strategy"]] = int(r["success"])
    for seed, res in by_seed.items():
        assert res["oracle"] >= max(res.values()), (seed, res)
    md = (out / "results.md").read_text()
    assert "| tiny | oracle | 3 |" in md and "95% Wilson" in md
    # resuming runs nothing new; one more episode runs only that one
    run_study(cfg, tmp_path / "study", progress=False)
    assert len(list(csv.DictReader(open(out / "results.csv")))) == 2 * 4
    run_study(dataclasses.replace(cfg, episodes=3), tmp_path / "study", progress=False)
    assert len(list(csv.DictReader(open(out / "results.csv")))) == 3 * 4
    # another scorer under the same label, or another study, is not mixed into the old results
    other = tmp_path / "other_scorer"
    shutil.copytree(checkpoint, other)
    (other / "model.safetensors").write_bytes((checkpoint / "model.safetensors").read_bytes())
    with safe_open(str(checkpoint / "model.safetensors"), "np") as f:
        tensors, meta = {k: f.get_tensor(k) for k in f.keys()}, dict(f.metadata())
    save_file(tensors, str(other / "model.safetensors"), {**meta, "sha256": "0" * 64})
    with pytest.raises(ResumeError, match="another study or scorer"):
        run_study(dataclasses.replace(cfg, checkpoints={"tiny": str(other)}), tmp_path / "study", progress=False)
    with pytest.raises(ResumeError, match="another study or scorer"):
        run_study(dataclasses.replace(cfg, threshold=0.5), tmp_path / "study", progress=False)
    assert len(list(csv.DictReader(open(out / "results.csv")))) == 3 * 4


def test_every_model_ablation_config_loads_and_has_a_table_row():
    from reranker.commands.model_ablations import TABLE, variant_configs

    variants = variant_configs()
    full = variants[0][2]
    assert {name for name, _, _ in variants} == set(TABLE)
    for name, _, cfg in variants[1:]:  # each overlay changes the model (or how its encoders read) only
        assert (cfg.model, cfg.encoders) != (full.model, full.encoders), name
        assert cfg.data == full.data and cfg.train == full.train, name
    base = variant_configs("configs/scorer/default.yaml")  # the same overlays on another base
    assert [n for n, _, _ in base] == [n for n, _, _ in variants] and base[0][2].model.d_model == 512
    assert all(cfg.model.d_model == (256 if n in ("wide", "previous_default") else 512) for n, _, cfg in base)


def test_plots_label_every_bar_with_its_rate_and_counts(tmp_path):
    """The bars carry their value and k/n, the title the candidate count; the model-ablations figure adds the
    test accuracy, which tells variants apart when their success rates are all equal."""
    from reranker.ablations import _plot, plot_accuracy_and_success

    cfg = StudyConfig("strategy", episodes=20, strategies=("first", "reranker"), n_values=(16,))
    table = [{"strategy": s, "checkpoint": "shipped", "n": 16, "episodes": 20, "successes": k, "rate": k / 20,
              "ci_low": wilson_interval(k, 20)[0], "ci_high": wilson_interval(k, 20)[1]}
             for s, k in (("first", 12), ("reranker", 19))]
    assert _plot(table, cfg, tmp_path / "s.png") == ["60% (12/20)", "95% (19/20)"]
    labels = plot_accuracy_and_success(["full", "s4_only"], [0.785, 0.661], [19, 19], [20, 20], tmp_path / "m.png",
                                       "model ablations")
    assert labels == ["78.5%", "66.1%", "95% (19/20)", "95% (19/20)"]
    assert (tmp_path / "s.png").stat().st_size > 0 and (tmp_path / "m.png").stat().st_size > 0
