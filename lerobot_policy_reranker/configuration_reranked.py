"""``RerankedConfig``: the LeRobot policy type ``reranked`` (a base policy + the trajectory reranker).

Every field is a ``--policy.<field>=...`` flag of ``lerobot-eval``. Bad values fail here, when the
config is parsed, with the offending value in the message, not inside the rollout.

This module imports no heavy dependency at import time: LeRobot imports it (through the package
``__init__``) whenever it discovers plugins, for every ``lerobot-train`` / ``lerobot-eval`` run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamConfig

from reranker.errors import RerankerError

SAMPLING_MODES = ("auto", "stochastic", "perturb")  # = policies.lerobot_source.SAMPLING_MODES


class RerankedConfigError(RerankerError):
    """A bad ``reranked`` policy config. Deliberately not a ``ValueError``: draccus (LeRobot's CLI parser)
    replaces a ``ValueError`` raised in ``__post_init__`` by "Couldn't instantiate class ...", losing the
    message, while any other exception's message reaches the user."""


@PreTrainedConfig.register_subclass("reranked")
@dataclass
class RerankedConfig(PreTrainedConfig):
    """A saved LeRobot policy proposes ``num_candidates`` trajectories; the reranker executes the best.

    The base policy's action must be a waypoint at its planning rate, one every ``planning_stride`` env
    steps (``reranker.lerobot_data.record``): joint targets [rad] + gripper in [0, 1], or an end-effector
    pose (xyz + 6D rotation + gripper, ``reranker.lerobot_data.actions``). The wrapper's own action is
    always the env's: joint targets + gripper at the env's rate.
    """

    # --- the base policy (candidate source)
    base_policy_path: str | None = None  # a saved LeRobot policy folder (…/pretrained_model)
    num_candidates: int = 16  # N samples per decision
    sampling: str = "auto"  # "auto": ACT perturbed, others sampled; "stochastic"; "perturb"
    planning_stride: int = 10  # env control steps per base-policy frame (50 Hz env / 5 Hz planning)
    chunk_steps: int | None = None  # waypoints per candidate; None: the base's n_action_steps
    # a base trained with the instruction's object in slot 0 of environment_state proposes for every object
    # (policies/lerobot_source.py); None: as recorded in the base's reranker_source.json (else False)
    target_first: bool | None = None
    perturb_pos_sigma_m: float = 0.01  # [m] Gaussian perturbation for deterministic bases
    perturb_rot_sigma_rad: float = 0.05  # [rad]
    seed: int = 0  # of the candidate generator (np.random.default_rng), created at construction

    # --- the reranker
    scorer_path: str | None = None  # a PMAP scorer checkpoint folder (model.safetensors)
    robot: str = "panda"  # a robot config in configs/robots
    feasibility: bool = True  # run the Pinocchio feasibility filter
    abstain: bool = True  # abstain when the best calibrated p(aligned) < threshold
    threshold: float = 0.5
    consensus_weight: float = 1.0  # SelectConfig.consensus_weight: 0 ranks by PMAP alone
    abstain_hold_steps: int = 10  # env steps the robot holds still after an abstention before resampling

    # --- LeRobot bookkeeping (the base policy normalises its own inputs; this wrapper sees raw units)
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY,
                                 "ENV": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY})

    def __post_init__(self):
        super().__post_init__()
        if not self.base_policy_path:
            raise RerankedConfigError("reranked: --policy.base_policy_path is required: the folder of a saved LeRobot "
                             "policy (e.g. outputs/train/<run>/checkpoints/last/pretrained_model)")
        base = Path(self.base_policy_path).expanduser()
        if not (base / "config.json").is_file():
            raise RerankedConfigError(f"reranked: base_policy_path={self.base_policy_path!r} is not a saved LeRobot policy "
                             "(no config.json there); pass the checkpoint's pretrained_model folder")
        self.base_policy_path = str(base.resolve())  # the saved config must stay valid from any directory
        if not self.scorer_path:
            raise RerankedConfigError("reranked: --policy.scorer_path is required: a PMAP scorer checkpoint folder "
                             "(reranker train --config configs/scorer/default.yaml writes one)")
        scorer = Path(self.scorer_path).expanduser()
        if not (scorer / "model.safetensors").is_file():
            raise RerankedConfigError(f"reranked: scorer_path={self.scorer_path!r} has no model.safetensors")
        self.scorer_path = str(scorer.resolve())
        for name in ("num_candidates", "planning_stride"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise RerankedConfigError(f"reranked: {name} must be an integer >= 1; got {v!r}")
        if self.chunk_steps is not None and self.chunk_steps < 1:
            raise RerankedConfigError(f"reranked: chunk_steps must be >= 1 or None; got {self.chunk_steps!r}")
        if self.abstain_hold_steps < 1:
            raise RerankedConfigError(f"reranked: abstain_hold_steps must be >= 1; got {self.abstain_hold_steps!r}")
        if self.sampling not in SAMPLING_MODES:
            raise RerankedConfigError(f"reranked: sampling must be one of {SAMPLING_MODES}; got {self.sampling!r}")
        if not 0.0 <= self.threshold <= 1.0:
            raise RerankedConfigError(f"reranked: threshold must be in [0, 1]; got {self.threshold!r}")
        if not self.consensus_weight >= 0:
            raise RerankedConfigError(f"reranked: consensus_weight must be >= 0; got {self.consensus_weight!r}")
        if self.perturb_pos_sigma_m < 0 or self.perturb_rot_sigma_rad < 0:
            raise RerankedConfigError(f"reranked: perturbation sigmas must be >= 0; got {self.perturb_pos_sigma_m}, "
                             f"{self.perturb_rot_sigma_rad}")
        from reranker.robots import available_robots  # lazy: Pinocchio only when a config is built

        robots = available_robots()
        if self.robot not in robots:
            raise RerankedConfigError(f"reranked: unknown robot {self.robot!r}; valid: {robots}")

    # --- PreTrainedConfig's abstract surface: this policy is evaluated, not trained
    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=1e-4)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        action = self.output_features.get("action") if self.output_features else None
        if action is not None and len(action.shape) != 1:
            raise RerankedConfigError(f"reranked: the env action must be a vector; got shape {action.shape}")
