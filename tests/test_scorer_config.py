"""Configs: the default YAML is the paper's Table 1; ablations are config values; bad configs are refused."""

from __future__ import annotations

import dataclasses

import pytest

from reranker.errors import InvalidInputError, UnknownNameError
from reranker.scorer.config import ScorerConfig, load_config, parse_override, read_overlay, to_dict

from .test_scorer_helpers import CONFIGS


def test_default_yaml_is_the_paper_setting_and_the_dataclass_default() -> None:
    cfg = load_config(CONFIGS / "default.yaml")
    default = to_dict(ScorerConfig())
    assert {k: v for k, v in to_dict(cfg).items() if k != "data"} == {k: v for k, v in default.items() if k != "data"}
    assert (cfg.model.mtf.n_layers, cfg.model.mtf.s4.n_blocks, cfg.model.d_model) == (2, 4, 512)  # M, N, d'
    t = cfg.train
    assert (t.lr, t.betas, t.batch_size, t.epochs) == (1e-5, (0.9, 0.98), 64, 50)


@pytest.mark.parametrize("name,check", [
    ("mtf_s4_only", lambda c: c.model.mtf.use_s4 and not c.model.mtf.use_transformer),
    ("mtf_transformer_only", lambda c: not c.model.mtf.use_s4 and c.model.mtf.use_transformer),
    ("mtf_fc", lambda c: not c.model.mtf.use_s4 and not c.model.mtf.use_transformer),
    ("tci_no_traj_image", lambda c: not c.model.tci.traj_image_cross_attention),
    ("order_txt_img", lambda c: c.model.tci.ordering == "txt-img/trj-it"),
    ("order_trj_txt", lambda c: c.model.tci.ordering == "trj-txt/img-it"),
    ("no_glimpse", lambda c: not c.model.glimpse.enabled and not c.model.attributes.enabled),
    ("no_attributes", lambda c: not c.model.attributes.enabled),
    ("no_colour_invariant", lambda c: not c.model.attributes.colour_invariant),
    ("no_lexicon", lambda c: c.encoders.lexicon == {}),
    ("learned_text_colour", lambda c: c.model.attributes.text_colour == "learned"),
    ("learned_text_category", lambda c: c.model.attributes.text_category == "learned"),
    ("own_head_gradients", lambda c: c.model.attributes.head_gradients == "own"),
    ("nearest_targets", lambda c: c.model.attributes.glimpse_targets == "nearest"),
    ("cnn_glimpse_colour", lambda c: c.model.attributes.glimpse_colour == "cnn"),
    ("grasp_keyframe", lambda c: c.model.glimpse.keyframes == ("grasp", "release", "end")
     and c.model.attributes.keyframe == "grasp"),
    ("no_main_dropout", lambda c: c.model.attributes.main_dropout == 0.0),
    ("no_intent", lambda c: not c.model.attributes.intent),
    ("workspace", lambda c: c.model.mtf.workspace.enabled and c.model.mtf.n_channels == 10),
    ("wide", lambda c: c.model.d_model == 256 and c.model.glimpse.channels == (32, 64, 128)),
    ("previous_default", lambda c: c.model.d_model == 256 and c.model.attributes.keyframe == "grasp"
     and c.model.attributes.glimpse_targets == "nearest" and c.model.attributes.main_dropout == 0.0),
])
def test_ablation_overlays_on_the_paper_config(name, check) -> None:
    cfg = load_config(CONFIGS / "default.yaml", read_overlay(CONFIGS / "ablations" / f"{name}.yaml"))
    assert check(cfg)
    assert cfg.train.lr == 1e-5 and cfg.model.n_heads == 8  # everything else from the base
    if name not in ("wide", "previous_default"):  # the two overlays that set the width
        assert cfg.model.d_model == 512


def test_the_previous_default_overlay_is_the_scorer_shipped_before() -> None:
    m = load_config(CONFIGS / "shipped.yaml", read_overlay(CONFIGS / "ablations" / "previous_default.yaml")).model
    assert (m.d_model, m.glimpse.channels, m.glimpse.keyframes, m.attributes.keyframe) == (
        256, (32, 64, 128), ("grasp", "release", "end"), "grasp")
    assert (m.attributes.glimpse_colour, m.attributes.glimpse_targets, m.attributes.text_category,
            m.attributes.main_dropout) == ("cnn", "nearest", "learned", 0.0)
    assert load_config(CONFIGS / "shipped.yaml").train.ranking_weight == 1.0
    assert load_config(CONFIGS / "shipped.yaml").model.attributes.intent  # the intent heads are shipped
    assert not load_config(CONFIGS / "shipped.yaml", read_overlay(CONFIGS / "ablations" / "no_intent.yaml")
                           ).model.attributes.intent
    assert load_config(CONFIGS / "no_ranking_loss.yaml").train.ranking_weight == 0.0
    shipped = load_config(CONFIGS / "shipped.yaml")
    eight = dataclasses.replace(shipped.train, epochs=8)  # the schedule the experiments were measured with
    assert shipped.train.epochs == 16 and load_config(CONFIGS / "eight_epochs.yaml") == dataclasses.replace(
        shipped, train=eight)
    more = load_config(CONFIGS / "more_templates.yaml")  # the shipped recipe on the data with more train templates
    assert dataclasses.replace(more, data=shipped.data) == dataclasses.replace(shipped, train=eight) and (
        more.data.options["root"] == "data/pmap_sim_templates")
    ws = load_config(CONFIGS / "workspace.yaml")  # build-model's config of the option: shipped + the channels
    assert ws.model.mtf.workspace.enabled and not load_config(CONFIGS / "shipped.yaml").model.mtf.workspace.enabled
    assert dataclasses.replace(ws.model, mtf=load_config(CONFIGS / "shipped.yaml").model.mtf) == load_config(
        CONFIGS / "shipped.yaml").model


def test_the_shipped_recipe_adds_the_base_policys_proposals_and_the_two_before_do_not() -> None:
    shipped = load_config(CONFIGS / "shipped.yaml")
    assert shipped.data.options == {"root": "data/pmap_sim", "extra_train": ["data/base_proposals"]}
    for name in ("no_base_proposals", "no_ranking_loss"):  # the scorers shipped before: the simulated data alone
        cfg = load_config(CONFIGS / f"{name}.yaml")
        assert cfg.data.options == {"root": "data/pmap_sim"}, name
        # the same model as the shipped one but for the intent heads, which came after them
        assert not cfg.model.attributes.intent and cfg.encoders == shipped.encoders, name
        assert cfg.model == dataclasses.replace(
            shipped.model, attributes=dataclasses.replace(shipped.model.attributes, intent=False)), name
    assert load_config(CONFIGS / "no_base_proposals.yaml").train == dataclasses.replace(shipped.train, epochs=8)
    for name in ("eight_epochs", "workspace", "more_templates", "templates_workspace", "later_decisions",
                 "no_ranking_loss"):
        assert load_config(CONFIGS / f"{name}.yaml").train.epochs == 8, name  # as measured


def test_an_overlay_names_no_base(tmp_path) -> None:
    (tmp_path / "o.yaml").write_text("base: ../shipped.yaml\nmodel: {d_model: 64}\n")
    with pytest.raises(InvalidInputError, match="overlay"):
        read_overlay(tmp_path / "o.yaml")


def test_unknown_keys_and_bad_values_are_refused(tmp_path) -> None:
    (tmp_path / "a.yaml").write_text("model: {d_modle: 3}\n")
    with pytest.raises(InvalidInputError, match=r"d_modle.*valid keys"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text("model: {d_model: 30, n_heads: 8}\n")
    with pytest.raises(InvalidInputError, match="divisible"):
        load_config(tmp_path / "b.yaml")
    (tmp_path / "c.yaml").write_text("encoders: {text: bert}\n")
    with pytest.raises(UnknownNameError, match="minilm"):
        load_config(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("base: d.yaml\n")
    with pytest.raises(InvalidInputError, match="cycle"):
        load_config(tmp_path / "d.yaml")


def test_overrides() -> None:
    assert parse_override("model.mtf.use_s4=false") == {"model": {"mtf": {"use_s4": False}}}
    cfg = load_config(CONFIGS / "default.yaml", {"train": {"epochs": 3}})
    assert cfg.train.epochs == 3
