"""``RerankedConfig``: the LeRobot policy type ``reranked`` (a base policy + the trajectory reranker).

Every field is a ``--policy.<field>=...`` flag of ``lerobot-eval`` (its comment is the flag's help).
Bad values fail here, when the config is parsed, with the offending value in the message, not inside
the rollout. Under a LeRobot command (``lerobot-eval``, ``lerobot-train``, ...) the failure is one line on
stderr and exit status 2, as argparse reports a bad flag (draccus would otherwise print a 60-line
traceback around the message); from Python it is a ``RerankedConfigError``.

Paths (``base_policy_path``, ``scorer_path``): a folder, or a Hub repo id already in the local Hub cache
(nothing is downloaded). A relative path is looked up first in the folder of the saved ``reranked``
policy being loaded (``lerobot-eval --policy.path=DIR``, ``RerankedPolicy.from_pretrained(DIR)``), then in
the current directory: a folder written by ``reranker lerobot-wrap`` names its base and scorer
``base`` and ``scorer``, inside it, so it can be moved or pushed to the Hub.

The defaults are those of the README's ``lerobot-eval`` command and of ``benchmarks/bench_lerobot.py``
(the same thing): abstention off, 25 hold steps, N = 16.

This module imports no heavy dependency at import time: LeRobot imports it (through the package
``__init__``) whenever it discovers plugins, for every ``lerobot-train`` / ``lerobot-eval`` run.
"""

from __future__ import annotations

import contextlib
import contextvars
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs.parser import get_path_arg
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamConfig

from reranker.decision import DEFAULT_CHECKPOINT
from reranker.errors import RerankerError, config_error
from reranker.hub import resolve_pretrained

SAMPLING_MODES = ("auto", "stochastic", "perturb")  # = policies.lerobot_source.SAMPLING_MODES
BASE_DIR, SCORER_DIR = "base", "scorer"  # inside a saved reranked policy (reranker lerobot-wrap)


class RerankedConfigError(RerankerError):
    """A bad ``reranked`` policy config. Deliberately not a ``ValueError``: draccus (LeRobot's CLI parser)
    replaces a ``ValueError`` raised in ``__post_init__`` by "Couldn't instantiate class ...", losing the
    message, while any other exception's message reaches the user."""


_SAVED_POLICY_DIR: contextvars.ContextVar[Path | None] = contextvars.ContextVar("reranked_saved_dir", default=None)


@contextlib.contextmanager
def loading_saved_policy(folder: str | Path):
    """While a saved ``reranked`` policy's config is parsed: its relative paths are relative to ``folder``."""
    token = _SAVED_POLICY_DIR.set(Path(folder))
    try:
        yield
    finally:
        _SAVED_POLICY_DIR.reset(token)


def _saved_policy_dir() -> Path | None:
    """The folder of the saved policy being loaded: set by ``loading_saved_policy``, else the
    ``--policy.path`` of the LeRobot command running (as LeRobot itself reads it from ``sys.argv``)."""
    folder = _SAVED_POLICY_DIR.get()
    if folder is not None:
        return folder

    path = get_path_arg("policy")
    if not path:
        return None

    try:
        return resolve_pretrained(path, required="config.json", what="saved policy")
    except RerankerError:
        return None  # LeRobot reports a bad --policy.path itself


def resolve_folder(name: str, value: str, required: str, what: str) -> str:
    """The absolute folder ``value`` names (see the module docstring), holding ``required``."""
    path = Path(value).expanduser()
    saved = _saved_policy_dir()
    inside_saved = saved is not None and not path.is_absolute()
    if inside_saved and (saved / path / required).is_file():
        return str((saved / path).resolve())
    try:
        return str(resolve_pretrained(value, required=required, what=what).resolve())
    except RerankerError as e:
        nested = path / "pretrained_model"
        hint = (f"; did you mean {nested}?" if (nested / required).is_file()
                else f"; nor is it inside the saved policy's folder {saved}" if inside_saved else "")
        raise config_error(RerankedConfigError(f"reranked: --policy.{name}={value!r}: {e}{hint}")) from None


@PreTrainedConfig.register_subclass("reranked")
@dataclass
class RerankedConfig(PreTrainedConfig):
    """A saved LeRobot policy proposes num_candidates trajectories; the reranker (feasibility filter, PMAP
    scorer, consensus term) picks one and Ruckig times it. Wrap a base once with `reranker lerobot-wrap`."""

    # --- the base policy (candidate source)
    # required: a saved LeRobot policy folder (…/pretrained_model) or a cached Hub repo id
    base_policy_path: str | None = None
    num_candidates: int = 16  # N, candidate trajectories sampled from the base policy per decision
    sampling: str = "auto"  # auto (ACT is deterministic: perturbed; others: sampled), stochastic or perturb
    planning_stride: int = 10  # env control steps per base-policy frame (50 Hz env / 5 Hz planning)
    chunk_steps: int | None = None  # waypoints of a chunk per candidate; None: the base's n_action_steps
    # a Diffusion base's num_inference_steps when sampling; None: as recorded in the base's reranker_source.json
    # (the shipped base: 2, measured to keep its proposals' quality), else the base's own
    denoising_steps: int | None = None
    # a base trained with the instruction's object in slot 0 of environment_state proposes for every object
    # (policies/lerobot_source.py); None: as recorded in the base's reranker_source.json (else False)
    target_first: bool | None = None  # propose for every object (a target-first base); None: as the base was trained
    perturb_pos_sigma_m: float = 0.01  # [m] position noise of the perturbation wrapper (deterministic bases)
    perturb_rot_sigma_rad: float = 0.05  # [rad] rotation noise of the perturbation wrapper
    seed: int = 0  # of the candidate generators: each decision's is np.random.default_rng((seed, rollout, env, step))

    # --- the reranker
    scorer_path: str | None = None  # PMAP scorer checkpoint folder or cached Hub repo id; None: the shipped scorer
    robot: str = "panda"  # robot config (configs/robots/<name>.yaml): kinematics, limits, collision model
    feasibility: bool = True  # run the Pinocchio feasibility filter (false: rank every candidate, an ablation)
    abstain: bool = False  # hold still when the best calibrated p(aligned) < threshold (off: always execute the best)
    threshold: float = 0.5  # p(aligned) in [0, 1] below which an abstaining policy holds still (only with abstain=true)
    # weight of the consensus term (reranker.SelectConfig.consensus_weight, 1 there); 0: PMAP scores alone rank the
    # feasible candidates. 0 here: a target-first base proposes for every object of the scene, so the proposals'
    # mode is the object it proposes for most, whatever the instruction names. Chosen on the tuning scenes (seeds
    # 500-559, disjoint from the reported 0-59 and the demonstrations' >= 1000): the first decision's winner was for
    # the instruction's object in 58 of 60 with weight 0, 57 with 0.25 and 0.5, 55 with 1 (the same proposals,
    # benchmarks/results/lerobot_consensus.md)
    consensus_weight: float = 0.0
    # which candidates the filter checks (reranker.SelectConfig.check): "all", or "ranked": lazily in rank order,
    # stopping at the best feasible one (those ranked below it are not checked)
    check: str = "all"
    abstain_hold_steps: int = 25  # env steps (50 Hz) held still after an abstention before deciding again
    # after an executed motion, before deciding again: open the hand, lift it retreat_lift_m [m] and return to the
    # robot's start pose (reranker.Reranker.plan_retreat: checked and Ruckig-timed like a winner), so that the next
    # decision is taken from the pre-manipulation pose the scorer and the base policy were trained at
    retreat: bool = False
    retreat_lift_m: float = 0.10

    # --- LeRobot bookkeeping (the base policy normalises its own inputs; this wrapper sees raw units)
    normalization_mapping: dict[str, NormalizationMode] = field(  # unused: the base normalises its own inputs
        default_factory=lambda: {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY,
                                 "ENV": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY})

    def __post_init__(self):
        super().__post_init__()
        for name in ("num_candidates", "planning_stride", "abstain_hold_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                self._fail(f"{name} must be an integer >= 1; got {v!r}")
        if self.chunk_steps is not None and self.chunk_steps < 1:
            self._fail(f"chunk_steps must be >= 1 or None; got {self.chunk_steps!r}")
        if self.denoising_steps is not None and (isinstance(self.denoising_steps, bool)
                                                 or not isinstance(self.denoising_steps, int)
                                                 or self.denoising_steps < 1):
            self._fail(f"denoising_steps must be an integer >= 1 or None; got {self.denoising_steps!r}")
        if self.sampling not in SAMPLING_MODES:
            self._fail(f"sampling must be one of {SAMPLING_MODES}; got {self.sampling!r}")
        if not 0.0 <= self.threshold <= 1.0:
            self._fail(f"threshold must be in [0, 1]; got {self.threshold!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            self._fail(f"seed must be an integer >= 0; got {self.seed!r}")
        if self.check not in ("all", "ranked"):
            self._fail(f"check must be 'all' or 'ranked'; got {self.check!r}")
        if not (isinstance(self.retreat_lift_m, (int, float)) and not isinstance(self.retreat_lift_m, bool)
                and 0.0 <= self.retreat_lift_m <= 0.5):
            self._fail(f"retreat_lift_m must be in [0, 0.5] m; got {self.retreat_lift_m!r}")
        if not self.consensus_weight >= 0:
            self._fail(f"consensus_weight must be >= 0; got {self.consensus_weight!r}")
        if self.perturb_pos_sigma_m < 0 or self.perturb_rot_sigma_rad < 0:
            self._fail(f"perturbation sigmas must be >= 0; got {self.perturb_pos_sigma_m}, "
                       f"{self.perturb_rot_sigma_rad}")
        if not self.base_policy_path:
            self._fail("--policy.base_policy_path is required: the folder of a saved LeRobot policy (e.g. "
                       "outputs/train/<run>/checkpoints/last/pretrained_model; the one shipped for the tabletop env: "
                       "reranker/lerobot_data/checkpoints/diffusion_pickup)")
        self.base_policy_path = resolve_folder("base_policy_path", self.base_policy_path, "config.json",
                                               "saved LeRobot policy")
        if self.scorer_path is None:
            self.scorer_path = str(DEFAULT_CHECKPOINT)
        self.scorer_path = resolve_folder("scorer_path", self.scorer_path, "model.safetensors",
                                          "PMAP scorer checkpoint")
        # here, not at the top: it imports Pinocchio, and the plugin loads with every LeRobot command
        from reranker.robots import available_robots

        robots = available_robots()
        if self.robot not in robots:
            self._fail(f"unknown robot {self.robot!r}; valid: {robots}")

    @staticmethod
    def _fail(message: str):
        raise config_error(RerankedConfigError(f"reranked: {message}"))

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
