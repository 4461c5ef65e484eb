"""``RerankedPolicy``: a saved LeRobot policy proposes N trajectories, the reranker executes the best.

Per env step (``select_action``, one row per env of LeRobot's vector env):

1. the raw observation is appended to that env's history (every step, so the base policy always
   sees a current window: its ``n_obs_steps`` frames are taken ``planning_stride`` steps apart,
   the rate it was trained at, and its own queues are refilled from this history at each decision);
2. while the env's action queue holds joint targets, the next one is returned;
3. when it is empty, a **decision**: N candidates from the base policy (``LeRobotSource``), then
   ``Reranker.select`` (feasibility filter, PMAP scores, abstention, Ruckig timing of the winner);
   the winner's 50 Hz joint targets fill the queue;
4. on **abstention** (nothing feasible, or the best p(aligned) below the threshold) the robot holds
   still, the safe behaviour: the last commanded target (or the measured joints before any command)
   is repeated for ``abstain_hold_steps`` steps, a warning is logged, and the next decision is made
   from the observation after that;
5. with ``retreat`` on (off by default), after an executed motion and before the next decision, the hand opens,
   rises ``retreat_lift_m`` and the arm returns to the robot's start pose (``Reranker.plan_retreat``: checked and
   Ruckig-timed like a winner; refused, the decision is taken from where the arm is), then holds there for the
   base policy's observation window: the next decision is taken from the pre-manipulation pose the scorer's
   images and the base's demonstrations were taken at. Each retreat is recorded in ``self.retreats``.

Every decision is recorded in ``self.decisions`` (``Decision``: abstained, reason, winner, seconds
per stage), which the benchmark reads, and logged: one INFO line per executed decision, one WARNING per
abstention (``lerobot-eval`` prints both).

**Saved folder** (``save_pretrained``, ``reranker lerobot-wrap``): self-contained and portable, each weight
stored once::

    README.md                       model card (YAML metadata: library lerobot, pipeline robotics, tags)
    config.json                     type reranked; base_policy_path "base", scorer_path "scorer" (relative)
    policy_preprocessor.json, policy_postprocessor.json
    base/                           the base LeRobot policy as it was saved (config, weights, processors)
    scorer/                         the PMAP scorer checkpoint (weights, config, calibration, card)

There is no top-level ``model.safetensors``: the wrapper has no weights of its own, the base's are in
``base/``. ``from_pretrained`` takes the folder (wherever it was moved) or a Hub repo id in the local Hub
cache; ``push_to_hub`` (LeRobot's ``HubMixin``) uploads what ``save_pretrained`` writes.
"""

from __future__ import annotations

import copy
import logging
import shutil
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.policies.pretrained import PreTrainedPolicy

from lerobot_policy_reranker.card import reranked_card
from lerobot_policy_reranker.configuration_reranked import (
    BASE_DIR,
    SCORER_DIR,
    RerankedConfig,
    RerankedConfigError,
    loading_saved_policy,
)
from lerobot_policy_reranker.processor_reranked import make_reranked_pre_post_processors
from policies.candidates import PerturbationConfig
from policies.lerobot_source import (
    OBS_IMAGE,
    OBS_STATE,
    LeRobotSource,
    recorded_denoising_steps,
    snap_gripper,
    trained_target_first,
)
from reranker.decision import CandidateScore, Reranker, SelectConfig
from reranker.errors import RerankerError, config_error
from reranker.hub import resolve_pretrained

log = logging.getLogger(__name__)


@dataclass
class Decision:
    env_index: int
    step: int  # env steps since reset when the decision was made
    abstained: bool
    reason: str | None  # AbstainReason value when abstaining
    winner: int | None
    n_feasible: int
    duration: float  # [s] of the queued motion (the Ruckig-timed plan, or the hold)
    seconds: dict[str, float] = field(default_factory=dict)  # wall time per stage [s]
    objects: tuple[int, ...] = ()  # the object of every candidate (target-first bases), in candidate order
    scores: tuple[CandidateScore, ...] = ()  # every candidate's verdict, p(aligned) and score terms, in order

    @property
    def winner_object(self) -> int | None:
        """Scene index of the object the winner was proposed for (target-first bases), else None."""
        return self.objects[self.winner] if self.objects and self.winner is not None else None


@dataclass
class Retreat:
    """A motion back to the start pose before deciding again (``RerankedConfig.retreat``)."""

    env_index: int
    step: int  # env steps since reset when it was planned
    planned: bool  # False: refused by its checks (``why``); the next decision was taken from where the arm was
    duration: float  # [s] of the motion, the settling hold included (0 when refused)
    why: str = ""


COPY_IGNORE = shutil.ignore_patterns("train_state.safetensors", "*.tmp")  # optimiser state: not part of a model


def _copy_folder(src: str | Path, dst: Path) -> None:
    """``src`` copied to ``dst`` (replacing it), symlinks (a Hub cache snapshot's) copied as files; a no-op
    when ``src`` is ``dst`` (saving a loaded folder in place)."""
    src = Path(src)
    if dst.exists() and dst.resolve() == src.resolve():
        return
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, ignore=COPY_IGNORE)


class RerankedPolicy(PreTrainedPolicy):
    config_class = RerankedConfig
    name = "reranked"

    def __init__(self, config: RerankedConfig, **kwargs):
        """``kwargs`` (``dataset_stats``, ``dataset_meta`` from ``make_policy``) are unused: the base
        policy brings its own normalisation stats."""
        super().__init__(config)

        self.config = config
        device = config.device or "cpu"
        base_cfg = PreTrainedConfig.from_pretrained(config.base_policy_path)
        base_cfg.device = device
        self.base = get_policy_class(base_cfg.type).from_pretrained(config.base_policy_path, config=base_cfg)
        base_pre, base_post = make_pre_post_processors(
            base_cfg, pretrained_path=config.base_policy_path,
            preprocessor_overrides={"device_processor": {"device": device}})
        self.source = LeRobotSource(
            self.base, base_pre, base_post, robot=config.robot, sampling=config.sampling,
            perturbation=PerturbationConfig(config.perturb_pos_sigma_m, config.perturb_rot_sigma_rad),
            chunk_steps=config.chunk_steps,
            denoising_steps=recorded_denoising_steps(config.base_policy_path, config.denoising_steps),
            target_first=trained_target_first(config.base_policy_path, config.target_first))
        nq = self.source.robot.nq
        self._fill_features()
        action = (config.output_features or {}).get("action")
        if action is not None and tuple(action.shape) != (nq + 1,):
            raise ValueError(f"reranked: the env action has shape {tuple(action.shape)}, but robot "
                             f"'{config.robot}' needs ({nq + 1},) = joint targets + gripper")
        select_cfg = SelectConfig(threshold=config.threshold, abstain=config.abstain, feasibility=config.feasibility,
                                  consensus_weight=config.consensus_weight, check=config.check)
        self.reranker = Reranker.from_pretrained(config.scorer_path, robot=self.source.robot, config=select_cfg,
                                                 device=device)
        self._episode = -1  # rollouts begun (``reset`` counts them): one key of each decision's generator
        self.decisions: list[Decision] = []
        self.retreats: list[Retreat] = []
        self.reset()
        if config.pretrained_path is None:  # --policy.type=reranked: LeRobot warned it builds a policy "from scratch"
            log.info("reranked: base policy %s (%s) and scorer %s loaded from their saved weights; LeRobot's warnings "
                     "about random weights and infinite normalisation values concern policies built from scratch and "
                     "do not apply here", config.base_policy_path, base_cfg.type, config.scorer_path)

    def _fill_features(self) -> None:
        """Features when no env or dataset set them (a policy built in Python): the base's inputs plus the image
        the scorer reads; the action is always the env's, joint targets + gripper."""
        cfg = self.config
        if not cfg.input_features:
            cfg.input_features = {**self.base.config.input_features}
            cfg.input_features.setdefault(OBS_IMAGE, PolicyFeature(FeatureType.VISUAL, (3, 224, 224)))
        if not cfg.output_features:
            cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (self.source.robot.nq + 1,))}

    # ------------------------------------------------------------------ saving and loading (module docstring)
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: RerankedConfig | None = None,
                        revision: str | None = None, cache_dir: str | Path | None = None, **policy_kwargs):
        """A saved ``reranked`` policy: its folder (wherever it was moved) or a Hub repo id in the local Hub
        cache (nothing is downloaded). ``config``: an already parsed config (``lerobot-eval`` passes one);
        ``policy_kwargs`` go to the constructor, as LeRobot's ``from_pretrained`` passes them."""
        try:
            folder = resolve_pretrained(pretrained_name_or_path, required="config.json", what="saved reranked policy",
                                        revision=revision, cache_dir=cache_dir)
        except RerankerError as e:
            raise config_error(RerankedConfigError(str(e))) from None
        if config is None:
            with loading_saved_policy(folder):
                config = PreTrainedConfig.from_pretrained(folder)
            config.pretrained_path = folder
        policy = cls(config, **policy_kwargs)
        policy.to(config.device or "cpu")
        policy.eval()
        return policy

    def _save_pretrained(self, save_directory: Path) -> None:
        out = Path(save_directory)
        _copy_folder(self.config.base_policy_path, out / BASE_DIR)
        _copy_folder(self.config.scorer_path, out / SCORER_DIR)
        saved = copy.copy(self.config)
        saved.base_policy_path, saved.scorer_path, saved.pretrained_path = BASE_DIR, SCORER_DIR, None
        saved._save_pretrained(out)
        pre, post = make_reranked_pre_post_processors(self.config)
        pre.save_pretrained(out)
        post.save_pretrained(out)
        stale = out / "model.safetensors"  # written by an earlier version (the base's weights, a second time)
        stale.unlink(missing_ok=True)
        (out / "README.md").write_text(self.model_card_text())

    def model_card_text(self, ref: str = "<this folder or owner/name>") -> str:
        """The model card ``save_pretrained`` writes: YAML metadata, what the policy does, how to evaluate it."""
        return reranked_card(self, ref)

    # ------------------------------------------------------------------ PreTrainedPolicy surface
    def get_optim_params(self):
        return self.base.parameters()

    def reset(self):
        """Clear every env's history and action queue (LeRobot calls this at each rollout's start)."""
        self._episode += 1
        self.base.reset()
        self._history: list[deque] = []
        self._queues: list[deque] = []
        self._last_action: list[torch.Tensor | None] = []
        self._steps: list[int] = []
        self._moved: list[bool] = []  # a motion was executed since the last retreat (RerankedConfig.retreat)

    def forward(self, batch):
        raise NotImplementedError(
            "reranked wraps a trained policy and is not trained itself: train the base policy with "
            "lerobot-train (e.g. --policy.type=diffusion) and pass it as --policy.base_policy_path")

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """(B, K, A): one decision per env row, each winner's joint targets (shorter ones padded by holding)."""
        self._ensure(batch)
        plans = []
        for b in range(self._batch_size(batch)):
            self._push(batch, b)
            plans.append(torch.stack(list(self._decide(batch, b))))
        K = max(len(p) for p in plans)
        return torch.stack([torch.cat([p, p[-1:].expand(K - len(p), -1)]) for p in plans])

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        """(B, A) joint targets + gripper for this env step; see the module docstring."""
        self._ensure(batch)
        out = []
        for b in range(self._batch_size(batch)):
            self._push(batch, b)
            if not self._queues[b]:
                self._queues[b].extend(self._decide(batch, b))
            a = self._queues[b].popleft()
            self._last_action[b] = a
            self._steps[b] += 1
            out.append(a)
        return torch.stack(out)

    # ------------------------------------------------------------------ internals
    @staticmethod
    def _batch_size(batch: dict) -> int:
        return int(batch[OBS_STATE].shape[0])

    def _ensure(self, batch: dict) -> None:
        B = self._batch_size(batch)
        if len(self._queues) != B:
            span = (self.source.n_obs_steps - 1) * self.config.planning_stride + 1
            self._history = [deque(maxlen=span) for _ in range(B)]
            self._queues = [deque() for _ in range(B)]
            self._last_action = [None] * B
            self._steps = [0] * B
            self._moved = [False] * B

    def _push(self, batch: dict, b: int) -> None:
        frame = {k: v[b: b + 1] for k, v in batch.items() if k.startswith("observation.") and torch.is_tensor(v)}
        self._history[b].append(frame)

    def _window(self, b: int) -> list[dict]:
        """The base policy's frames, oldest first, ``planning_stride`` steps apart (clamped at the reset frame)."""
        h, s = self._history[b], self.config.planning_stride
        idx = [max(0, len(h) - 1 - j * s) for j in reversed(range(self.source.n_obs_steps))]
        return [h[i] for i in idx]

    def _generator(self, b: int) -> np.random.Generator:
        """The candidate generator of env ``b``'s decision now: seeded with (``config.seed``, the rollout, ``b``, the
        env step), so an episode's candidates do not depend on how many decisions earlier episodes took (a
        scorer that abstained more in episode 3 would otherwise hand episode 4 other candidates, and two
        scorers could not be compared on the same proposals)."""
        return np.random.default_rng([self.config.seed, self._episode, b, self._steps[b]])

    def _image(self, batch: dict, b: int) -> np.ndarray:
        key = OBS_IMAGE if OBS_IMAGE in batch else next(
            (k for k in sorted(batch) if k.startswith("observation.images.")), None)
        if key is None:
            raise ValueError("reranked: the observation has no image (observation.image or observation.images.*); "
                             "the scorer needs the egocentric camera")
        img = batch[key][b].detach().float().cpu()  # (3, H, W) in [0, 1]
        return (img.permute(1, 2, 0) * 255.0).round().clamp(0, 255).to(torch.uint8).numpy()

    def _retreat(self, batch: dict, b: int, state: np.ndarray) -> list[torch.Tensor] | None:
        """The joint targets of a checked motion back to the start pose (``Reranker.plan_retreat``: the open hand
        lifted, then the arm in joint space), then held until the base policy's observation window is still
        there; None when the arm is there already or the motion is refused (logged), and the decision is taken
        from where the arm is."""
        nq = self.source.robot.nq
        plan, why = self.reranker.plan_retreat(state[:nq], lift_m=self.config.retreat_lift_m)
        if plan is None:
            self.retreats.append(Retreat(b, self._steps[b], planned=False, duration=0.0, why=why))
            log.warning("reranked: env %d step %d: no retreat to the start pose (%s): deciding from here",
                        b, self._steps[b], why)
            return None
        if len(plan.q) < 2:
            return None
        settle = (self.source.n_obs_steps - 1) * self.config.planning_stride
        q = np.concatenate([plan.q[1:], np.repeat(plan.q[-1:], settle, axis=0)])
        targets = np.concatenate([q, np.zeros((len(q), 1))], axis=1)  # (K, nq + 1): the gripper open
        dt = self.reranker.executor.config.control_dt
        self.retreats.append(Retreat(b, self._steps[b], planned=True, duration=len(q) * dt))
        log.info("reranked: env %d step %d: back to the start pose before deciding again: %.1f s", b,
                 self._steps[b], len(q) * dt)
        return list(torch.as_tensor(targets, dtype=torch.float32, device=batch[OBS_STATE].device))

    def _decide(self, batch: dict, b: int) -> list[torch.Tensor]:
        t0 = time.perf_counter()
        state = batch[OBS_STATE][b].detach().double().cpu().numpy()
        nq = self.source.robot.nq
        if self.config.retreat and self._moved[b]:
            self._moved[b] = False
            motion = self._retreat(batch, b, state)
            if motion is not None:
                return motion
        cands = self.source.sample_history(self._window(b), self.config.num_candidates, self._generator(b))
        t1 = time.perf_counter()
        tasks = batch.get("task") or [""] * self._batch_size(batch)
        res = self.reranker.select(self._image(batch, b), tasks[b], [c.trajectory for c in cands],
                                   q_start=state[:nq])
        seconds = {"sample": t1 - t0, **res.timings, "total": time.perf_counter() - t0}
        n_feasible = sum(s.feasible for s in res.scores)
        objects = tuple(int(c.info["object"]) for c in cands if "object" in c.info)
        dt = self.reranker.executor.config.control_dt  # [s] the plan's sample period: the env's control period
        if res.abstained or res.plan is None or len(res.plan.q) < 2:
            reason = res.abstain_reason.value if res.abstain_reason is not None else "empty_plan"
            hold = self._last_action[b]
            if hold is None:
                hold = torch.as_tensor(np.append(state[:nq], snap_gripper(state[nq])), dtype=torch.float32)
            n = self.config.abstain_hold_steps
            self.decisions.append(Decision(env_index=b, step=self._steps[b], abstained=True, reason=reason, winner=None,
                                           n_feasible=n_feasible, duration=n * dt, seconds=seconds, objects=objects,
                                           scores=tuple(res.scores)))
            log.warning("reranked: env %d step %d: abstained (%s, %d/%d feasible): holding still for %d steps",
                        b, self._steps[b], reason, n_feasible, len(cands), n)
            return [hold.to(batch[OBS_STATE].device)] * n
        plan = res.plan
        self._moved[b] = True
        targets = np.concatenate([plan.q[1:], plan.gripper[1:, None]], axis=1)  # (K - 1, nq + 1); sample 0 = now
        self.decisions.append(Decision(env_index=b, step=self._steps[b], abstained=False, reason=None, winner=res.index,
                                       n_feasible=n_feasible, duration=plan.duration, seconds=seconds, objects=objects,
                                       scores=tuple(res.scores)))
        log.info("reranked: env %d step %d: executing candidate %d of %d (%d feasible, p(aligned) %.2f): %.1f s of "
                 "motion, decided in %.2f s", b, self._steps[b], res.index, len(cands), n_feasible,
                 res.scores[res.index].p_aligned, plan.duration, seconds["total"])
        return list(torch.as_tensor(targets, dtype=torch.float32, device=batch[OBS_STATE].device))
