"""A LeRobot policy as a candidate source: chunk -> trajectory (FK), seeded sampling, perturbation, obs.

``make_tiny_base`` saves an untrained, tiny DiffusionPolicy with its processors (in-process, in a
second); the other LeRobot tests import it.
"""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401
from policies.candidates import Observation
from policies.lerobot_source import LeRobotObservation, LeRobotSource, chunk_to_trajectory
from reranker.robots import load_robot

STATE, ENV_STATE = "observation.state", "observation.environment_state"


def make_tiny_base(d: Path) -> Path:
    """An untrained DiffusionPolicy (state + env state -> 8-d joint waypoints) saved like lerobot-train does."""
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors

    robot = load_robot("panda")
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    lim = {"min": torch.tensor([*lo, 0.0], dtype=torch.float32), "max": torch.tensor([*hi, 1.0], dtype=torch.float32)}
    stats = {STATE: lim, "action": lim,
             ENV_STATE: {"min": -torch.ones(48), "max": torch.ones(48)}}
    mm = NormalizationMode.MIN_MAX
    cfg = DiffusionConfig(
        n_obs_steps=2, horizon=8, n_action_steps=6, down_dims=(16, 32), diffusion_step_embed_dim=16,
        noise_scheduler_type="DDIM", num_inference_steps=2, device="cpu", push_to_hub=False,
        normalization_mapping={"VISUAL": NormalizationMode.MEAN_STD, "STATE": mm, "ENV": mm, "ACTION": mm},
        input_features={STATE: PolicyFeature(FeatureType.STATE, (8,)), ENV_STATE: PolicyFeature(FeatureType.ENV, (48,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (8,))})
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg)
    pre, post = make_diffusion_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(d)
    pre.save_pretrained(d)
    post.save_pretrained(d)
    return d


def make_tiny_scorer(d: Path) -> Path:
    """An untrained tiny PMAP scorer checkpoint (configs/scorer/tiny.yaml), as tests/test_select.py builds."""
    from reranker.scorer.checkpoint import save_checkpoint
    from reranker.scorer.config import load_config
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec

    cfg = load_config("configs/scorer/tiny.yaml")
    model = PMAPModel(cfg, feature_spec(cfg, build_extractor(cfg, d / "cache")), seed=0)
    return save_checkpoint(d / "ckpt", model, cfg)


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory):
    return make_tiny_base(tmp_path_factory.mktemp("tiny_base"))


@pytest.fixture(scope="module")
def scene():
    env = gym.make("TabletopPanda-PickUp-v0")
    obs, info = env.reset(seed=2)
    yield env, obs, info
    env.close()


def test_chunk_to_trajectory_is_fk_of_the_waypoints_from_where_the_robot_is():
    robot = load_robot("panda")
    rng = np.random.default_rng(0)
    q_now = np.asarray(robot.q_start)
    chunk = np.column_stack([q_now + rng.normal(0, 0.1, (5, 7)), [0.2, 0.6, 0.49, 0.5, 0.9]])
    x = chunk_to_trajectory(robot, chunk, q_now)
    assert x.shape == (6, 8)
    np.testing.assert_allclose(x[0, :7], robot.fk_xyzquat(q_now), atol=1e-12)
    for h in range(5):
        T = robot.fk(chunk[h, :7])  # keep the SE3 alive: .translation is a view
        np.testing.assert_allclose(x[h + 1, :3], T.translation, atol=1e-12)
    np.testing.assert_array_equal(x[:, 7], [0, 0, 1, 0, 1, 1])  # snapped; row 0 copies the first waypoint's


def test_samples_are_seeded_diverse_and_leave_the_global_rng_alone(base_dir, scene):
    _, obs, info = scene
    src = LeRobotSource.from_pretrained(base_dir)
    o = LeRobotObservation(obs["pixels"], obs["agent_pos"], info["task"], None, obs["environment_state"])
    torch_state = torch.get_rng_state()
    a = src.sample(o, 4, np.random.default_rng(7))
    assert torch.equal(torch.get_rng_state(), torch_state)
    b = src.sample(o, 4, np.random.default_rng(7))
    c = src.sample(o, 4, np.random.default_rng(8))
    assert len(a) == 4 and all(x.trajectory.shape == (7, 8) for x in a)  # 6 waypoints + where the robot is
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.trajectory, y.trajectory)
    assert np.abs(a[0].trajectory - a[1].trajectory).max() > 1e-3  # N samples in one batch differ
    assert np.abs(a[0].trajectory - c[0].trajectory).max() > 1e-3
    assert {x.family for x in a} == {"sampled"}


def test_history_window_and_plain_observation_with_env(base_dir, scene):
    env, obs, info = scene
    src = LeRobotSource.from_pretrained(base_dir)
    frames = [{STATE: torch.as_tensor(obs["agent_pos"])[None], ENV_STATE: torch.as_tensor(obs["environment_state"])[None]}]
    assert len(src.sample_history(frames * 3, 2, np.random.default_rng(0))) == 2
    cands = src.sample(Observation.from_env(env), 2, np.random.default_rng(0))  # env state read from the env
    np.testing.assert_allclose(cands[0].trajectory[0, :3], load_robot("panda").fk(obs["agent_pos"][:7]).translation,
                               atol=1e-5)


def test_deterministic_policies_go_through_the_perturbation_wrapper(base_dir, scene):
    _, obs, info = scene
    src = LeRobotSource.from_pretrained(base_dir, sampling="perturb")
    o = LeRobotObservation(obs["pixels"], obs["agent_pos"], info["task"], None, obs["environment_state"])
    cands = src.sample(o, 3, np.random.default_rng(0))
    assert [c.family for c in cands] == ["nominal", "perturbed", "perturbed"]
    assert np.abs(cands[0].trajectory[:, :3] - cands[1].trajectory[:, :3]).max() > 1e-4


def test_bad_inputs(base_dir, scene):
    from reranker.errors import InvalidInputError

    _, obs, info = scene
    src = LeRobotSource.from_pretrained(base_dir)
    with pytest.raises(InvalidInputError, match="environment_state"):
        src.sample(Observation(obs["pixels"], obs["agent_pos"], info["task"]), 2, np.random.default_rng(0))
    with pytest.raises(InvalidInputError, match="n must be an integer >= 1"):
        src.sample_history([{STATE: torch.zeros(1, 8)}], 0, np.random.default_rng(0))
    with pytest.raises(InvalidInputError, match="no LeRobot policy"):
        LeRobotSource.from_pretrained(base_dir / "missing")
    with pytest.raises(InvalidInputError, match="sampling"):
        LeRobotSource.from_pretrained(base_dir, sampling="beam")


def test_recorder_low_dim_obs_matches_the_env(scene):
    from reranker.lerobot_data.record import low_dim_obs

    env, _, _ = scene
    env.unwrapped.apply_action(np.append(env.unwrapped.joint_positions() + 0.05, 0.5))
    ref = env.unwrapped._obs()
    ours = low_dim_obs(env)
    for k in ("agent_pos", "environment_state"):
        np.testing.assert_array_equal(ours[k], ref[k])
