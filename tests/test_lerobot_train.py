"""The base policy's training recipe (scripts/lerobot/train_base.sh) against the data it trains on.

LeRobot's DiffusionConfig defaults ``drop_n_last_frames`` to 7 (= horizon - n_action_steps - n_obs_steps + 1
for its own defaults 16 / 8 / 2), and lerobot-train then never samples the last 7 frames of an episode
as the current frame. The pick-up demonstrations are ~27 frames (5 Hz) long: 7 frames is 1.4 s, the
whole lift and the settle frames that reranker.lerobot_data.record keeps so that "a policy also
learns to stop". A policy trained with it had never been conditioned on a lifted object (open-loop
error there twice the mid-episode one) and drifted once it got there. Padding at an episode's end
repeats the last action, i.e. holding still, which is the truth for these demonstrations, so the
script must keep every frame.
"""

import json
import re
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "scripts" / "lerobot" / "train_base.sh"
SHIPPED = REPO / "reranker" / "lerobot_data" / "checkpoints" / "diffusion_pickup"


def _policy_flags(text: str) -> dict[str, str]:
    """``--policy.<name>=<value>`` flags of the lerobot-train command (the command and its continuation lines)."""
    cmd = text[text.index(".venv/bin/lerobot-train \\"):]
    return {m.group(1): m.group(2).strip("'\"") for m in re.finditer(r"--policy\.(\w+)=(\S+)", cmd)}


def _episode_frames(n_frames: int) -> list[int]:
    """Indices of the current frames lerobot-train samples from one ``n_frames`` episode."""
    from lerobot.datasets.sampler import EpisodeAwareSampler

    flags = _policy_flags(SCRIPT.read_text())
    drop = int(flags.get("drop_n_last_frames", 7))  # 7: DiffusionConfig's default when the flag is absent
    return list(EpisodeAwareSampler([0], [n_frames], drop_n_last_frames=drop))


def test_the_training_script_samples_every_recorded_frame():
    from reranker.executor import SETTLE_TIME
    from reranker.lerobot_data.record import CONTROL_HZ, DEFAULT_STRIDE

    flags = _policy_flags(SCRIPT.read_text())
    assert "drop_n_last_frames" in flags, "train_base.sh must set --policy.drop_n_last_frames (LeRobot's default is 7)"
    n = 27  # a typical pick-up demonstration at 5 Hz
    used = _episode_frames(n)
    settle_frames = int(SETTLE_TIME * CONTROL_HZ / DEFAULT_STRIDE)
    assert used[-1] == n - 1, f"the last {n - 1 - used[-1]} frames of each episode are never trained on"
    assert settle_frames >= 1 and set(range(n - settle_frames, n)) <= set(used)


def test_the_shipped_checkpoint_has_the_architecture_the_script_trains():
    cfg = json.loads((SHIPPED / "config.json").read_text())
    flags = _policy_flags(SCRIPT.read_text())
    # what inference depends on (drop_n_last_frames only changes which frames were sampled in training)
    for name in ("n_obs_steps", "horizon", "n_action_steps", "prediction_type", "noise_scheduler_type",
                 "num_inference_steps"):
        assert str(cfg[name]) == flags[name], f"{name}: checkpoint {cfg[name]!r} vs train_base.sh {flags[name]!r}"
    assert json.loads(flags["down_dims"]) == cfg["down_dims"]
    # the executed chunk must fit in what Diffusion predicts from the current frame on
    assert cfg["n_action_steps"] <= cfg["horizon"] - cfg["n_obs_steps"] + 1


@pytest.mark.parametrize("key", ["observation.state", "observation.environment_state", "action"])
def test_the_shipped_checkpoint_normalises_every_input_and_output(key):
    """MIN_MAX stats for all three (without ENV in the mapping, object poses would be fed raw)."""
    from safetensors.torch import load_file

    name = "policy_postprocessor_step_0_unnormalizer_processor" if key == "action" else \
        "policy_preprocessor_step_3_normalizer_processor"
    stats = load_file(SHIPPED / f"{name}.safetensors")
    lo, hi = stats[f"{key}.min"], stats[f"{key}.max"]
    assert torch.isfinite(lo).all() and torch.isfinite(hi).all() and (hi >= lo).all()
    assert json.loads((SHIPPED / "config.json").read_text())["normalization_mapping"] == {
        "VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX"}


def test_the_shipped_checkpoint_is_a_target_first_end_effector_policy():
    """What the candidate source reads from the folder: the action (end-effector waypoints, (10,)) and the
    environment_state layout (reranker_source.json, copied by train_base.sh from the dataset)."""
    from policies.lerobot_actions import EE_DIM
    from policies.lerobot_source import source_info

    cfg = json.loads((SHIPPED / "config.json").read_text())
    assert cfg["output_features"]["action"]["shape"] == [EE_DIM]
    assert cfg["input_features"]["observation.environment_state"]["shape"] == [48]
    assert source_info(SHIPPED) == {"target_first": True, "denoising_steps": 2}  # sampled with 2 DDIM steps
    assert "reranker_source.json" in SCRIPT.read_text()
