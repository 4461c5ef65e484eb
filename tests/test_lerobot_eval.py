"""End to end through LeRobot's own CLIs, offline: record expert demos -> ``lerobot-train`` a tiny
DiffusionPolicy -> ``reranker lerobot-wrap`` -> the folder moved elsewhere -> ``lerobot-eval
--policy.path=<moved folder>`` on the tabletop env for two short episodes. Nothing is installed; the plugin is
found by its distribution name and brings the ``tabletop`` env config (no ``--env.discover_packages_path``);
the subprocesses get no ``MUJOCO_GL``: the env picks its rendering backend itself."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_lerobot_source import make_tiny_scorer

BIN = Path(sys.executable).parent
ENV = {**{k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}


def _run(args, cwd, timeout=240):
    p = subprocess.run(args, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{args[0]} failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-5000:]}"
    return p


@pytest.mark.slow
def test_lerobot_train_then_lerobot_eval_of_the_reranked_policy(tmp_path):
    from lerobot_policy_reranker.cli import save_reranked
    from reranker.lerobot_data.record import record

    repo = Path(__file__).resolve().parent.parent
    record(tmp_path / "demos", episodes=2, seed=0, action_space="ee", progress=False)  # the shipped recipe's actions
    _run([str(BIN / "lerobot-train"), "--dataset.repo_id=local/tabletop_expert", f"--dataset.root={tmp_path / 'demos'}",
          "--policy.type=diffusion", "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.horizon=8",
          "--policy.n_action_steps=6", "--policy.down_dims=[16,32]", "--policy.diffusion_step_embed_dim=16",
          "--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=2",
          '--policy.normalization_mapping={"VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": '
          '"MIN_MAX"}',
          "--batch_size=4", "--steps=2", "--save_freq=2", "--num_workers=0", "--eval_freq=0", "--wandb.enable=false",
          f"--output_dir={tmp_path / 'train'}"], cwd=repo)
    base = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    assert (base / "config.json").is_file() and (base / "policy_preprocessor.json").is_file()
    scorer = make_tiny_scorer(tmp_path / "scorer")
    wrapped = save_reranked(tmp_path / "reranked", base_policy_path=str(base), scorer_path=str(scorer),
                            num_candidates=2, abstain_hold_steps=10, device="cpu")
    moved = tmp_path / "another_machine" / "reranked"
    moved.parent.mkdir()
    shutil.move(wrapped, moved)
    shutil.rmtree(tmp_path / "train")  # the base's original folder is gone too: only the moved copy remains
    shutil.rmtree(scorer.parent)
    out = tmp_path / "eval"
    p = _run([str(BIN / "lerobot-eval"), f"--policy.path={moved}", "--policy.device=cpu",
              "--env.type=tabletop", "--env.episode_length=20",
              "--eval.n_episodes=2", "--eval.batch_size=2", f"--output_dir={out}", "--seed=0"], cwd=repo)
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    # 20 steps (0.4 s) of an untrained policy cannot pick anything up (a pick-up takes seconds): the env's
    # success signal must say so to LeRobot, episode by episode
    successes = [s for task in info["per_task"] for s in task["metrics"]["successes"]]
    assert successes == [False, False] and info["overall"]["pc_success"] == 0.0
    assert len(list((out / "videos").rglob("*.mp4"))) == 2  # render() feeds LeRobot's videos
    assert "Overall Aggregated Metrics" in p.stdout
    assert f"base policy {moved / 'base'}" not in p.stderr  # loaded as a saved policy: no "from scratch" note
    assert "reranked: env 0 step 0:" in p.stderr  # every decision is logged (executed or abstained)
