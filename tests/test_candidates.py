"""Candidate sources: interface, determinism, bad configuration, and each failure family's failure."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from policies import failure_modes
from policies.candidates import (
    ExpertPlanSource,
    Observation,
    PerturbationConfig,
    PerturbationSource,
    smooth_noise,
)
from policies.vla_sampler import FAMILIES, SamplerConfig, VLALikeSampler
from reranker.errors import InvalidInputError, UnknownNameError
from reranker.executor import Executor
from reranker.feasibility import FeasibilityChecker
from reranker.trajectory import validate_trajectory


@pytest.fixture(scope="module")
def env():
    e = gym.make("TabletopPanda-v0").unwrapped
    yield e
    e.close()


@pytest.fixture(scope="module")
def sampler():
    return VLALikeSampler()


def test_same_generator_same_candidates(env, sampler):
    env.reset(seed=3)
    obs = Observation.from_env(env)
    a = sampler.sample(obs, 4, np.random.default_rng([0, 3]))
    b = sampler.sample(obs, 4, np.random.default_rng([0, 3]))
    assert [c.family for c in a] == [c.family for c in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.trajectory, y.trajectory)
        validate_trajectory(x.trajectory)
        assert x.family in FAMILIES


@pytest.mark.parametrize("bad, match", [
    ({"rates": {"hallucinate": 1.0}}, "unknown candidate family"),
    ({"rates": {"correct": -0.1, "noisy": 1.0}}, "finite and >= 0"),
    ({"rates": {"correct": 0.0}}, "must not all be zero"),
    ({"noisy_pos_sigma_m": -1.0}, "noisy_pos_sigma_m"),
])
def test_bad_sampler_config(bad, match):
    with pytest.raises((InvalidInputError, UnknownNameError), match=match):
        SamplerConfig(**bad)


def test_bad_n(env, sampler):
    env.reset(seed=0)
    obs = Observation.from_env(env)
    for n in (0, -2, 1.5):
        with pytest.raises(InvalidInputError, match="n must be an integer >= 1"):
            sampler.sample(obs, n, np.random.default_rng(0))
    with pytest.raises(InvalidInputError, match="scale|>= 0"):
        PerturbationConfig(pos_sigma_m=-0.01)


def test_perturbation_wrapper(env):
    env.reset(seed=1)
    obs = Observation.from_env(env)
    src = PerturbationSource(ExpertPlanSource(), PerturbationConfig(pos_sigma_m=0.01))
    c = src.sample(obs, 5, np.random.default_rng(0))
    assert [x.family for x in c] == ["nominal"] + ["perturbed"] * 4
    base = c[0].trajectory
    for x in c[1:]:
        d = np.linalg.norm(x.trajectory[:, :3] - base[:, :3], axis=1)  # (T,) [m]
        assert d[0] < 1e-9 and 0.002 < d.mean() < 0.05  # start kept; offsets of about the scale
        assert np.abs(np.diff(x.trajectory[:, :3] - base[:, :3], axis=0)).max() < 0.02  # smooth, not jagged
        np.testing.assert_array_equal(x.trajectory[:, 7], base[:, 7])


def test_smooth_noise_is_smooth():
    x = smooth_noise(np.random.default_rng(0), 200, 3, 0.01)
    assert x[0].tolist() == [0.0, 0.0, 0.0]
    assert np.abs(np.diff(x, axis=0)).max() < 0.002 < np.abs(x).max()


# Each failure family really fails on the first two scenes (seeds 0, 1, ...) where it applies; infeasible
# ones are refused by both the executor and the feasibility checker. One execution costs ~0.5 s.
CLAIMS = {
    # A wrong destination can still satisfy the instruction (placing a can *in* the bowl is also *near*
    # it): the label is measured, so the claim is only that the destination changed.
    "wrong_object": "failure", "wrong_destination": "changed", "wrong_action": "failure", "grasp_miss": "failure",
    "release_error": "failure", "rotated_grasp": "failure", "through_table": "collision",
    "out_of_reach": "infeasible", "too_fast": "infeasible",
}
SCENES_PER_FAMILY = 2
MAX_SEED = 40


@pytest.mark.parametrize("family", sorted(CLAIMS))
def test_family_fails_as_claimed(env, sampler, family):
    claim = CLAIMS[family]
    ex, fc = Executor(), FeasibilityChecker("panda")
    tested = 0
    for seed in range(MAX_SEED):
        env.reset(seed=seed)
        saved = env.save_state()
        c = sampler.sample_family(Observation.from_env(env), family, np.random.default_rng([seed, 7]))
        if c is None:  # the family does not apply to this scene (e.g. a release error in a push task)
            continue
        if claim == "changed":
            task = env.unwrapped.current_task
            original = env.unwrapped.objects[task.reference].spec.name if task.reference is not None else None
            assert (c.info["surrogate_family"], c.info["surrogate_reference"], c.info["surrogate_direction"]) != (
                task.family, original, task.direction), c.info
            tested += 1
            if tested == SCENES_PER_FAMILY:
                break
            continue
        r = ex.execute(env, c.trajectory)
        env.restore_state(saved)
        assert not r.success, (family, seed, c.info)
        if claim == "infeasible":
            assert r.failure_reason == "infeasible"
            assert not fc.check([c.trajectory], env.joint_positions())[0].feasible
        if claim == "collision":
            assert r.failure_reason == "collision" or not fc.check([c.trajectory], env.joint_positions())[0].feasible
        tested += 1
        if tested == SCENES_PER_FAMILY:
            break
    assert tested == SCENES_PER_FAMILY, f"{family} applied to only {tested} of seeds 0..{MAX_SEED - 1}"


def test_correct_plans_succeed_and_phases(env, sampler):
    env.reset(seed=1)
    saved = env.save_state()
    c = sampler.sample_family(Observation.from_env(env), "correct", np.random.default_rng(1))
    ph = failure_modes.phases(c.trajectory)
    assert ph["close"] is not None and ph["closed"] > ph["close"]
    assert Executor().execute(env, c.trajectory).success
    env.restore_state(saved)


def test_not_applicable_family_is_redrawn(env):
    # pick_up scenes have no destination: an all-wrong_destination sampler must fall back, and say so
    s = VLALikeSampler(SamplerConfig(rates={"wrong_destination": 1.0}))
    for seed in range(20):
        env.reset(seed=seed)
        if env.current_task.family == "pick_up":
            break
    c = s.sample(Observation.from_env(env), 1, np.random.default_rng(0))[0]
    assert c.family == "correct"
