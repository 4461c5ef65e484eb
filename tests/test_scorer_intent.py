"""Intent heads (``model.attributes.intent``, ``reranker.scorer.attributes.IntentHeads``): the instruction's intent
(task family, a push's direction) and the trajectory's, named apart, and their agreement through a gate of its own."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from reranker.errors import InvalidInputError
from reranker.scorer.attributes import AGREEMENT_FLOOR, IGNORE, IntentHeads, intent_loss, intent_name, intent_targets
from reranker.scorer.config import INTENTS, AttributeConfig, load_config
from reranker.scorer.data import SyntheticAlignmentDataset, collate

from .test_scorer_helpers import TINY


def test_intent_names_the_family_and_a_pushs_direction():
    assert intent_name({"task_family": "pick_up", "direction": "None"}) == "pick_up"
    assert intent_name({"task_family": "move_near"}) == "move_near"
    assert intent_name({"task_family": "push", "direction": "left"}) == "push_left"
    assert intent_name({"task_family": "push", "direction": "None"}) is None  # a push needs its direction
    assert intent_name({"task_family": "push"}) is None
    assert intent_name({}) is None
    assert set(INTENTS) == {"pick_up", "pick_place", "move_near", "push_left", "push_right", "push_forward",
                            "push_back"}


def test_intent_targets_teach_the_trajectory_head_only_from_achieved_instructions():
    cfg = AttributeConfig(enabled=True, intent=True)
    meta = [{"task_family": "push", "direction": "back"}, {"task_family": "pick_up"},
            {"task_family": "pick_place"}, {"task_family": "stack"}, {}]
    text, traj = intent_targets(meta, torch.tensor([1, 0, 1, 1, 1]), cfg)
    i = {v: k for k, v in enumerate(cfg.intents)}
    assert text.tolist() == [i["push_back"], i["pick_up"], i["pick_place"], IGNORE, IGNORE]
    assert traj.tolist() == [i["push_back"], IGNORE, i["pick_place"], IGNORE, IGNORE]  # label 0: not known
    # the loss reads only what has a target, and is 0 (not NaN) without any
    logits = torch.zeros(5, len(cfg.intents))
    aux = {"text_intent": logits, "trajectory_intent": logits}
    none = torch.full((5,), IGNORE)
    assert float(intent_loss(aux, (none, none))) == 0.0
    assert float(intent_loss(aux, (text, traj))) == pytest.approx(2 * torch.log(torch.tensor(7.0)).item(), rel=1e-6)


def test_intent_config_is_checked():
    with pytest.raises(InvalidInputError, match="intents"):
        AttributeConfig(enabled=True, intent=True, intents=("push_left", "push_left"))
    assert AttributeConfig().intent is False  # off unless asked for: the paper's model has no such heads


def test_agreement_is_log_one_when_both_name_one_intent_and_the_floor_when_they_differ():
    a, b = torch.full((1, 7), -30.0), torch.full((1, 7), -30.0)
    a[0, 3], b[0, 5] = 30.0, 30.0
    assert float(IntentHeads.agreement(a, a).abs().max()) < 1e-6
    assert float(IntentHeads.agreement(a, b)) == pytest.approx(torch.log(torch.tensor(AGREEMENT_FLOOR)).item())
    assert IntentHeads.agreement(a.expand(4, -1), b).shape == (4, 1)  # one instruction, N candidates


def test_trajectory_pooling_reads_only_valid_tokens():
    heads = IntentHeads(7, 16)
    g = torch.Generator().manual_seed(0)
    h = torch.randn(3, 5, 16, generator=g)
    mask = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
    ref = torch.cat([heads.trajectory_logits(h[i:i + 1, : int(mask[i].sum())], mask[i:i + 1, : int(mask[i].sum())])
                     for i in range(3)])
    garbage = h.masked_fill(~mask[..., None], 1e4)  # padding that would dominate a mean or a max if read
    torch.testing.assert_close(heads.trajectory_logits(garbage, mask), ref)


def _direction_task(n: int, g: torch.Generator, d: int = 16):
    """Instruction tokens with one of 4 direction words at a random place among noise words, trajectory
    tokens whose drift names a direction; the intent index of each (0-3). The words and drifts are fixed."""
    fixed = torch.Generator().manual_seed(123)
    words, drift = torch.randn(4, d, generator=fixed) * 2, torch.randn(4, d, generator=fixed)
    y_txt, y_trj = torch.randint(4, (n,), generator=g), torch.randint(4, (n,), generator=g)
    txt = torch.randn(n, 6, d, generator=g) * 0.5
    txt[torch.arange(n), torch.randint(6, (n,), generator=g)] += words[y_txt]
    steps = torch.arange(5, dtype=torch.float32)[None, :, None]
    trj = torch.randn(n, 5, d, generator=g) * 0.5 + steps * drift[y_trj][:, None] * 0.3
    return txt, trj, y_txt, y_trj


@pytest.mark.parametrize("shuffled", [False, True])
def test_intent_heads_learn_the_direction_and_a_label_shuffled_control_does_not(shuffled):
    """Trained on the two heads' cross-entropies, the agreement tells a matching instruction and trajectory from
    a mismatched one on fresh samples; with the trajectory head's targets shuffled it cannot."""
    g = torch.Generator().manual_seed(1)
    torch.manual_seed(1)
    heads = IntentHeads(4, 16)
    heads.reset(g)
    txt, trj, y_txt, y_trj = _direction_task(512, g)
    if shuffled:
        y_trj = y_trj[torch.randperm(len(y_trj), generator=g)]
    mask_t, mask_j = torch.ones(512, 6, dtype=torch.bool), torch.ones(512, 5, dtype=torch.bool)
    opt = torch.optim.Adam(heads.parameters(), lr=3e-3)
    for _ in range(150):
        loss = F.cross_entropy(heads.text_logits(txt, mask_t), y_txt) + F.cross_entropy(
            heads.trajectory_logits(trj, mask_j), y_trj)
        opt.zero_grad()
        loss.backward()
        opt.step()
    txt2, trj2, y_txt2, y_trj2 = _direction_task(400, torch.Generator().manual_seed(2))  # fresh samples
    with torch.no_grad():
        a = IntentHeads.agreement(heads.trajectory_logits(trj2, torch.ones(400, 5, dtype=torch.bool)),
                                  heads.text_logits(txt2, torch.ones(400, 6, dtype=torch.bool)))[:, 0]
    same = y_txt2 == y_trj2
    gap = float(a[same].mean() - a[~same].mean())
    if shuffled:
        assert abs(gap) < 0.5
    else:
        assert gap > 3.0  # log-probability units: matching pairs agree, mismatched ones are near the floor


def test_intent_gate_starts_at_zero_and_a_model_without_intent_has_no_such_heads():
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec

    from .test_scorer_fast import _cfg

    for intent in (False, True):
        cfg = _cfg(variant={"attributes": {"intent": intent}})
        ex = build_extractor(cfg)
        model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0).eval()
        assert (model.attributes.intent is not None) == intent
        if not intent:
            continue
        ds = SyntheticAlignmentDataset(4, seed=3, image_size=(64, 64))
        b = collate([ds[i] for i in range(4)], (64, 64))
        with torch.no_grad():
            logits, aux = model(*ex.model_inputs(b, "cpu"), with_aux=True)
        assert aux["text_intent"].shape == aux["trajectory_intent"].shape == (4, len(INTENTS))
        assert aux["intent_agreement"].shape == (4, 1) and (aux["intent_agreement"] <= 0).all()
        assert float(model.attributes.intent.gate(aux["intent_agreement"]).detach().abs().max()) == 0.0
        assert load_config(TINY).model.attributes.intent is False
