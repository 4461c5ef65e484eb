"""Training samples from a LeRobot base policy's own proposals, executed and labelled by the physics.

``reranker generate-proposals --base DIR --out data/base_proposals`` (``configs/dataset/base_proposals.yaml``).

The simulated dataset's candidates come from the VLA-like sampler (``policies.vla_sampler``); at deployment the
reranker ranks what a real policy proposes, whose trajectories look otherwise (a 6.4 s action chunk, a
learned approach, its own failure modes). This builds the deployment decision itself as training data:

1. a scene of the pick-up family (seen templates and seen objects only, as the ``train`` split; same-category
   scenes at ``same_category_share``) is reset to its seed, ``scene_seed(base_seed, i)``; seeds below
   ``MIN_SEED`` are skipped, so no scene is one of the LeRobot evaluation's (``--seed 0``, episodes 0 .. 59) or
   of the base policy's demonstrations (seeds from 1000);
2. the base policy proposes ``candidates_per_scene`` chunks at the reset state (or, in a share
   ``later_decision_share`` of the scenes, at the state after one of its proposals for another object than the
   instruction's was executed from the reset: the wrong first pick from which a reranked policy decides again,
   the decisions its training on reset states alone got wrong, ``bench_lerobot.py --decisions``)
   (``LeRobotSource.sample``: a target-first policy proposes for every object of the scene in turn), the
   feasibility checker checks them, and each is executed from the same state (``worker.execute_and_label``: a
   feasible one on the checked joint path, as the reranker executes it);
3. every execution is judged against every instruction the scene hosts (hindsight, all four families): which
   object, if any, it picked up, and whether that also did what another verb asks. A sample is (image,
   instruction, trajectory, label); the samples of one scene and one instruction are one decision
   (``PMAPLeRobotDataset.ranking_groups``), so the ranking loss orders exactly the candidates a reranker would
   have to order. Kept per scene (``selected``): its own instruction; up to ``instructions_per_scene - 1``
   other pick-up instructions (another object: those some proposal achieved first); and
   ``other_family_instructions`` instructions of another family (another verb on an object some proposal
   picked up first), whose labels the physics decides too (almost all 0: a pick-up is not a pick-and-place),
   so that learning which object a proposal goes for does not teach that any grasp of the named object is
   aligned whatever the verb.

Scenes are cached under ``<out>/.work/scenes`` as the dataset generator caches them (``generate.SceneCache``:
no pickle; ``generate.claim_work``: a resume with another config or code is refused), so an interrupted run
resumes; the result depends on ``(config, scene index)`` only.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from envs.tabletop.catalogue import CATALOGUE
from reranker.config_io import from_dict, read_yaml
from reranker.dataset.config import TEMPLATE_GROUPS
from reranker.dataset.worker import SceneRecord, scene_seed
from reranker.errors import InvalidInputError, UnknownNameError
from reranker.resources import config_path

MIN_SEED = 1_000_000  # seeds below are the LeRobot evaluation's (0 ..) and the demonstrations' (1000 ..)
SPLIT = "train"
SHIPPED_BASE = Path(__file__).resolve().parent.parent / "lerobot_data" / "checkpoints" / "diffusion_pickup"
FAMILY = "base_policy"  # the candidate family of every proposal
WORK_FORMAT = "pmap-base-proposals-work/1"


@dataclass(frozen=True)
class ProposalsConfig:
    base_policy: str | None = None  # a LeRobot pretrained_model folder; None: the shipped one (SHIPPED_BASE)
    scenes: int = 300
    candidates_per_scene: int = 16
    instructions_per_scene: int = 2  # pick-up instructions: the scene's own and up to this many - 1 hindsight ones
    other_family_instructions: int = 1  # hindsight instructions of another family (another verb) per scene
    base_seed: int = 20_261_218
    template_groups: tuple[str, ...] = ("A",)
    heldout_objects: tuple[str, ...] = ("7up can", "blue block")  # never in a scene (held-out objects split)
    same_category_share: float | None = 0.6
    # share of scenes decided later: after one proposal for another object than the instruction's was executed
    # from the reset (a wrong first pick), the state from which a reranked policy decides again
    later_decision_share: float = 0.0
    denoising_steps: int | None = None  # None: as recorded for the base (reranker_source.json), else its own
    workers: int = 2
    repo_id: str = "local/pmap-sim-base-proposals"

    def __post_init__(self):
        for name in ("scenes", "candidates_per_scene", "instructions_per_scene", "workers",
                     "other_family_instructions"):
            v, low = getattr(self, name), 0 if name == "other_family_instructions" else 1
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise InvalidInputError(f"ProposalsConfig.{name} must be an integer >= {low}; got {v!r}")
        names = {o.name for o in CATALOGUE}
        if set(self.heldout_objects) - names:
            raise UnknownNameError(f"heldout_objects {sorted(set(self.heldout_objects) - names)} are not in the "
                                   f"catalogue; valid: {sorted(names)}")
        if not self.template_groups or set(self.template_groups) - set(TEMPLATE_GROUPS):
            raise UnknownNameError(f"template_groups must be a non-empty subset of {list(TEMPLATE_GROUPS)}; got "
                                   f"{list(self.template_groups)}")
        if not isinstance(self.later_decision_share, (int, float)) or isinstance(self.later_decision_share, bool) \
                or not 0.0 <= self.later_decision_share <= 1.0:
            raise InvalidInputError(f"later_decision_share must be in [0, 1]; got {self.later_decision_share!r}")
        if self.same_category_share is not None and not 0.0 <= self.same_category_share <= 1.0:
            raise InvalidInputError(f"same_category_share must be in [0, 1] or None; got {self.same_category_share!r}")

    @classmethod
    def from_yaml(cls, path: str | Path) -> ProposalsConfig:
        return from_dict(cls, read_yaml(config_path(path)))

    def replace(self, **changes) -> ProposalsConfig:
        return type(self)(**{**{f.name: getattr(self, f.name) for f in fields(self)}, **changes})

    def record(self) -> dict:
        """What the scenes depend on (not ``workers``), for the resume check."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "workers"}


def proposal_seed(config: ProposalsConfig, index: int) -> int | None:
    """The env seed of scene ``index``, or None when it falls below ``MIN_SEED`` (the scene is skipped)."""
    seed = scene_seed(config.base_seed, index)
    return seed if seed >= MIN_SEED else None


class ProposalWorker:
    """One env, the base policy, the checker and the executor; ``run(index)`` is a function of (config, index)."""

    def __init__(self, config: ProposalsConfig):
        # the simulation stack loads with a worker, not with the module (its readers need none of it)
        import gymnasium as gym
        import torch

        import envs  # noqa: F401 - registers the ids
        from policies.lerobot_source import LeRobotSource
        from reranker.executor import Executor
        from reranker.feasibility import FeasibilityChecker

        torch.set_num_threads(1)
        self.config = config
        self.env: Any = gym.make("TabletopPanda-v0", task_family="pick_up",
                                 template_groups=tuple(config.template_groups), objects=self.seen_objects(config),
                                 same_category_share=config.same_category_share).unwrapped
        self.source = LeRobotSource.from_pretrained(config.base_policy or SHIPPED_BASE,
                                                    denoising_steps=config.denoising_steps)
        self.checker = FeasibilityChecker("panda")
        self.executor = Executor("panda")

    @staticmethod
    def seen_objects(config: ProposalsConfig) -> tuple[str, ...]:
        """The catalogue without the held-out objects: what a scene may hold."""
        return tuple(o.name for o in CATALOGUE if o.name not in config.heldout_objects)

    def run(self, index: int) -> SceneRecord:
        from envs.tabletop.tasks import all_tasks
        from policies.lerobot_source import LeRobotObservation
        from reranker.dataset.worker import execute_and_label, scene_objects

        cfg, env = self.config, self.env
        seed = proposal_seed(cfg, index)
        rec = SceneRecord(index, -1 if seed is None else seed, SPLIT)
        if seed is None:
            rec.status = "rejected"
            return rec
        obs, _ = env.reset(seed=seed)
        task = env.current_task
        names = [o.spec.name for o in env.objects]
        o = LeRobotObservation(obs["pixels"], obs["agent_pos"], task.instruction, env, obs["environment_state"])
        decision = 1
        if np.random.default_rng([cfg.base_seed, index, 4]).random() < cfg.later_decision_share:
            o, decision = self.after_a_wrong_pick(o, index)
        saved = env.save_state()
        cands = self.source.sample(o, cfg.candidates_per_scene, np.random.default_rng([cfg.base_seed, index, 2]))
        cands = [type(c)(c.trajectory, FAMILY, {**c.info, "decision": decision, **(
            {"object_name": names[c.info["object"]]} if "object" in c.info else {})}) for c in cands]
        q0 = env.joint_positions()
        reports = self.checker.check([c.trajectory for c in cands], q0)
        key = (task.family, task.target, task.reference, task.direction)
        alt = [t for t in all_tasks(env.objects, np.random.default_rng([cfg.base_seed, index, 3]), env.template_groups)
               if (t.family, t.target, t.reference, t.direction) != key]
        rec.instruction, rec.task_family = task.instruction, task.family
        rec.template_id, rec.template_group = task.template_id, task.template_group
        rec.target, rec.direction, rec.reference = names[task.target], task.direction, None
        rec.objects = scene_objects(env.objects)
        rec.image, rec.q_start = o.image, np.asarray(o.state, dtype=np.float32)
        rec.candidates = execute_and_label(self.executor, env, saved, cands, reports, alt, names)
        return rec

    def after_a_wrong_pick(self, o, index: int):
        """The env after one of the base's proposals for another object than the instruction's, executed from
        the reset as the reranked policy executes a winner (the checked joint path when it is feasible): its
        observation there and decision 2; or, when no such proposal exists or its execution already did what
        the instruction asks (the episode would have ended), the reset state restored, ``o`` and decision 1."""
        from envs.tabletop.env import low_dim_obs
        from policies.lerobot_source import LeRobotObservation

        cfg, env = self.config, self.env
        task = env.current_task
        reset = env.save_state()
        first = self.source.sample(o, cfg.candidates_per_scene, np.random.default_rng([cfg.base_seed, index, 5]))
        wrong = [c for c in first if c.info.get("object", task.target) != task.target]
        if not wrong:
            return o, 1
        c = wrong[int(np.random.default_rng([cfg.base_seed, index, 6]).integers(len(wrong)))]
        rep = self.checker.check([c.trajectory], env.joint_positions())[0]
        self.executor.execute(env, c.trajectory, q_path=rep.q_path if rep.feasible else None)
        if env.outcome_for(task).success:
            env.restore_state(reset)
            return o, 1
        low = low_dim_obs(env)
        return LeRobotObservation(env.egocentric_image(), low["agent_pos"], task.instruction, env,
                                  low["environment_state"]), 2


_WORKER: ProposalWorker | None = None


def _init(config: ProposalsConfig) -> None:
    global _WORKER
    _WORKER = ProposalWorker(config)


def _run(index: int) -> SceneRecord:
    assert _WORKER is not None
    return _WORKER.run(index)


def _scenes(config: ProposalsConfig, todo: list[int]) -> Iterator[SceneRecord]:
    if config.workers == 1:
        worker = ProposalWorker(config)
        yield from (worker.run(i) for i in todo)
        return
    with mp.get_context("spawn").Pool(config.workers, initializer=_init, initargs=(config,)) as pool:
        yield from pool.imap_unordered(_run, todo)


def selected(rec: SceneRecord, config: ProposalsConfig) -> list[tuple[int, int | None]]:
    """The (candidate, hindsight index or None) samples kept from one scene: every candidate under the scene's
    own instruction; under up to ``instructions_per_scene - 1`` other pick-up instructions, those that some
    candidate achieved first; and under up to ``other_family_instructions`` instructions of another family,
    those about an object some candidate picked up first (each list then in the scene's task order)."""
    if rec.status != "ok" or not rec.candidates:
        return []
    alts = rec.candidates[0].hindsight
    achieved = [j for j in range(len(alts)) if any(c.hindsight[j]["label"] for c in rec.candidates)]
    picked = {c.info.get("object_name") for c in rec.candidates if c.label} | {
        alts[j]["target"] for j in achieved if alts[j]["task_family"] == "pick_up"}
    pick = [j for j in range(len(alts)) if alts[j]["task_family"] == "pick_up"]
    other = [j for j in range(len(alts)) if alts[j]["task_family"] != "pick_up"]
    pick = [j for j in pick if j in achieved] + [j for j in pick if j not in achieved]
    other = [j for j in other if alts[j]["target"] in picked] + [j for j in other if alts[j]["target"] not in picked]
    keep: list[int | None] = [None, *pick[: config.instructions_per_scene - 1],
                              *other[: config.other_family_instructions]]
    return [(k, j) for j in keep for k in range(len(rec.candidates))]


def generate_proposals(config: ProposalsConfig, out: str | Path, *, progress: bool = True) -> dict:
    """Simulate (or resume) ``config.scenes`` scenes into ``<out>/.work`` and write ``<out>/train``; the summary."""
    from reranker.dataset.generate import SceneCache, claim_work, code_version
    from reranker.dataset.lerobot_io import PMAPWriter, episode_meta

    out = Path(out)
    work = out / ".work"
    claim_work(work, json.loads(json.dumps({"format": WORK_FORMAT, "config": config.record(), "code": code_version()})))
    cache = SceneCache(work)
    todo = [i for i in range(config.scenes) if not cache.has(i)]
    bar = tqdm(total=config.scenes, initial=config.scenes - len(todo), desc="scenes", unit="scene",
               disable=not progress)
    for rec in _scenes(config, todo):
        cache.save(rec)
        bar.update(1)
    bar.close()
    root = out / SPLIT
    if root.exists():
        shutil.rmtree(root)
    writer = PMAPWriter(root, config.repo_id, fps=10)
    counts = {"scenes": 0, "samples": 0, "positives": 0, "groups": 0, "groups_with_a_positive": 0,
              "samples_under_another_verb": 0, "positives_under_another_verb": 0,
              "proposals": 0, "proposals_for_the_instructions_object": 0, "those_that_picked_it_up": 0,
              "scenes_decided_after_a_wrong_pick": 0, "their_samples": 0, "their_positives": 0}
    for i in tqdm(range(config.scenes), desc="written", unit="scene", disable=not progress):
        rec = cache.load(i)
        picks = selected(rec, config)
        if not picks:
            continue
        counts["scenes"] += 1
        later = rec.candidates[0].info.get("decision", 1) == 2
        counts["scenes_decided_after_a_wrong_pick"] += later
        for c in rec.candidates:
            counts["proposals"] += 1
            if c.info.get("object_name") == rec.target:
                counts["proposals_for_the_instructions_object"] += 1
                counts["those_that_picked_it_up"] += c.label
        by_group: dict[int | None, int] = {}
        assert rec.image is not None and rec.q_start is not None  # an "ok" scene record holds both
        for k, j in picks:
            meta = episode_meta(rec, k, j)
            writer.add(rec.image, rec.q_start, rec.candidates[k].trajectory, meta["label"], meta["instruction"], meta,
                       image_id=rec.index)
            counts["samples"] += 1
            counts["positives"] += meta["label"]
            counts["their_samples"] += later
            counts["their_positives"] += later * meta["label"]
            if meta["task_family"] != "pick_up":
                counts["samples_under_another_verb"] += 1
                counts["positives_under_another_verb"] += meta["label"]
            by_group[j] = by_group.get(j, 0) + meta["label"]
        counts["groups"] += len(by_group)
        counts["groups_with_a_positive"] += sum(v > 0 for v in by_group.values())
    writer.close(card(config, counts))
    return {"out": str(root), **counts}


def card(config: ProposalsConfig, counts: dict) -> str:
    rows = "\n".join(f"| {k.replace('_', ' ')} | {v} |" for k, v in counts.items())
    return (f"# Base-policy proposals, executed and labelled\n\n"
            f"`reranker generate-proposals` (`reranker/dataset/proposals.py`): pick-up scenes (templates "
            f"{list(config.template_groups)}, no {list(config.heldout_objects)}, same-category share "
            f"{config.same_category_share}), scene seeds `SeedSequence([{config.base_seed}, i])` >= {MIN_SEED}; "
            f"{config.candidates_per_scene} proposals of `{config.base_policy or 'the shipped base policy'}` per "
            f"scene, each executed in MuJoCo and judged against the scene's own instruction, up to "
            f"{config.instructions_per_scene - 1} other pick-up instruction(s) and "
            f"{config.other_family_instructions} instruction(s) of another family (hindsight). A share "
            f"{config.later_decision_share} of the scenes is decided later: after one proposal for another object "
            f"than the instruction's was executed from the reset (their image and joints are that state's).\n\n"
            f"| count | value |\n|---|---|\n{rows}\n")

