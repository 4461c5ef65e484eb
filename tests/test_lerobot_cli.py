"""LeRobot's own CLI with the plugin installed: ``lerobot-eval --help`` lists the ``tabletop`` env without
``--env.discover_packages_path`` and documents the ``reranked`` flags; a wrong ``--policy.base_policy_path``
fails while the flags are parsed, with one line that says why (no traceback), before any env or model is built."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}


@pytest.mark.slow
def test_help_lists_the_env_and_the_policy_flags(tmp_path):
    p = subprocess.run([str(BIN / "lerobot-eval"), "--help"], cwd=tmp_path, env=ENV, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "tabletop}" in p.stdout  # among --env.type's choices
    for flag, words in [("--policy.abstain", "hold still when the best calibrated"), ("--policy.num_candidates", "N,"),
                        ("--env.episode_length", "env steps (50 Hz)")]:
        assert flag in p.stdout and words in p.stdout, flag


@pytest.mark.slow
def test_a_wrong_base_policy_path_fails_at_parse_time_in_one_line(tmp_path):
    (tmp_path / "checkpoints" / "last" / "pretrained_model").mkdir(parents=True)
    (tmp_path / "checkpoints" / "last" / "pretrained_model" / "config.json").write_text("{}")
    p = subprocess.run([str(BIN / "lerobot-eval"), "--policy.type=reranked",
                        "--policy.base_policy_path=checkpoints/last", "--env.type=tabletop", "--eval.n_episodes=1",
                        "--eval.batch_size=1"], cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    (line,) = [x for x in p.stderr.splitlines() if x.startswith("lerobot-eval: error:")]
    assert "--policy.base_policy_path='checkpoints/last': no saved LeRobot policy at checkpoints/last" in line
    assert "did you mean checkpoints/last/pretrained_model?" in line
    assert "Making environment" not in p.stderr  # failed before lerobot-eval built anything
