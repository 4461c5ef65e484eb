"""Encoders: the DINOv2 and sentence-transformers (Stella) loading paths on tiny models built here, the
MiniLM default, and the feature cache (hits, misses, invalidation when the encoder changes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reranker.errors import InvalidInputError
from reranker.scorer.config import EncoderConfig
from reranker.scorer.encoders import (
    DINOv2ImageEncoder,
    FeatureCache,
    FeatureExtractor,
    HashTextEncoder,
    SentenceTransformerTextEncoder,
    build_text_encoder,
    resolve_model_dir,
)

from .test_scorer_helpers import ROOT  # noqa: F401  (sets HF_HUB_OFFLINE)


def _tiny_dinov2(path, seed=0):
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(seed)  # test-local model construction
    cfg = Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                       patch_size=14, image_size=56)
    Dinov2Model(cfg).save_pretrained(path)
    return path


def _tiny_sentence_transformer(path):
    from sentence_transformers import SentenceTransformer, models
    from transformers import BertConfig, BertModel, BertTokenizerFast

    words = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", "pick", "up", "the", "red", "blue", "block", "put", "in"]
    raw = path / "raw"
    raw.mkdir(parents=True)
    (raw / "vocab.txt").write_text("\n".join(words) + "\n")
    BertTokenizerFast(vocab_file=str(raw / "vocab.txt")).save_pretrained(raw)
    torch.manual_seed(0)
    BertModel(BertConfig(vocab_size=len(words), hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                         intermediate_size=32, max_position_embeddings=32)).save_pretrained(raw)
    tr = models.Transformer(str(raw), max_seq_length=16)
    st = SentenceTransformer(modules=[tr, models.Pooling(tr.get_word_embedding_dimension())], device="cpu")
    st.save(str(path / "st"))
    return path / "st"


def test_dinov2_patch_tokens_from_a_local_directory(tmp_path) -> None:
    enc = DINOv2ImageEncoder(_tiny_dinov2(tmp_path / "dino"), image_size=(56, 56))
    imgs = torch.randint(0, 256, (2, 56, 56, 3), dtype=torch.uint8)
    out = enc.encode(imgs)
    assert enc.num_tokens == 16 and out.shape == (2, 16, 32)  # (56/14)^2 patch tokens, no [CLS]
    assert enc.name.startswith("dinov2:dino:")


def test_stella_path_loads_a_local_sentence_transformer(tmp_path) -> None:
    path = _tiny_sentence_transformer(tmp_path)
    enc = SentenceTransformerTextEncoder(path, max_tokens=8, kind="stella")
    out = enc.encode(["pick up the red block", "put the blue block in"])
    assert enc.dim == 16 and out[0].shape == (7, 16) and out[1].shape[1] == 16  # [CLS] 5 words [SEP]
    cfg = EncoderConfig(text="sentence-transformers", text_path=str(path))
    assert build_text_encoder(cfg).dim == 16


def test_missing_model_is_not_downloaded() -> None:
    with pytest.raises(InvalidInputError, match="nothing is downloaded"):
        resolve_model_dir("nobody/no-such-model-xyz")


def test_minilm_default_is_real_and_offline() -> None:
    enc = build_text_encoder(EncoderConfig())
    a, b, c = enc.encode(["pick up the red block", "pick up the blue block", "the weather is nice today"])
    assert enc.dim == 384 and a.shape == (7, 384)

    def sim(u, v):
        return torch.cosine_similarity(u.mean(0), v.mean(0), dim=0)

    assert sim(a, b) > sim(a, c) + 0.2  # pretrained weights: related instructions are closer


def test_cache_hits_and_invalidation(tmp_path) -> None:
    cache = FeatureCache(tmp_path / "cache")
    calls = []

    def compute(idx):
        calls.append(list(idx))
        return [torch.full((2, 3), float(i)) for i in idx]

    out = cache.get_many("enc-a", [b"x", b"y", b"x"], compute)
    assert calls == [[0, 1]] and torch.equal(out[2], out[0])
    fresh = FeatureCache(tmp_path / "cache")  # a new process: served from disk
    fresh.get_many("enc-a", [b"x", b"y"], compute)
    assert calls == [[0, 1]] and fresh.hits == 2
    fresh.get_many("enc-b", [b"x"], compute)  # another encoder never reuses enc-a's features
    assert calls == [[0, 1], [0]]


def test_changed_encoder_weights_change_its_name(tmp_path) -> None:
    a = DINOv2ImageEncoder(_tiny_dinov2(tmp_path / "d"), image_size=(56, 56)).name
    _tiny_dinov2(tmp_path / "d", seed=1)  # same architecture, new weights in place
    b = DINOv2ImageEncoder(tmp_path / "d", image_size=(56, 56)).name
    assert a != b


def test_extractor_caches_frozen_image_features(tmp_path) -> None:
    enc = DINOv2ImageEncoder(_tiny_dinov2(tmp_path / "d"), image_size=(56, 56))
    ex = FeatureExtractor(HashTextEncoder(8, 16), enc, FeatureCache(tmp_path / "c"))
    imgs = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (3, 56, 56, 3), dtype=np.uint8))
    f1 = ex.image(imgs)
    f2 = ex.image(imgs)
    assert f1.shape == (3, 16, 32) and torch.equal(f1, f2) and ex.cache.hits == 3
    tokens, mask = ex.text(["pick up the red block", "go"])
    assert tokens.shape == (2, 6, 8) and mask.sum(1).tolist() == [6, 2]
