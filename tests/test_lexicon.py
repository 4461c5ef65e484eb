"""The object lexicon (``reranker.scorer.lexicon``): the rewrite, its validation, the shipped entries against the
catalogue, and that the scorer reads instructions through it in training and inference alike."""

import numpy as np
import pytest
import torch

from envs.tabletop.catalogue import CATALOGUE
from reranker.errors import InvalidInputError
from reranker.scorer.config import load_config, read_overlay
from reranker.scorer.lexicon import apply_lexicon, check_lexicon
from reranker.scorer.model import PMAPModel, PMAPScorer, build_extractor, feature_spec

LEX = {"7up can": "green 7up can", "apple": "red apple", "can": "metal can"}


def test_names_are_rewritten_as_their_phrases() -> None:
    assert apply_lexicon("put the 7up can in the bowl", LEX) == "put the green 7up can in the bowl"
    assert apply_lexicon("Pick up the 7UP  Can.", LEX) == "Pick up the green 7up can."  # case, spaces
    assert apply_lexicon("move the apple near the 7up can", LEX) == "move the red apple near the green 7up can"
    # the longest name first: "7up can" is not read as "7up" + the name "can"
    assert apply_lexicon("the can", LEX) == "the metal can"
    assert apply_lexicon("pick up the 7up can", {"can": "metal can"}) == "pick up the 7up metal can"


def test_only_whole_words_and_the_rewrite_is_idempotent() -> None:
    for text in ("pick up the pineapple", "the apples", "a canister", "the scan"):
        assert apply_lexicon(text, LEX) == text
    once = apply_lexicon("put the 7up can and the apple on the can", LEX)
    assert apply_lexicon(once, LEX) == once
    assert apply_lexicon("the green 7up can", LEX) == "the green 7up can"  # already written as its phrase
    assert apply_lexicon("anything", {}) == "anything"


@pytest.mark.parametrize("bad,match", [
    (["7up can"], "mapping"),
    ({"7up can": "green can"}, "must contain the name"),
    ({"7up can": ""}, "non-empty"),
    ({"": "x"}, "non-empty"),
    ({"7up can": 3}, "strings"),
    ({"Apple": "red Apple", "apple": "red apple"}, "twice"),
    ({"apple": "red apple " * 40}, "1 to 200"),
])
def test_bad_lexicons_are_refused_with_what_is_valid(bad, match) -> None:
    with pytest.raises(InvalidInputError, match=match):
        check_lexicon(bad)
    with pytest.raises(InvalidInputError, match="encoders.lexicon"):
        load_config("configs/scorer/tiny.yaml", {"encoders": {"lexicon": bad}})


def test_the_shipped_lexicon_says_the_colour_of_every_catalogue_object() -> None:
    lex = load_config("configs/scorer/shipped.yaml").encoders.lexicon
    names = {o.name for o in CATALOGUE}
    assert set(lex) <= names, f"lexicon names outside the catalogue: {set(lex) - names}"
    for o in CATALOGUE:
        written = apply_lexicon(f"pick up the {o.name}", lex)
        assert o.colour in written.split(), f"{o.name!r} is read as {written!r}, without its colour {o.colour!r}"
        assert o.name in written
    # the ablation overlay replaces the lexicon whole (a mapping is not merged key by key)
    cfg = load_config("configs/scorer/shipped.yaml", read_overlay("configs/scorer/ablations/no_lexicon.yaml"))
    assert cfg.encoders.lexicon == {}


def test_the_scorer_reads_instructions_through_its_lexicon(tmp_path) -> None:
    cfg = load_config("configs/scorer/tiny.yaml", {"encoders": {"lexicon": {"7up can": "green 7up can"}}})
    ex = build_extractor(cfg)
    plain = build_extractor(load_config("configs/scorer/tiny.yaml"))
    a, _ = ex.text(["pick up the 7up can"])
    b, _ = plain.text(["pick up the green 7up can"])
    c, _ = plain.text(["pick up the 7up can"])
    assert torch.equal(a, b)
    assert not (a.shape == c.shape and torch.equal(a, c))

    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0)
    scorer = PMAPScorer(model, ex)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)
    cands = [np.concatenate([rng.normal(0.4, 0.05, (20, 3)), np.tile([0, 0, 0, 1.0], (20, 1)), np.zeros((20, 1))], 1)
             for _ in range(4)]
    p = scorer.score(image, "pick up the 7up can", cands)
    np.testing.assert_allclose(p, scorer.score(image, "pick up the green 7up can", cands))
    assert scorer.lexicon == {"7up can": "green 7up can"}

    # a new object without retraining; saved with the weights
    before = scorer.score(image, "pick up the sprite can", cands)
    scorer.extend_lexicon({"sprite can": "green sprite can"})
    np.testing.assert_allclose(scorer.score(image, "pick up the sprite can", cands),
                               scorer.score(image, "pick up the green sprite can", cands))
    assert not np.allclose(before, scorer.score(image, "pick up the sprite can", cands))
    scorer.save_pretrained(tmp_path / "ckpt")
    again = PMAPScorer.from_checkpoint(tmp_path / "ckpt")
    assert again.lexicon == {"7up can": "green 7up can", "sprite can": "green sprite can"}
    np.testing.assert_allclose(again.score(image, "pick up the sprite can", cands),
                               scorer.score(image, "pick up the sprite can", cands), atol=1e-6)
    with pytest.raises(InvalidInputError, match="extend_lexicon"):
        scorer.extend_lexicon({"sprite can": "green can"})


def test_a_reranker_reads_through_its_extended_lexicon_and_a_worker_refuses_it(tiny_checkpoint) -> None:
    from reranker.decision import Reranker, SelectConfig

    rr = Reranker.from_pretrained(tiny_checkpoint, config=SelectConfig(threshold=0.0))
    try:
        rr.extend_lexicon({"sprite can": "green sprite can"})
        assert rr.scorer.lexicon["sprite can"] == "green sprite can"
        with pytest.raises(InvalidInputError, match="extend_lexicon"):
            rr._worker_checkpoint()
    finally:
        rr.close()
