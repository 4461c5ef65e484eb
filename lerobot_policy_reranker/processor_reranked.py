"""Pre/post-processors of the ``reranked`` policy, reused from the base policy's saved pipelines.

The env-side steps of the base policy's saved preprocessor (its renames, the batch dimension and
the device move) become this policy's preprocessor, so ``lerobot-eval``'s overrides by registry name
(``rename_observations_processor``, ``device_processor``) apply as they would to the base. Every
other step of the base (its normaliser, any tokenizer) runs *inside* the candidate source, on the
base's own inputs (``policies.lerobot_source``): the reranker itself needs physical units (joint
angles [rad] for IK, the image as pixels, the instruction as text). The postprocessor only moves
the Ruckig-timed joint targets to the CPU: they are already in the env's units.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
)
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

ENV_SIDE_STEPS = (RenameObservationsProcessorStep, AddBatchDimensionProcessorStep, DeviceProcessorStep)


def env_side_steps(base_policy_path: str | Path, device: str | None) -> list:
    """The rename / batch / device steps of the base's saved preprocessor (defaults where it has none)."""
    base = PolicyProcessorPipeline.from_pretrained(Path(base_policy_path), config_filename="policy_preprocessor.json")
    kept = {cls: next((s for s in base.steps if isinstance(s, cls)), None) for cls in ENV_SIDE_STEPS}
    rename = kept[RenameObservationsProcessorStep] or RenameObservationsProcessorStep(rename_map={})
    return [rename, AddBatchDimensionProcessorStep(), DeviceProcessorStep(device=device or "cpu")]


def make_reranked_pre_post_processors(
    config, dataset_stats: dict[str, dict[str, Any]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
           PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    """(preprocessor, postprocessor) for a ``RerankedConfig``; ``dataset_stats`` is unused (see module doc)."""
    pre = PolicyProcessorPipeline[dict[str, Any], dict[str, Any]](
        steps=env_side_steps(config.base_policy_path, config.device), name=POLICY_PREPROCESSOR_DEFAULT_NAME)
    post = PolicyProcessorPipeline[PolicyAction, PolicyAction](
        steps=[DeviceProcessorStep(device="cpu")], name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
        to_transition=policy_action_to_transition, to_output=transition_to_policy_action)
    return pre, post
