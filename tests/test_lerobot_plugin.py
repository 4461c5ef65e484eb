"""The ``reranked`` LeRobot plugin: discovery, config-time errors, the env config, select_action."""

import json
import shutil
from pathlib import Path

import draccus
import gymnasium as gym
import numpy as np
import pytest
import torch

from reranker.errors import EnvStateError
from tests.test_lerobot_source import make_tiny_base, make_tiny_scorer

SHIPPED_BASE = Path(__file__).resolve().parent.parent / "reranker" / "lerobot_data" / "checkpoints" / "diffusion_pickup"


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    return (make_tiny_base(tmp_path_factory.mktemp("base")), make_tiny_scorer(tmp_path_factory.mktemp("scorer")))


def test_lerobot_discovers_the_plugin_by_its_distribution_name():
    import importlib.metadata

    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class
    from lerobot.utils.import_utils import register_third_party_plugins

    assert importlib.metadata.distribution("lerobot_policy_reranker").metadata["Name"] == "lerobot_policy_reranker"
    register_third_party_plugins()
    assert "reranked" in PreTrainedConfig.get_known_choices()
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy

    assert get_policy_class("reranked") is RerankedPolicy


def test_walking_the_envs_package_registers_the_env_config():
    from lerobot.configs.parser import load_plugin
    from lerobot.envs.configs import EnvConfig

    load_plugin("envs")  # what --env.discover_packages_path=envs does
    assert "tabletop" in EnvConfig.get_known_choices()


def _parse(args):
    from lerobot.configs.eval import EvalPipelineConfig

    import envs.lerobot_env  # noqa: F401
    import lerobot_policy_reranker  # noqa: F401

    return draccus.parse(EvalPipelineConfig, args=["--env.type=tabletop", "--policy.type=reranked", *args])


@pytest.mark.parametrize("change, message", [
    ({"base_policy_path": None}, "base_policy_path is required"),
    ({"base_policy_path": "/nonexistent"}, r"--policy.base_policy_path='/nonexistent': no saved LeRobot policy at"),
    ({"num_candidates": 0}, "num_candidates must be an integer >= 1; got 0"),
    ({"robot": "kuka"}, r"unknown robot 'kuka'; valid: \['panda'"),
    ({"scorer_path": "/nonexistent"}, r"--policy.scorer_path='/nonexistent': no PMAP scorer checkpoint at"),
    ({"consensus_weight": -1.0}, "consensus_weight must be >= 0"),
    ({"check": "lazy"}, "check must be 'all' or 'ranked'; got 'lazy'"),
    ({"retreat_lift_m": -0.1}, r"retreat_lift_m must be in \[0, 0.5\] m; got -0.1"),
])
def test_bad_config_fails_at_config_time_with_the_reason(paths, change, message):
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig, RerankedConfigError

    base, scorer = paths
    with pytest.raises(RerankedConfigError, match=message):
        RerankedConfig(**{"base_policy_path": str(base), "scorer_path": str(scorer), **change})


def test_the_cli_parser_reports_the_reason(paths):
    """Through LeRobot's parser (draccus), as lerobot-eval parses flags: the message survives (a ValueError's
    would be replaced by "Couldn't instantiate class"). Slow: draccus builds the help of every policy type."""
    base, scorer = paths
    with pytest.raises(draccus.utils.DecodingError, match="num_candidates must be an integer >= 1; got 0"):
        _parse([f"--policy.base_policy_path={base}", f"--policy.scorer_path={scorer}", "--policy.num_candidates=0"])


def test_bad_env_config_fails_at_config_time():
    from envs.lerobot_env import TabletopConfigError, TabletopEnvConfig

    with pytest.raises(TabletopConfigError, match="unknown task 'Nope-v0'"):
        TabletopEnvConfig(task="Nope-v0")
    with pytest.raises(TabletopConfigError, match="episode_length"):
        TabletopEnvConfig(episode_length=0)


def test_env_config_features_and_a_bare_env_with_task_and_step_limit():
    from lerobot.envs.utils import env_to_policy_features

    from envs.lerobot_env import TabletopEnvConfig

    cfg = TabletopEnvConfig(episode_length=5)
    feats = env_to_policy_features(cfg)
    assert feats["action"].shape == (8,) and feats["observation.state"].shape == (8,)
    assert feats["observation.environment_state"].shape == (48,) and feats["observation.image"].shape == (3, 224, 224)
    env = gym.make(cfg.gym_id, disable_env_checker=True, **cfg.gym_kwargs)
    # what lerobot-eval reads: hasattr(env.envs[0], "task_description"), env.call("_max_episode_steps")
    assert hasattr(env, "task_description") and env.get_wrapper_attr("_max_episode_steps") == 5
    obs, info = env.reset(seed=0)
    assert env.task and env.task == env.unwrapped.task and set(obs) == {"pixels", "agent_pos", "environment_state"}
    hold = np.append(env.unwrapped.joint_positions(), 0.0)
    for k in range(5):
        obs, _, terminated, truncated, info = env.step(hold)
        assert "is_success" in info and truncated == (k == 4)  # Gymnasium's TimeLimit, at episode_length
    assert info["failure_reason"] == env.unwrapped.failure_reason(timed_out=True) != "none"
    assert env.render().ndim == 3
    with pytest.raises(EnvStateError, match="after the episode ended"):
        env.step(hold)
    env.close()


def _batch(env, obs):
    from lerobot.envs.utils import preprocess_observation

    b = preprocess_observation({k: v[None] for k, v in obs.items()})
    b["task"] = [env.task]
    return b


def test_select_action_queues_the_timed_winner_and_holds_still_on_abstention(paths):
    from envs.lerobot_env import TabletopEnvConfig
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy

    base, scorer = paths
    ecfg = TabletopEnvConfig(episode_length=50)
    env = gym.make(ecfg.gym_id, disable_env_checker=True, **ecfg.gym_kwargs)
    obs, _ = env.reset(seed=1)
    # abstention on, threshold 1: every decision abstains (an untrained scorer never reaches p = 1)
    policy = RerankedPolicy(RerankedConfig(base_policy_path=str(base), scorer_path=str(scorer), num_candidates=3,
                                           abstain=True, threshold=1.0, abstain_hold_steps=4, device="cpu"))
    q0 = obs["agent_pos"][:7].copy()
    for _ in range(5):
        a = policy.select_action(_batch(env, obs))
        assert a.shape == (1, 8)
        np.testing.assert_allclose(a[0, :7].numpy(), q0, atol=1e-6)  # held where the robot was
        obs, *_ = env.step(a[0].numpy())
    assert len(policy.decisions) == 2 and all(d.abstained for d in policy.decisions)
    assert all(d.objects == () and d.winner_object is None for d in policy.decisions)  # a scene-order base

    # a target-first base (the shipped one: its proposals are feasible, an untrained one's are not): every
    # decision records the object each candidate was proposed for, and the winner's; abstention is off by
    # default, so even threshold 1 never holds the robot for a low p(aligned)
    policy = RerankedPolicy(RerankedConfig(base_policy_path=str(SHIPPED_BASE), scorer_path=str(scorer),
                                           num_candidates=6, target_first=True, threshold=1.0, device="cpu"))
    obs, _ = env.reset(seed=1)
    policy.select_action(_batch(env, obs))
    d = policy.decisions[-1]
    n_objects = len(env.unwrapped.objects)
    assert sorted(set(d.objects)) == list(range(n_objects)) and len(d.objects) == 6
    assert not d.abstained and d.winner_object == d.objects[d.winner], d.reason
    # every candidate's verdict and score is kept, in candidate order; the winner passed the filter and has the
    # best total among those that did
    assert [s.index for s in d.scores] == list(range(6)) and d.scores[d.winner].feasible
    assert d.scores[d.winner].total == max(s.total for s in d.scores if s.feasible)
    assert d.n_feasible == sum(s.feasible for s in d.scores)
    # check="ranked" reaches the reranker and, on the same proposals (the generator is seeded by the rollout),
    # picks the same winner: its proposals are all feasible, so the consensus density is the same either way
    ranked = RerankedPolicy(RerankedConfig(base_policy_path=str(SHIPPED_BASE), scorer_path=str(scorer),
                                           num_candidates=6, target_first=True, threshold=1.0, check="ranked",
                                           device="cpu"))
    assert ranked.reranker.config.check == "ranked"
    obs, _ = env.reset(seed=1)
    ranked.select_action(_batch(env, obs))
    assert d.n_feasible == 6 and ranked.decisions[-1].winner == d.winner

    # no filter, no abstention: the single candidate is timed and its joint targets are queued
    policy = RerankedPolicy(RerankedConfig(base_policy_path=str(SHIPPED_BASE), scorer_path=str(scorer),
                                           num_candidates=1, feasibility=False, device="cpu"))
    obs, _ = env.reset(seed=1)
    a = policy.select_action(_batch(env, obs))
    d = policy.decisions[-1]
    assert not d.abstained and d.winner == 0, d.reason
    assert len(policy._queues[0]) == round(d.duration / 0.02) - 1
    assert torch.isfinite(a).all()
    policy.reset()
    assert policy._queues == [] and policy._history == []
    env.close()


@pytest.mark.slow
def test_with_retreat_the_arm_returns_to_the_start_pose_before_deciding_again(paths):
    """``retreat=True``: after the first executed motion the policy queues a checked motion back to the start pose
    (the hand open, lifted first) and holds there for the base's observation window; the next decision is taken
    from there. Off (the default), the next decision follows the motion at once."""
    from envs.lerobot_env import TabletopEnvConfig
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy

    _, scorer = paths
    ecfg = TabletopEnvConfig(episode_length=600)
    env = gym.make(ecfg.gym_id, disable_env_checker=True, **ecfg.gym_kwargs)
    steps_to_second = {}
    for retreat in (True, False):
        policy = RerankedPolicy(RerankedConfig(base_policy_path=str(SHIPPED_BASE), scorer_path=str(scorer),
                                               num_candidates=2, target_first=True, retreat=retreat, device="cpu"))
        obs, _ = env.reset(seed=3)
        home = policy.reranker.robot.q_start
        for _ in range(600):
            policy.select_action(_batch(env, obs))
            if len(policy.decisions) == 2:
                break
            obs, *_ = env.step(policy._last_action[0].numpy())
        assert len(policy.decisions) == 2 and not policy.decisions[0].abstained
        steps_to_second[retreat] = policy.decisions[1].step
        motion = round(policy.decisions[0].duration / 0.02)
        if retreat:
            (r,) = policy.retreats
            assert r.planned and r.step == motion, r.why
            # the second decision's observation: the arm back at the start pose and still
            np.testing.assert_allclose(obs["agent_pos"][:7], home, atol=0.02)
            assert steps_to_second[True] == r.step + round(r.duration / 0.02)
        else:
            assert policy.retreats == [] and steps_to_second[False] == motion
    env.close()


def test_an_episodes_candidates_do_not_depend_on_earlier_episodes(paths):
    """Each decision's generator is seeded with (seed, rollout, env, step): the second rollout's first decision
    gets the same candidates whether the first rollout took one decision or three (abstaining), and two
    decisions of one rollout get different ones."""
    from envs.lerobot_env import TabletopEnvConfig
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy

    _, scorer = paths
    ecfg = TabletopEnvConfig(episode_length=50)
    env = gym.make(ecfg.gym_id, disable_env_checker=True, **ecfg.gym_kwargs)
    seen = []
    for first_decisions in (1, 3):
        policy = RerankedPolicy(RerankedConfig(base_policy_path=str(SHIPPED_BASE), scorer_path=str(scorer),
                                               num_candidates=4, target_first=True, abstain=True, threshold=1.0,
                                               abstain_hold_steps=2, device="cpu"))
        policy.reset()
        obs, _ = env.reset(seed=3)
        for _ in range(2 * first_decisions - 1):  # every decision abstains and holds 2 steps
            a = policy.select_action(_batch(env, obs))
            obs, *_ = env.step(a[0].numpy())
        assert len(policy.decisions) == first_decisions
        policy.reset()
        obs, _ = env.reset(seed=4)
        policy.select_action(_batch(env, obs))
        d = policy.decisions[-1]
        seen.append((d.objects, [s.p_aligned for s in d.scores]))
        if first_decisions == 3:
            first = policy.decisions[:2]
            assert [s.p_aligned for s in first[0].scores] != [s.p_aligned for s in first[1].scores]
    assert seen[0] == seen[1]
    env.close()
    with pytest.raises(Exception, match="seed must be an integer >= 0"):
        RerankedConfig(base_policy_path=str(SHIPPED_BASE), scorer_path=str(scorer), seed=-1)


def test_a_lerobot_train_checkpoint_folder_gets_a_did_you_mean(paths, tmp_path):
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig, RerankedConfigError

    base, scorer = paths
    last = tmp_path / "checkpoints" / "last"
    shutil.copytree(base, last / "pretrained_model")
    with pytest.raises(RerankedConfigError, match=r"did you mean .*last/pretrained_model\?"):
        RerankedConfig(base_policy_path=str(last), scorer_path=str(scorer))


def test_the_shipped_scorer_is_the_default(paths):
    from lerobot_policy_reranker.configuration_reranked import RerankedConfig
    from reranker.decision import DEFAULT_CHECKPOINT

    assert RerankedConfig(base_policy_path=str(paths[0])).scorer_path == str(DEFAULT_CHECKPOINT.resolve())


def test_a_saved_reranked_policy_is_self_contained_and_loads_after_a_move(paths, tmp_path):
    """lerobot-wrap's folder: base and scorer inside, relative paths, each weight once, a model card; moved
    elsewhere (and laid out as a Hub cache snapshot) it loads and builds the processors lerobot-eval builds."""
    from huggingface_hub import ModelCard
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_policy_reranker.cli import save_reranked
    from lerobot_policy_reranker.modeling_reranked import RerankedPolicy

    base, scorer = paths
    out = save_reranked(tmp_path / "reranked", base_policy_path=str(base), scorer_path=str(scorer), num_candidates=5,
                        device="cpu")
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["type"] == "reranked" and cfg["num_candidates"] == 5
    assert cfg["base_policy_path"] == "base" and cfg["scorer_path"] == "scorer"
    assert str(tmp_path) not in (out / "config.json").read_text()  # no absolute path of this machine
    weights = sorted(str(p.relative_to(out)) for p in out.rglob("*.safetensors") if "step_" not in p.name)
    assert weights == ["base/model.safetensors", "scorer/model.safetensors"]  # each weight stored once
    assert (out / "base" / "model.safetensors").read_bytes() == (base / "model.safetensors").read_bytes()
    meta = ModelCard.load(out / "README.md").data
    assert meta.library_name == "lerobot" and meta.pipeline_tag == "robotics" and "reranked" in meta.tags

    moved = tmp_path / "elsewhere" / "policy"
    moved.parent.mkdir()
    shutil.move(out, moved)
    policy = RerankedPolicy.from_pretrained(moved)
    assert policy.config.base_policy_path == str((moved / "base").resolve())
    assert policy.config.scorer_path == str((moved / "scorer").resolve()) and policy.config.num_candidates == 5
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(moved), preprocessor_overrides={
        "device_processor": {"device": "cpu"}, "rename_observations_processor": {"rename_map": {}}})  # as lerobot-eval
    assert [type(s).__name__ for s in pre.steps] == [
        "RenameObservationsProcessorStep", "AddBatchDimensionProcessorStep", "DeviceProcessorStep"]

    # saved again (e.g. by push_to_hub, which uploads what save_pretrained writes), and from a Hub cache snapshot
    policy.save_pretrained(tmp_path / "again")
    assert json.loads((tmp_path / "again" / "config.json").read_text())["base_policy_path"] == "base"
    commit = "0" * 40
    snap = tmp_path / "hub" / "models--local--reranked" / "snapshots" / commit
    shutil.copytree(tmp_path / "again", snap)
    (snap.parent.parent / "refs").mkdir()
    (snap.parent.parent / "refs" / "main").write_text(commit)
    cached = RerankedPolicy.from_pretrained("local/reranked", cache_dir=tmp_path / "hub")
    assert cached.config.base_policy_path == str((snap / "base").resolve())
