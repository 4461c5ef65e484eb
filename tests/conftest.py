"""Test-wide settings: no network for Hugging Face libraries. MuJoCo's rendering backend is the library's
own choice (``envs.tabletop``, imported here before any test module imports mujoco); the tests do not set it."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import pytest  # noqa: E402

import envs.tabletop  # noqa: E402, F401


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory):
    """An untrained tiny PMAP scorer checkpoint (configs/scorer/tiny.yaml) for pipeline tests."""
    from reranker.scorer.checkpoint import save_checkpoint
    from reranker.scorer.config import load_config
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec

    d = tmp_path_factory.mktemp("tiny_scorer")
    cfg = load_config("configs/scorer/tiny.yaml")
    return save_checkpoint(d / "ckpt", PMAPModel(cfg, feature_spec(cfg, build_extractor(cfg, d / "cache")), seed=0),
                           cfg)


@pytest.fixture(scope="session")
def panda():
    """The Panda of example-robot-data, loaded once for the test session (the feasibility, reference and safety
    tests)."""
    from reranker.robots import load_robot

    return load_robot("panda")


@pytest.fixture(scope="session")
def checker(panda):
    from reranker.feasibility import FeasibilityChecker

    return FeasibilityChecker(panda)
