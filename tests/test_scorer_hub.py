"""Hugging Face conventions for the scorer, offline: save_pretrained -> a folder with a model card (YAML
metadata), from_pretrained(folder | model.safetensors | repo id in the local Hub cache), the same scores
after the round trip; a repo that is not cached fails with the command that fetches it, downloading nothing."""

import shutil

import numpy as np
import pytest
from huggingface_hub import ModelCard

from reranker.errors import CheckpointError


@pytest.fixture(scope="module")
def scorer_dir(tmp_path_factory):
    from reranker.scorer.checkpoint import embed_calibration
    from tests.test_lerobot_source import make_tiny_scorer

    d = make_tiny_scorer(tmp_path_factory.mktemp("tiny"))
    embed_calibration(d, {"temperature": 2.5})  # in the weights' metadata (covered by the digest) and calibration.json
    return d


def _inputs():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)  # tiny.yaml: 32 x 32
    x = np.zeros((3, 12, 8))
    x[..., :3] = [0.5, 0.0, 0.3] + rng.normal(0, 0.02, (3, 12, 3))
    x[..., 6] = 1.0  # identity quaternion (x, y, z, w)
    return image, "pick up the red block", x


def _hub_cache(root, repo_id, folder, commit="0123456789abcdef0123456789abcdef01234567"):
    """``folder`` laid out as huggingface_hub caches a downloaded repo:
    models--owner--name/{refs/main,snapshots/<commit>}."""
    repo = root / f"models--{repo_id.replace('/', '--')}"
    shutil.copytree(folder, repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    return root


def test_save_pretrained_writes_a_model_card_and_the_round_trip_scores_the_same(scorer_dir, tmp_path):
    from reranker.scorer.model import PMAPScorer

    image, text, x = _inputs()
    scorer = PMAPScorer.from_pretrained(scorer_dir)
    p = scorer.score(image, text, x)
    out = tmp_path / "saved"
    scorer.save_pretrained(out)
    assert {"model.safetensors", "config.json", "calibration.json", "README.md"} <= {f.name for f in out.iterdir()}
    meta = ModelCard.load(out / "README.md").data
    assert meta.library_name == "lerobot_policy_reranker" and meta.license == "apache-2.0"
    assert meta.pipeline_tag == "robotics" and {"pmap", "robotics"} <= set(meta.tags)
    assert "Reranker.from_pretrained" in (out / "README.md").read_text()  # how to load it
    np.testing.assert_allclose(PMAPScorer.from_pretrained(out).score(image, text, x), p, rtol=0, atol=1e-6)
    # the model.safetensors file itself works too (its folder, with the calibration beside it)
    np.testing.assert_allclose(PMAPScorer.from_pretrained(out / "model.safetensors").score(image, text, x), p,
                               atol=1e-6)


def test_from_pretrained_reads_a_repo_id_from_the_local_hub_cache(scorer_dir, tmp_path):
    from reranker.decision import Reranker
    from reranker.scorer.model import PMAPScorer

    cache = _hub_cache(tmp_path / "hub", "local/tiny-pmap", scorer_dir)
    image, text, x = _inputs()
    p = PMAPScorer.from_pretrained(scorer_dir).score(image, text, x)
    np.testing.assert_allclose(PMAPScorer.from_pretrained("local/tiny-pmap", cache_dir=cache).score(image, text, x),
                               p, atol=1e-6)
    rr = Reranker.from_pretrained("local/tiny-pmap", cache_dir=cache)
    assert rr.temperature == 2.5 and rr.config.temperature is None  # the calibration travels with the checkpoint
    assert rr._scorer_path.parent.parent.name == "models--local--tiny-pmap"


def test_what_is_not_a_checkpoint_says_what_to_pass(scorer_dir, tmp_path):
    from reranker.decision import Reranker

    with pytest.raises(CheckpointError, match=r"not in the local Hub cache .*`hf download someone/pmap`"):
        Reranker.from_pretrained("someone/pmap", cache_dir=tmp_path / "empty")
    (tmp_path / "run" / "best").mkdir(parents=True)
    shutil.copy(scorer_dir / "model.safetensors", tmp_path / "run" / "best")
    with pytest.raises(CheckpointError, match=r"has no model.safetensors; .* inside it that do: \[.*best'\]"):
        Reranker.from_pretrained(tmp_path / "run")
    with pytest.raises(CheckpointError, match=r"is a file; pass the folder that holds model.safetensors \(.* does\)"):
        Reranker.from_pretrained(scorer_dir / "config.json")
    with pytest.raises(CheckpointError, match="reranker build-model"):
        Reranker.from_pretrained(tmp_path / "nowhere" / "ckpt")
