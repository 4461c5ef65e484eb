"""PMAP model: shapes, masks/padding, shared-context (batched vs one-by-one) scoring, attention, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from reranker.errors import InvalidInputError, InvalidTrajectoryError
from reranker.scorer.config import TCI_ORDERINGS, MTFConfig, TCIConfig, load_config
from reranker.scorer.data import SyntheticAlignmentDataset, collate
from reranker.scorer.layers import attend, attention_ref
from reranker.scorer.model import PMAPModel, PMAPScorer, build_extractor, feature_spec
from reranker.scorer.mtf import pad_to_segments

from .test_scorer_helpers import TINY

ABLATIONS = [
    ("trj-img/txt-it", True, True, True), ("trj-img/txt-it", True, True, False), ("trj-img/txt-it", True, False, True),
    ("trj-img/txt-it", True, False, False), ("trj-img/txt-it", False, True, True),
    ("txt-img/trj-it", True, True, True), ("trj-txt/img-it", True, True, True),
]


def _cfg(ordering="trj-img/txt-it", it=True, s4=True, trm=True):
    cfg = load_config(TINY)
    m = dataclasses.replace(cfg.model, dropout=0.0, tci=TCIConfig(ordering=ordering, traj_image_cross_attention=it),
                            mtf=dataclasses.replace(cfg.model.mtf, use_s4=s4, use_transformer=trm))
    return dataclasses.replace(cfg, model=m)


def _scorer(cfg, seed=0) -> PMAPScorer:
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=seed)
    with torch.no_grad():  # make the output depend visibly on the input
        for p in model.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
    return PMAPScorer(model, ex)


@pytest.fixture(scope="module")
def data():
    return SyntheticAlignmentDataset(12, seed=3, image_size=(32, 32), T_range=(10, 40))


@pytest.mark.parametrize("ordering,it,s4,trm", ABLATIONS)
def test_batched_equals_one_by_one_and_padding_is_invisible(data, ordering, it, s4, trm) -> None:
    scorer = _scorer(_cfg(ordering, it, s4, trm))
    cands = [data[i].trajectory for i in range(8)]  # T from 10 to 40: padded together
    p_all = scorer.score(data[0].image, data[0].instruction, cands)
    p_one = np.array([scorer.score(data[0].image, data[0].instruction, [c])[0] for c in cands])
    assert p_all.shape == (8,) and np.all((p_all > 0) & (p_all < 1))
    np.testing.assert_allclose(p_all, p_one, atol=2e-6)
    assert p_all.std() > 1e-4  # the score does depend on the trajectory


def test_padding_values_are_never_read(data) -> None:
    scorer = _scorer(_cfg())
    model = scorer.model
    b = collate([data[i] for i in range(6)], (32, 32))
    txt, txt_mask = scorer.extractor.text(b.instructions)
    with torch.no_grad():
        ref = model(b.images, txt, txt_mask, b.trajectories, b.lengths)
        x = b.trajectories.clone()
        x[~b.mask] = 1e3  # garbage after each length
        longer = torch.cat([x, torch.full((6, 9, 8), -7.0)], 1)  # and a longer batch
        out = model(b.images, txt, txt_mask, longer, b.lengths)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)


def test_training_forward_equals_shared_context_scoring(data) -> None:
    scorer = _scorer(_cfg())
    b = collate([data[i] for i in range(5)], (32, 32))
    txt, txt_mask = scorer.extractor.text([data[0].instruction] * 5)
    with torch.no_grad():
        logits = scorer.model(b.images[:1].expand(5, -1, -1, -1), txt, txt_mask, b.trajectories, b.lengths)
    p = scorer.score(data[0].image, data[0].instruction, [data[i].trajectory for i in range(5)])
    np.testing.assert_allclose(torch.softmax(logits, -1)[:, 1].numpy(), p, atol=2e-6)


def test_context_is_reused(data) -> None:
    """One context serves several candidate sets, each scored as the training forward scores it (an independent
    path: the full model on the expanded image and text), and another instruction's context scores otherwise."""
    scorer = _scorer(_cfg())
    ctx = scorer.context(data[0].image, data[0].instruction)
    b = collate([data[0]], (32, 32))
    for subset in ([1, 2], [3], [4, 2, 1]):
        got = scorer.score_with_context(ctx, [data[i].trajectory for i in subset])
        trj = collate([data[i] for i in subset], (32, 32))
        txt, txt_mask = scorer.extractor.text([data[0].instruction] * len(subset))
        with torch.no_grad():
            logits = scorer.model(b.images.expand(len(subset), -1, -1, -1), txt, txt_mask, trj.trajectories,
                                  trj.lengths)
        np.testing.assert_allclose(got, torch.softmax(logits, -1)[:, 1].numpy(), atol=2e-6)
    other = scorer.score_with_context(scorer.context(data[0].image, data[5].instruction), [data[1].trajectory])
    assert abs(other[0] - scorer.score_with_context(ctx, [data[1].trajectory])[0]) > 1e-5


def test_shapes_and_token_counts(data) -> None:
    cfg = _cfg()
    scorer = _scorer(cfg)
    b = collate([data[i] for i in range(4)], (32, 32))
    txt, txt_mask = scorer.extractor.text(b.instructions)
    with torch.no_grad():
        ctx = scorer.model.encode_context(b.images, txt, txt_mask)
        assert ctx.h_img.shape == (4, 64, cfg.model.d_model)  # (32/4)^2 CNN grid tokens
        h_trj, seg_mask = scorer.model.mtf(b.trajectories, b.lengths)
        S = -(-int(b.lengths.max()) // cfg.model.mtf.segment_length)
        assert h_trj.shape == (4, S, cfg.model.d_model) and seg_mask.shape == (4, S)
        assert scorer.model(b.images, txt, txt_mask, b.trajectories, b.lengths).shape == (4, 2)


def test_segments_edge_pad_partial_windows() -> None:
    x = torch.arange(2 * 5 * 8, dtype=torch.float32).view(2, 5, 8)
    out, seg_mask = pad_to_segments(x, torch.tensor([5, 3]), L=4)
    assert out.shape == (2, 8, 8) and seg_mask.tolist() == [[True, True], [True, False]]
    assert torch.equal(out[0, 5:], x[0, 4].expand(3, 8)) and torch.equal(out[1, 3:], x[1, 2].expand(5, 8))


@pytest.mark.parametrize("Bq,Bk", [(3, 3), (3, 1), (1, 3)])
def test_fast_attention_matches_reference_with_broadcast(Bq, Bk) -> None:
    g = torch.Generator().manual_seed(0)
    q, k, v = torch.randn(Bq, 2, 5, 4, generator=g), torch.randn(Bk, 2, 7, 4, generator=g), torch.randn(Bk, 2, 7, 4,
                                                                                                        generator=g)
    mask = torch.rand(Bk, 7, generator=g) > 0.3
    mask[:, 0] = True
    B = max(Bq, Bk)
    ref = attention_ref(q.expand(B, -1, -1, -1), k.expand(B, -1, -1, -1), v.expand(B, -1, -1, -1), mask.expand(B, -1))
    torch.testing.assert_close(attend(q, k, v, mask), ref, atol=1e-6, rtol=1e-5)


def test_bad_input_is_refused_clearly(data) -> None:
    scorer = _scorer(_cfg())
    img, text, traj = data[0].image, data[0].instruction, data[0].trajectory
    with pytest.raises(InvalidTrajectoryError, match=r"shape \(T, 8\)"):
        scorer.score(img, text, [traj[:, :7]])
    bad = traj.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InvalidTrajectoryError, match="non-finite"):
        scorer.score(img, text, [bad])
    with pytest.raises(InvalidTrajectoryError, match="empty"):
        scorer.score(img, text, [])
    with pytest.raises(InvalidInputError, match="32x32"):
        scorer.score(np.zeros((48, 32, 3), np.uint8), text, [traj])
    with pytest.raises(InvalidInputError, match="uint8"):
        scorer.score(img.astype(np.float32), text, [traj])
    with pytest.raises(InvalidInputError, match="instruction"):
        scorer.score(img, "  ", [traj])
    with pytest.raises(InvalidInputError):
        collate([], (32, 32))


def test_every_ordering_is_a_config_value() -> None:
    for o in TCI_ORDERINGS:
        TCIConfig(ordering=o)
    with pytest.raises(InvalidInputError, match="ordering"):
        TCIConfig(ordering="img-first")
    with pytest.raises(InvalidInputError):
        MTFConfig(segment_length=0)


def test_model_score_accepts_a_mask(data) -> None:
    scorer = _scorer(_cfg())
    b = collate([data[i] for i in range(3)], (32, 32))
    txt, txt_mask = scorer.extractor.text([data[0].instruction])
    with torch.no_grad():
        p_len = scorer.model.score(b.images[:1], txt, txt_mask, b.trajectories, b.lengths)
        p_mask = scorer.model.score(b.images[:1], txt, txt_mask, b.trajectories, b.mask)
        torch.testing.assert_close(p_len, p_mask)
        with pytest.raises(InvalidInputError, match="batch 1"):
            scorer.model.score(b.images, txt.expand(3, -1, -1), txt_mask.expand(3, -1), b.trajectories, b.mask)
        with pytest.raises(InvalidInputError, match=r"\(N, T_max, 8\)"):
            scorer.model.score(b.images[:1], txt, txt_mask, b.trajectories[..., :7], b.lengths)


def test_benchmark_runs_on_the_tiny_config() -> None:
    from reranker.scorer.bench import NS, bench_config

    rows = bench_config(load_config(TINY), repeats=1)
    assert [r["N"] for r in rows] == list(NS) and all(r["ms"] > 0 and r["gflop"] > 0 for r in rows)
    assert rows[-1]["gflop"] > rows[0]["gflop"] * 32  # FLOPs grow with N: nothing per-candidate is shared by mistake


def test_workspace_channels_measure_depth_below_the_table_and_distance_beyond_the_reach(data) -> None:
    """``model.mtf.workspace``: per waypoint, (table_z - z)+ and (|xy| - reach)+ in units of scale_m, 0 inside; the
    option adds exactly these two MTF input channels, and a path that leaves the workspace scores differently from
    the same path inside it only when the option is on."""
    from reranker.scorer.config import WorkspaceConfig
    from reranker.scorer.model import workspace_channels

    ws = WorkspaceConfig(enabled=True, table_z_m=0.0, reach_m=0.8, scale_m=0.02)
    x = torch.zeros(1, 4, 8)
    x[0, :, :3] = torch.tensor([[0.3, 0.4, 0.10], [0.6, 0.8, -0.03], [0.0, 0.79, 0.0], [-0.9, 0.0, 0.2]])
    ch = workspace_channels(x, ws)
    torch.testing.assert_close(ch[0], torch.tensor([[0.0, 0.0], [1.5, 10.0], [0.0, 0.0], [0.0, 5.0]]))
    with pytest.raises(InvalidInputError, match="reach_m"):
        WorkspaceConfig(enabled=True, reach_m=0.0)

    base = _cfg()
    on = dataclasses.replace(base, model=dataclasses.replace(
        base.model, mtf=dataclasses.replace(base.model.mtf, workspace=WorkspaceConfig(enabled=True, reach_m=0.5))))
    assert on.model.mtf.n_channels == base.model.mtf.n_channels + 2 == 10
    s = data[0]
    path = np.asarray(s.trajectory, dtype=np.float64).copy()
    path[len(path) // 2, 2] = -0.04  # one waypoint 4 cm through the table
    for cfg in (base, on):
        scorer = _scorer(cfg)
        seen: list[torch.Tensor] = []
        hook = scorer.model.mtf.register_forward_pre_hook(
            lambda _m, args, seen=seen: seen.append(args[0].detach().clone()))
        scorer.score(s.image, s.instruction, [path])
        hook.remove()
        x_mtf = seen[0][0, : len(path)]  # (T, channels) what MTF was given
        x_raw = torch.as_tensor(path, dtype=torch.float32)
        model = scorer.model
        torch.testing.assert_close(x_mtf[:, :8], (x_raw - model.traj_mean) / model.traj_std)
        if cfg is on:
            torch.testing.assert_close(x_mtf[:, 8:], workspace_channels(x_raw[None], on.model.mtf.workspace)[0])
            assert float(x_mtf[len(path) // 2, 8]) == pytest.approx(0.04 / 0.02)
        else:
            assert x_mtf.shape[1] == 8
