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
        input_features={STATE: PolicyFeature(FeatureType.STATE, (8,)),
                        ENV_STATE: PolicyFeature(FeatureType.ENV, (48,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (8,))})
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg)
    pre, post = make_diffusion_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(d)
    pre.save_pretrained(d)
    post.save_pretrained(d)
    return d


def make_tiny_scorer(d: Path) -> Path:
    """An untrained tiny PMAP scorer checkpoint (configs/scorer/tiny.yaml), as tests/test_decision.py builds."""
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


def _steps(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step of a trajectory: the position step [m] and the rotation angle [rad]."""
    dots = np.abs(np.sum(x[:-1, 3:7] * x[1:, 3:7], axis=1))
    return np.linalg.norm(np.diff(x[:, :3], axis=0), axis=1), 2 * np.arccos(np.clip(dots, 0.0, 1.0))


def test_the_approach_from_afar_is_a_straight_line_the_checker_accepts():
    """A first waypoint far from where the robot is (what a policy trained from one start predicts after a first
    motion: 0.3 m and 1.2 rad away here) gets straight-line waypoints in between, no step over the approach
    limits, the chunk's waypoints unchanged; the checker refuses the candidate without them (a joint step it
    reads as a branch flip) and accepts it with them. Within one step nothing is added."""
    from scipy.spatial.transform import Rotation

    from policies.lerobot_source import APPROACH_STEP_M, APPROACH_STEP_RAD, approach
    from reranker.feasibility import FeasibilityChecker
    from reranker.feasibility.report import Reason

    robot = load_robot("panda")
    q_now = np.asarray(robot.q_start)
    home = robot.fk_xyzquat(q_now)
    turn = Rotation.from_quat(home[3:7]) * Rotation.from_rotvec([0, 0, 1.2])  # about the tool's own z axis
    first = np.concatenate([home[:3] + [0.1, 0.25, -0.1], turn.as_quat()])
    chunk = np.array([np.concatenate([first[:3] + [0.0, 0.0, -0.02 * h], first[3:]]) for h in range(5)])
    ee = np.column_stack([chunk[:, :3], np.stack([np.concatenate([m[:, 0], m[:, 1]]) for m in
                                                  Rotation.from_quat(chunk[:, 3:]).as_matrix()]), np.zeros(5)])
    x = chunk_to_trajectory(robot, ee, q_now)
    plain = chunk_to_trajectory(robot, ee, q_now, max_step_m=np.inf, max_step_rad=np.inf)
    assert plain.shape == (6, 8) and len(x) > 6
    np.testing.assert_array_equal(x[0], plain[0])
    np.testing.assert_array_equal(x[-5:], plain[1:])  # the chunk's waypoints as they were
    k = len(x) - 6  # inserted
    dp, da = _steps(x[: k + 2])
    assert dp.max() <= APPROACH_STEP_M + 1e-12 and da.max() <= APPROACH_STEP_RAD + 1e-9
    np.testing.assert_allclose(dp, dp[0], rtol=1e-9)  # evenly spaced on the line
    np.testing.assert_allclose(da, da[0], rtol=1e-6)
    assert k + 1 == int(np.ceil(max(np.linalg.norm(first[:3] - home[:3]) / APPROACH_STEP_M, 1.2 / APPROACH_STEP_RAD)))
    checker = FeasibilityChecker("panda")
    without, with_ = checker.check([plain, x], q_now)
    assert Reason.IK_JUMP in without.reasons and with_.feasible, (without.reasons, with_.reasons)
    # within one step: nothing between; the same rotation with the other quaternion sign is no rotation at all
    near = np.concatenate([home[:3] + [0.02, 0.0, 0.0], -home[3:7], [1.0]])
    assert approach(np.concatenate([home, [0.0]]), near).shape == (0, 8)


def test_samples_are_seeded_diverse_and_leave_the_global_rng_alone(base_dir, scene):
    _, obs, info = scene
    src = LeRobotSource.from_pretrained(base_dir)
    o = LeRobotObservation(obs["pixels"], obs["agent_pos"], info["task"], None, obs["environment_state"])
    torch_state = torch.get_rng_state()
    a = src.sample(o, 4, np.random.default_rng(7))
    assert torch.equal(torch.get_rng_state(), torch_state)
    b = src.sample(o, 4, np.random.default_rng(7))
    c = src.sample(o, 4, np.random.default_rng(8))
    # 6 waypoints after where the robot is, and the approach to the first (the untrained tiny base's is far)
    assert len(a) == 4 and all(x.trajectory.shape[1] == 8 and len(x.trajectory) >= 7 for x in a)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.trajectory, y.trajectory)
    assert np.abs(a[0].trajectory[-6:] - a[1].trajectory[-6:]).max() > 1e-3  # N samples in one batch differ
    assert np.abs(a[0].trajectory[-6:] - c[0].trajectory[-6:]).max() > 1e-3
    assert {x.family for x in a} == {"sampled"}


def test_batched_sampling_equals_one_call_per_row_and_denoising_steps(base_dir, scene):
    """One batched pass over N rows gives, row by row, the chunks of N separate calls with the same
    per-row noise (the tiny base uses DDIM: deterministic given the noise); a row's noise does not depend
    on N; ``denoising_steps`` sets the sampler's step count and changes the chunks."""
    from policies.lerobot_source import observation_to_frame

    _, obs, info = scene
    src = LeRobotSource.from_pretrained(base_dir)
    o = LeRobotObservation(obs["pixels"], obs["agent_pos"], info["task"], None, obs["environment_state"])
    frames = [observation_to_frame(o, src.needs_env_state)] * src.n_obs_steps
    noise = src.row_noise(5, seed=123)
    assert noise.shape == (5, src.policy.config.horizon, 8)
    torch.testing.assert_close(src.row_noise(3, seed=123), noise[:3], rtol=0, atol=0)
    batched = src.chunks_from_noise(frames, 5, 0, noise)
    separate = np.concatenate([src.chunks_from_noise(frames, 1, 0, noise[i:i + 1]) for i in range(5)])
    np.testing.assert_allclose(batched, separate, atol=1e-5, rtol=0)
    assert np.abs(batched[0] - batched[1]).max() > 1e-3
    assert src.diffusion.num_inference_steps == 2
    more = LeRobotSource.from_pretrained(base_dir, denoising_steps=5)
    assert more.diffusion.num_inference_steps == 5
    assert np.abs(more.chunks_from_noise(frames, 5, 0, noise) - batched).max() > 1e-4
    with pytest.raises(Exception, match="denoising_steps"):
        LeRobotSource.from_pretrained(base_dir, denoising_steps=0)


def test_history_window_and_plain_observation_with_env(base_dir, scene):
    env, obs, info = scene
    src = LeRobotSource.from_pretrained(base_dir)
    frames = [{STATE: torch.as_tensor(obs["agent_pos"])[None],
               ENV_STATE: torch.as_tensor(obs["environment_state"])[None]}]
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
    from envs.tabletop.env import low_dim_obs

    env, _, _ = scene
    env.unwrapped.apply_action(np.append(env.unwrapped.joint_positions() + 0.05, 0.5))
    ref = env.unwrapped._obs()
    ours = low_dim_obs(env)
    for k in ("agent_pos", "environment_state"):
        np.testing.assert_array_equal(ours[k], ref[k])


def test_end_effector_actions_round_trip_and_become_the_trajectory():
    from policies.lerobot_actions import (
        EE_DIM,
        action_space_of,
        ee_action,
        ee_to_xyzquat,
        matrix_from_rot6d,
        rot6d,
    )
    from reranker.errors import InvalidInputError

    robot = load_robot("panda")
    rng = np.random.default_rng(3)
    q_now = np.asarray(robot.q_start)
    qs = q_now + rng.normal(0, 0.2, (5, 7))
    chunk = np.stack([ee_action(robot, q, g) for q, g in zip(qs, [0.0, 0.3, 0.6, 1.0, 0.8], strict=True)])
    assert chunk.shape == (5, EE_DIM)
    for q, a in zip(qs, chunk, strict=True):
        T = robot.fk(q)
        np.testing.assert_allclose(a[:3], T.translation, atol=1e-12)
        np.testing.assert_allclose(matrix_from_rot6d(a[3:9]), T.rotation, atol=1e-12)
    # a noisy 6D rotation (what a policy samples) maps to the nearest rotation with the same first column
    noisy = rot6d(robot.fk(qs[0]).rotation) + rng.normal(0, 0.05, 6)
    R = matrix_from_rot6d(noisy)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 0], noisy[:3] / np.linalg.norm(noisy[:3]), atol=1e-12)
    # the candidate: where the robot is, then the waypoints' poses (same rotation as FK up to the quaternion sign;
    # without the approach waypoints, tested above)
    x = chunk_to_trajectory(robot, chunk, q_now, max_step_m=np.inf, max_step_rad=np.inf)
    assert x.shape == (6, 8)
    np.testing.assert_allclose(x[0, :7], robot.fk_xyzquat(q_now), atol=1e-12)
    for h in range(5):
        ref = robot.fk_xyzquat(qs[h])
        np.testing.assert_allclose(x[h + 1, :3], ref[:3], atol=1e-12)
        assert abs(np.dot(x[h + 1, 3:7], ref[3:7])) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_array_equal(x[:, 7], [0, 0, 0, 1, 1, 1])
    np.testing.assert_allclose(ee_to_xyzquat(chunk), x[1:, :7], atol=1e-12)
    # the action's length names its representation; anything else is refused with both valid lengths
    assert action_space_of(8, 7) == "joint" and action_space_of(10, 7) == "ee" and action_space_of(10, 6) == "ee"
    with pytest.raises(InvalidInputError, match=r"\(8,\).*\(10,\)"):
        action_space_of(9, 7)
    with pytest.raises(InvalidInputError, match=r"\(H, 8\).*\(H, 10\)"):
        chunk_to_trajectory(robot, np.zeros((4, 9)), q_now)
    with pytest.raises(InvalidInputError, match="non-finite"):
        chunk_to_trajectory(robot, np.full((4, 10), np.nan), q_now)
    with pytest.raises(InvalidInputError, match="not a rotation"):
        chunk_to_trajectory(robot, np.zeros((4, 10)), q_now)


def test_recorded_end_effector_actions_are_the_forward_kinematics_of_the_joint_ones(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from policies.lerobot_actions import EE_NAMES, ee_action
    from reranker.errors import InvalidInputError
    from reranker.lerobot_data.record import record

    robot = load_robot("panda")
    for space in ("joint", "ee"):
        record(tmp_path / space, episodes=1, seed=5, action_space=space, progress=False)
    joint = LeRobotDataset("local/j", root=tmp_path / "joint")
    ee = LeRobotDataset("local/e", root=tmp_path / "ee")
    # target first (the default): slot 0 of environment_state is the instruction's object
    env = gym.make("TabletopPanda-PickUp-v0")
    env.reset(seed=5)
    u = env.unwrapped
    target = u.objects[u.current_task.target].spec.name
    np.testing.assert_allclose(ee[0]["observation.environment_state"][:3].numpy(), u.data.xpos[u._obj_body[target]],
                               atol=1e-6)
    assert ee[0]["task"] == u.current_task.instruction
    env.close()
    assert ee.meta.features["action"]["shape"] == (10,) and ee.meta.features["action"]["names"] == EE_NAMES
    assert joint.num_frames == ee.num_frames > 10
    for i in range(joint.num_frames):
        a, b = joint[i], ee[i]
        assert torch.equal(a["observation.state"], b["observation.state"])
        assert torch.equal(a["observation.environment_state"], b["observation.environment_state"])
        q = a["action"].double().numpy()
        np.testing.assert_allclose(b["action"].double().numpy(), ee_action(robot, q[:7], q[7]), atol=1e-6)
    with pytest.raises(InvalidInputError, match="action space 'cartesian'"):
        record(tmp_path / "bad", episodes=1, action_space="cartesian", progress=False)
    # two recordings (e.g. one per core) merge into one dataset with both episodes, frames and tasks intact
    from reranker.lerobot_data.record import merge

    record(tmp_path / "ee6", episodes=1, seed=6, progress=False)
    assert merge([tmp_path / "ee", tmp_path / "ee6"], tmp_path / "merged") == 2
    from policies.lerobot_source import read_source_info

    assert read_source_info(tmp_path / "merged") == {"target_first": True}  # the layout travels with the data
    both = LeRobotDataset("local/m", root=tmp_path / "merged")
    other = LeRobotDataset("local/e6", root=tmp_path / "ee6")
    assert both.num_frames == ee.num_frames + other.num_frames
    first, last = both[0], both[both.num_frames - 1]
    assert torch.equal(first["action"], ee[0]["action"]) and first["task"] == ee[0]["task"]
    assert torch.equal(last["action"], other[other.num_frames - 1]["action"])
    assert last["task"] == other[0]["task"] and int(last["episode_index"]) == 1
    with pytest.raises(InvalidInputError, match="exists"):
        merge([tmp_path / "ee", tmp_path / "ee6"], tmp_path / "merged")
    with pytest.raises(InvalidInputError, match="no meta/info.json"):
        merge([tmp_path / "ee", tmp_path / "nothing"], tmp_path / "m2")


def test_target_first_layout_and_the_objects_dealt_to_the_rows(base_dir, scene, tmp_path):
    """A target-first base is shown the object to pick in slot 0; the source deals every object of the
    scene to the N rows (seeded), so the candidates cover them all and say which one each is for."""
    import json

    from envs.tabletop.env import object_first
    from policies.lerobot_source import deal_objects, source_info, write_source_info
    from reranker.errors import InvalidInputError

    env, obs, info = scene
    es = obs["environment_state"]
    slots = es.reshape(6, 8)
    k = int((slots[:, 7] > 0.5).sum())
    assert k >= 3
    moved = object_first(es, 2).reshape(6, 8)
    np.testing.assert_array_equal(moved[0], slots[2])
    np.testing.assert_array_equal(moved[1:], np.delete(slots, 2, axis=0))
    with pytest.raises(InvalidInputError, match="0..5"):
        object_first(es, 6)

    dealt = deal_objects(es, 16, np.random.default_rng(0))
    counts = np.bincount(dealt, minlength=k)
    assert set(dealt) == set(range(k)) and counts.max() - counts.min() <= 1
    np.testing.assert_array_equal(dealt, deal_objects(es, 16, np.random.default_rng(0)))
    assert deal_objects(es, 1, np.random.default_rng(1))[0] in range(k)
    with pytest.raises(InvalidInputError, match="no object"):
        deal_objects(np.zeros(48), 4, np.random.default_rng(0))

    src = LeRobotSource.from_pretrained(base_dir, target_first=True)
    o = LeRobotObservation(obs["pixels"], obs["agent_pos"], info["task"], None, es)
    cands = src.sample(o, 8, np.random.default_rng(3))
    assert sorted({c.info["object"] for c in cands}) == list(range(k))
    assert [c.info["object"] for c in cands] == list(deal_objects(es, 8, np.random.default_rng(3)))
    plain = LeRobotSource.from_pretrained(base_dir)
    assert plain.target_first is False and "object" not in plain.sample(o, 2, np.random.default_rng(3))[0].info

    # how a saved base was trained: its own reranker_source.json, else its training dataset's
    assert source_info(base_dir) == {}
    data = tmp_path / "data"
    data.mkdir()
    write_source_info(data, target_first=True)
    pol = tmp_path / "pol"
    pol.mkdir()
    (pol / "train_config.json").write_text(json.dumps({"dataset": {"root": str(data)}}))
    assert source_info(pol) == {"target_first": True}
    write_source_info(pol, target_first=False)
    assert source_info(pol) == {"target_first": False}
    (pol / "reranker_source.json").write_text("{not json")
    with pytest.raises(InvalidInputError, match="not valid JSON"):
        source_info(pol)


def test_denoising_steps_recorded_for_a_base_are_its_default_and_checked(base_dir, tmp_path):
    """A base's reranker_source.json may record the denoising steps its candidates are sampled with (the
    shipped base: 2); ``from_pretrained`` uses them when the caller gives none, an explicit value wins, and
    a bad record is refused naming the field."""
    import json
    import shutil

    from policies.lerobot_source import read_source_info, recorded_denoising_steps, write_source_info
    from reranker.errors import InvalidInputError

    own = LeRobotSource.from_pretrained(base_dir).diffusion.num_inference_steps
    pol = tmp_path / "pol"
    shutil.copytree(base_dir, pol)
    write_source_info(pol, target_first=False, denoising_steps=own + 1)
    assert read_source_info(pol) == {"target_first": False, "denoising_steps": own + 1}
    assert recorded_denoising_steps(pol) == own + 1 and recorded_denoising_steps(pol, 4) == 4
    assert LeRobotSource.from_pretrained(pol).diffusion.num_inference_steps == own + 1
    assert LeRobotSource.from_pretrained(pol, denoising_steps=own + 2).diffusion.num_inference_steps == own + 2
    assert recorded_denoising_steps(base_dir) is None  # nothing recorded: the policy's own
    for bad in (0, 2.5, True, "2"):
        (pol / "reranker_source.json").write_text(json.dumps({"target_first": False, "denoising_steps": bad}))
        with pytest.raises(InvalidInputError, match="denoising_steps must be an integer >= 1"):
            LeRobotSource.from_pretrained(pol)
    with pytest.raises(InvalidInputError, match="denoising_steps"):
        write_source_info(pol, target_first=False, denoising_steps=0)
    # the shipped base records 2 (benchmarks/results/lerobot_steps.md: its proposals kept their quality)
    shipped = Path(__file__).resolve().parent.parent / "reranker/lerobot_data/checkpoints/diffusion_pickup"
    assert read_source_info(shipped) == {"target_first": True, "denoising_steps": 2}


def test_recording_shows_one_progress_bar(tmp_path, capfd):
    """lerobot-record's own bar over the episodes, not LeRobot's per-episode "Map" bars (restored after)."""
    import datasets

    from reranker.lerobot_data.record import record

    assert datasets.is_progress_bar_enabled()
    record(tmp_path / "d", episodes=2, seed=5)
    err = capfd.readouterr().err
    assert "lerobot-record" in err and "2/2" in err
    assert "Map" not in err and "examples/s" not in err
    assert datasets.is_progress_bar_enabled()
