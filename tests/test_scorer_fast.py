"""The scorer's fast paths against the reference (``reranker.scorer.fast``): the inference graph of
``PMAPModel.score_candidates`` (attribute heads on the keyframe glimpse only) against the training graph's
logits (all K glimpses), and the ONNX Runtime graph against eager PyTorch, on tiny models the tests build
(glimpses and attribute heads on, the attribute gate given non-zero weights so that it matters)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reranker.scorer.config import load_config
from reranker.scorer.data import SYNTHETIC_CAMERA, SyntheticAlignmentDataset
from reranker.scorer.fast import BACKENDS, pad_steps, resolve_backend
from reranker.scorer.model import PMAPModel, PMAPScorer, build_extractor, feature_spec

from .test_scorer_helpers import TINY

CONTACT_PIXELS = {"glimpse": {"keyframes": ["contact", "release", "end"]},
                  "attributes": {"keyframe": "contact", "glimpse_colour": "pixels"}}  # a push-aware, per-pixel variant
INTENT = {"attributes": {"intent": True}}  # the intent heads, their own gate beside the attributes'
# the workspace channels, with a table top and a reach that the synthetic paths cross (z 0.02-0.4 m, r 0.3-0.7 m)
WORKSPACE = {"mtf": {"workspace": {"enabled": True, "table_z_m": 0.15, "reach_m": 0.5}}}


def _cfg(ordering: str = "trj-img/txt-it", attributes: bool = True, variant: dict | None = None):
    cam = SYNTHETIC_CAMERA
    glimpse = {"enabled": True, "source_size": [64, 64], "crop_frac": 0.16, "patch_px": 12, "channels": [16, 32],
               "camera": {"pos": list(cam.pos), "target": list(cam.target), "fovy_deg": cam.fovy_deg,
                          "up": list(cam.up)}}
    over = {"model": {"glimpse": glimpse, "attributes": {"enabled": attributes}, "tci": {"ordering": ordering}},
            "encoders": {"image_size": [32, 32]}}
    return load_config(TINY, _merge(over, variant) if variant else over)


def _merge(over: dict, variant: dict) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in over.items()}
    for k, v in variant.items():
        out["model"][k] = {**out["model"].get(k, {}), **v}
    return out


def _scorer(cfg, backend: str, seed: int = 0) -> PMAPScorer:
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=seed)
    if model.attributes is not None:  # the gate starts at zero; give it weight so that the heads count
        g = torch.Generator().manual_seed(seed + 1)
        with torch.no_grad():
            model.attributes.gate.weight.copy_(torch.randn(2, 2, generator=g))
            model.attributes.gate.bias.copy_(torch.randn(2, generator=g))
            if model.attributes.intent is not None:
                model.attributes.intent.gate.weight.copy_(torch.randn(2, 1, generator=g))
                model.attributes.intent.gate.bias.copy_(torch.randn(2, generator=g))
    return PMAPScorer(model, ex, backend=backend)


def _decision(seed: int, n: int):
    """An image, an instruction and n candidates of random lengths (T_max not a multiple of L)."""
    ds = SyntheticAlignmentDataset(max(n, 2), seed=seed, image_size=(64, 64))
    rng = np.random.default_rng(seed)
    cands = [ds[i].trajectory[: int(rng.integers(5, len(ds[i].trajectory) + 1))] for i in range(n)]
    return ds[0].image, ds[0].instruction, cands


def test_inference_graph_equals_the_training_graph():
    """``score_candidates`` (keyframe-only attribute heads) gives the logits of ``_logits`` (all K heads, as
    training computes them), and the gate really moves the logits (so the heads are exercised)."""
    for variant in (None, CONTACT_PIXELS, INTENT, WORKSPACE):
        _inference_equals_training(_scorer(_cfg(variant=variant), "eager"))


def _inference_equals_training(scorer) -> None:
    model = scorer.model
    image, text, cands = _decision(3, 7)
    ctx = scorer.context(image, text)
    from reranker.scorer.data import pad_trajectories
    from reranker.trajectory import as_batch

    x, lengths = pad_trajectories(as_batch(cands))
    with torch.no_grad():
        fast = model.score_candidates(ctx, x, lengths)
        ref, aux = model._logits(ctx, x, lengths)
    torch.testing.assert_close(fast, ref, atol=1e-5, rtol=0)
    assert float(model.attributes.gate(aux["agreement"]).detach().abs().max()) > 1e-2
    if model.attributes.intent is not None:
        assert float(model.attributes.intent.gate(aux["intent_agreement"]).detach().abs().max()) > 1e-2


@pytest.mark.parametrize("ordering, attributes, variant", [("trj-img/txt-it", True, None),
                                                           ("txt-img/trj-it", False, None),
                                                           ("trj-txt/img-it", True, None),
                                                           ("trj-img/txt-it", True, CONTACT_PIXELS),
                                                           ("trj-img/txt-it", True, INTENT),
                                                           ("trj-img/txt-it", True, WORKSPACE)])
def test_onnx_graph_matches_eager(ordering, attributes, variant):
    """ONNX Runtime's graphs give eager PyTorch's probabilities for N = 1, 5 and 9 candidates of mixed
    lengths, two instructions (different token counts) and two images, through one graph per S: the whole
    decision's (``score``: ``OnnxDecisionGraph``) and the per-candidate branch's against a context computed
    eagerly (``score_with_context``: ``OnnxCandidateGraph``)."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    cfg = _cfg(ordering, attributes, variant)
    fast, ref = _scorer(cfg, "onnx"), _scorer(cfg, "eager")
    assert fast.backend == "onnx" and ref.backend == "eager"
    for seed, n in ((11, 1), (12, 5), (13, 9)):
        image, text, cands = _decision(seed, n)
        for instruction in (text, text + " and then stop there"):
            p_ref = ref.score(image, instruction, cands)
            np.testing.assert_allclose(fast.score(image, instruction, cands), p_ref, atol=1e-5, rtol=0)
            ctx = fast.context(image, instruction)
            np.testing.assert_allclose(fast.score_with_context(ctx, cands), p_ref, atol=1e-5, rtol=0)
    for graphs in (fast._decision._graphs, fast._graph._graphs):
        assert graphs and all(g is not None for g in graphs.values())  # none fell back to eager
    # new weights (a different seed's, loaded in place): new graphs, not the stale ones
    other = _scorer(cfg, "eager", seed=5)
    fast.model.load_state_dict(other.model.state_dict())
    image, text, cands = _decision(14, 4)
    p_other = other.score(image, text, cands)
    assert np.abs(p_other - ref.score(image, text, cands)).max() > 1e-3  # the new weights do change p
    np.testing.assert_allclose(fast.score(image, text, cands), p_other, atol=1e-5, rtol=0)
    np.testing.assert_allclose(fast.score_with_context(fast.context(image, text), cands), p_other, atol=1e-5, rtol=0)


def test_prepared_score_runs_on_another_thread_without_torch():
    """``prepare_score`` validates now and returns the run; the run, on another thread, gives ``score``'s
    probabilities, and bad input is refused by ``prepare_score`` itself (on the caller's thread)."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    from concurrent.futures import ThreadPoolExecutor

    from reranker.errors import InvalidInputError

    fast = _scorer(_cfg(variant=INTENT), "onnx")
    image, text, cands = _decision(15, 6)
    run = fast.prepare_score(image, text, cands)
    with ThreadPoolExecutor(1) as pool:
        p = pool.submit(run).result()
    assert p.dtype == np.float32 and p.shape == (6,)
    np.testing.assert_allclose(p, _scorer(_cfg(variant=INTENT), "eager").score(image, text, cands), atol=1e-5, rtol=0)
    with pytest.raises(InvalidInputError, match="instruction"):
        fast.prepare_score(image, "   ", cands)
    with pytest.raises(InvalidInputError, match="image"):
        fast.prepare_score(image[:10], text, cands)


def test_long_trajectories_use_the_eager_branch():
    """Beyond ``toeplitz_max_len`` the S4 convolves by FFT, which has no ONNX export: the ONNX backend hands
    those decisions to the eager branch (same probabilities, no graph built)."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    cfg = _cfg()
    fast, ref = _scorer(cfg, "onnx"), _scorer(cfg, "eager")
    image, text, cands = _decision(21, 3)
    T = cfg.model.mtf.s4.toeplitz_max_len + 10
    long = [np.concatenate([c, np.repeat(c[-1:], T - len(c), 0)]) for c in cands]
    np.testing.assert_allclose(fast.score(image, text, long), ref.score(image, text, long), atol=1e-6, rtol=0)
    assert not fast._graph._graphs and not fast._decision._graphs


def test_backend_names_and_padding():
    assert resolve_backend("eager") == "eager"
    assert resolve_backend("auto") in BACKENDS
    with pytest.raises(ValueError, match="backend must be one of"):
        resolve_backend("tensorrt")
    x = torch.arange(2 * 3 * 2, dtype=torch.float32).view(2, 3, 2)
    y = pad_steps(x, 5)
    assert y.shape == (2, 5, 2) and torch.equal(y[:, :3], x) and torch.equal(y[:, 3], x[:, 2])
    assert torch.equal(pad_steps(x, 3), x)
