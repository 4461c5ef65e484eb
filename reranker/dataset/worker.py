"""Execute-and-label one scene: reset to its seed, render once, draw N candidates, run each from the
same initial state through the executor, and record what the physics says.

A ``SceneWorker`` owns one env per scene kind (created lazily, reused for every scene), the
sampler, the feasibility checker and the executor; ``run(index)`` is a pure function of
``(config, index)``: the scene seed and every generator derive from ``(base_seed, index)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

import envs  # noqa: F401 - registers the ids
from envs.tabletop.catalogue import CATALOGUE
from envs.tabletop.tasks import all_tasks, swap_partners
from policies.candidates import Observation
from policies.vla_sampler import VLALikeSampler
from reranker.dataset.config import SPLIT_KINDS, DatasetConfig

REJECTED = "rejected"  # a test_unseen_objects scene whose task does not involve a held-out object
TWIN = "twin"  # the sample index of a candidate under the scene's own instruction in its image twin


def scene_seed(base_seed: int, index: int) -> int:
    """The ``env.reset`` seed of scene ``index``: a 31-bit integer from SeedSequence([base_seed, index])."""
    return int(np.random.SeedSequence([base_seed, index]).generate_state(1)[0] >> 1)


def scene_split(config: DatasetConfig, index: int) -> str:
    """The split of scene ``index``: drawn with probability proportional to the split sizes."""
    names = list(config.splits)
    w = np.array([config.sizes[s] for s in names], dtype=float)
    u = np.random.default_rng([config.base_seed, index, 1]).random()
    return names[int(np.searchsorted(np.cumsum(w) / w.sum(), u, side="right").clip(0, len(names) - 1))]


@dataclass
class CandidateRecord:
    trajectory: np.ndarray  # (T, 8) float32
    family: str
    info: dict
    label: int  # 1 = the executed plan accomplished the instruction
    exec_status: str  # executed / ik_failed / timing_failed
    failure_reason: str  # "none" on success; "infeasible" when the executor refused the plan
    duration_s: float
    max_tracking_error_ee_m: float
    feasible: bool  # the feasibility checker's verdict
    feasibility_reasons: list[str]
    first_failing_waypoint: int | None
    margins: dict
    exec_time_s: float  # CPU wall time of the execution
    # hindsight relabels (splits in ``hindsight_splits``): one dict per other task of the scene, with its
    # instruction, family, template, target/reference/direction names, label and failure reason
    hindsight: list[dict] = field(default_factory=list)


@dataclass
class TwinRecord:
    """The image twin of a scene: objects ``swap`` traded places, the same instruction and candidates."""

    swap: tuple[str, str]  # the names of the two objects that traded places
    image: np.ndarray  # (H, W, 3) uint8, rendered after the swap
    objects: list[dict]  # as ``SceneRecord.objects``, at their new places
    labels: list[int]  # per candidate: 1 = executed in the twin scene, it accomplished the instruction
    failure_reasons: list[str]
    exec_status: list[str]


@dataclass
class SceneRecord:
    index: int
    seed: int
    split: str
    status: str = "ok"
    image: np.ndarray | None = None  # (H, W, 3) uint8
    instruction: str = ""
    task_family: str = ""
    template_id: str = ""
    template_group: str = ""
    target: str = ""
    reference: str | None = None
    direction: str | None = None
    objects: list[dict] = field(default_factory=list)
    q_start: np.ndarray | None = None  # (8,) joints [rad] + gripper
    candidates: list[CandidateRecord] = field(default_factory=list)
    timings: dict = field(default_factory=dict)  # [s] per stage
    twin: TwinRecord | None = None  # splits in ``twin_splits``, when the scene has one


class SceneWorker:
    def __init__(self, config: DatasetConfig):
        # the checker and the executor (Pinocchio, coal) load with a worker: the parent of generate's
        # worker processes and the dataset readers (lerobot_io) import this module without them
        from reranker.executor import Executor
        from reranker.feasibility import FeasibilityChecker

        self.config = config
        self.sampler = VLALikeSampler(config.sampler)
        self.checker = FeasibilityChecker("panda")
        self.executor = Executor("panda")
        self._envs: dict[str, object] = {}

    def env(self, kind: str, train: bool = False):
        """The env of a split kind (``train``: the train split's, with ``train_template_groups``)."""
        cfg = self.config
        train = train and cfg.train_template_groups is not None
        key = f"{kind}/train" if train else kind
        if key not in self._envs:
            seen = tuple(o.name for o in CATALOGUE if o.name not in cfg.heldout_objects)
            groups = (cfg.heldout_template_groups if kind == "unseen_templates" else
                      cfg.train_template_groups if train else cfg.seen_template_groups)
            objects = None if kind == "unseen_objects" else seen
            families = cfg.task_families
            family = families[0] if families is not None and len(families) == 1 else None
            self._envs[key] = gym.make("TabletopPanda-v0", task_family=family, template_groups=tuple(groups),
                                       objects=objects, same_category_share=cfg.same_category_share).unwrapped
        return self._envs[key]

    def run(self, index: int) -> SceneRecord:
        cfg = self.config
        t0 = time.perf_counter()
        split = scene_split(cfg, index)
        seed = scene_seed(cfg.base_seed, index)
        kind = SPLIT_KINDS[split]
        env = self.env(kind, train=split == "train")
        rec = SceneRecord(index, seed, split)
        # the scene and task are drawn first (no physics, no rendering), so a rejected scene costs no reset
        objects, task = env.draw_task(seed)
        names = [o.spec.name for o in objects]
        involved = {names[task.target]} | ({names[task.reference]} if task.reference is not None else set())
        if (kind == "unseen_objects" and not involved & set(cfg.heldout_objects)) or (
                cfg.task_families is not None and task.family not in cfg.task_families):
            rec.status = REJECTED
            return rec
        obs0, _ = env.reset(seed=seed)
        task = env.current_task
        t1 = time.perf_counter()
        image = obs0["pixels"]  # the egocentric image of the reset state
        saved = env.save_state()
        obs = Observation.from_env(env, image)
        rng = np.random.default_rng([cfg.base_seed, index, 2])
        cands = self.sampler.sample(obs, cfg.candidates_per_scene, rng)
        t2 = time.perf_counter()
        q0 = env.joint_positions()
        alt_tasks = []
        if split in cfg.hindsight_splits:
            key = (task.family, task.target, task.reference, task.direction)
            alt_tasks = [t for t in all_tasks(env.objects, np.random.default_rng([cfg.base_seed, index, 3]),
                                              env.template_groups)
                         if (t.family, t.target, t.reference, t.direction) != key]
        reports = self.checker.check([c.trajectory for c in cands], q0)
        t3 = time.perf_counter()
        rec.image, rec.instruction, rec.task_family = image, task.instruction, task.family
        rec.template_id, rec.template_group = task.template_id, task.template_group
        rec.target, rec.direction = names[task.target], task.direction
        rec.reference = None if task.reference is None else names[task.reference]
        rec.objects = scene_objects(env.objects)
        rec.q_start = obs.state.astype(np.float32)
        rec.candidates = execute_and_label(self.executor, env, saved, cands, reports, alt_tasks, names)
        t4 = time.perf_counter()
        if split in cfg.twin_splits:
            rec.twin = self.twin(env, index, [c.trajectory for c in cands], reports)
            env.restore_state(saved)
        rec.timings = {"reset": t1 - t0, "render_and_sample": t2 - t1, "feasibility": t3 - t2,
                       "execution": t4 - t3, "twin": time.perf_counter() - t4}
        return rec

    def twin(self, env, index: int, trajectories: list[np.ndarray], reports) -> TwinRecord | None:
        """The scene re-made with two objects of one category traded places (the target with another of its
        category, or the receptacle with another receptacle), re-rendered, and each candidate executed there
        (feasible ones on the joint path the checker verified: the start and the table are the same). None
        when the instruction names an object by where it is (it would change meaning), or no swap keeps the
        objects clear of each other."""
        task, objects = env.current_task, env.objects
        if not task.refers_by_identity:
            return None
        rng = np.random.default_rng([self.config.base_seed, index, 5])
        options = [(task.target, j) for j in swap_partners(objects, task.target)]
        if task.reference is not None:
            options += [(task.reference, j) for j in swap_partners(objects, task.reference)]
        for k in rng.permutation(len(options)):
            a, b = options[int(k)]
            moved = env.swapped(objects, a, b)
            if env.scene_is_clear(moved):
                break
        else:
            return None
        obs, _ = env.reset_to(moved, task)
        saved = env.save_state()
        labels, reasons, status = [], [], []
        for x, fr in zip(trajectories, reports, strict=True):
            env.restore_state(saved)
            er = self.executor.execute(env, x, q_path=fr.q_path if fr.feasible else None)
            labels.append(int(bool(er.success)))
            reasons.append(str(er.failure_reason))
            status.append(er.status.value)
        return TwinRecord((objects[a].spec.name, objects[b].spec.name), obs["pixels"], scene_objects(env.objects),
                          labels, reasons, status)


def execute_and_label(executor, env, saved, cands, reports, alt_tasks, names: list[str]) -> list[CandidateRecord]:
    """Run every candidate from the saved state ``saved`` and record what the physics says: its label under the
    scene's own instruction and, for each task of ``alt_tasks``, its hindsight label (the same execution judged
    against that instruction). ``reports``: the checker's verdicts, one per candidate."""
    out = []
    for c, fr in zip(cands, reports, strict=True):
        env.restore_state(saved)
        te = time.perf_counter()
        # A feasible plan runs the joint path the checker verified, as the pipeline executes it; an
        # infeasible one is solved by the executor itself and labelled by what execution does.
        er = executor.execute(env, c.trajectory, q_path=fr.q_path if fr.feasible else None)
        hindsight = []
        # refused (never moved) or stopped by the protective stop: the execution fails whatever the instruction
        refused = er.failure_reason in ("infeasible", "blocked")
        for t in alt_tasks:
            o = None if refused else env.outcome_for(t)
            hindsight.append({"instruction": t.instruction, "task_family": t.family, "template_id": t.template_id,
                              "template_group": t.template_group, "target": names[t.target],
                              "reference": None if t.reference is None else names[t.reference],
                              "direction": t.direction, "label": 0 if refused else int(bool(o.success)),
                              "failure_reason": er.failure_reason if refused else o.failure_reason.value})
        out.append(CandidateRecord(
            trajectory=c.trajectory.astype(np.float32), family=c.family, info=_plain(c.info),
            label=int(bool(er.success)), exec_status=er.status.value, failure_reason=str(er.failure_reason),
            duration_s=float(er.duration), max_tracking_error_ee_m=float(er.max_tracking_error_ee),
            feasible=bool(fr.feasible), feasibility_reasons=[r.value for r in fr.reasons],
            first_failing_waypoint=None if fr.first_failing_waypoint is None else int(fr.first_failing_waypoint),
            margins={"collision_distance_m": float(fr.margins.collision_distance),
                     "joint_limit_distance_rad": float(fr.margins.joint_limit_distance),
                     "manipulability": float(fr.margins.manipulability)},
            exec_time_s=time.perf_counter() - te, hindsight=hindsight))
    env.restore_state(saved)
    return out


def scene_objects(objects) -> list[dict]:
    """The scene's objects as JSON-friendly dicts (name, attributes, resting pose)."""
    return [{"name": o.spec.name, "category": o.spec.category.value, "colour": o.spec.colour,
             "size_word": o.spec.size_word, "noun": o.spec.noun, "radius": float(o.spec.footprint_radius),
             "init_pos": [float(v) for v in o.init_pos], "init_yaw": float(o.init_yaw)} for o in objects]


def _plain(d: dict) -> dict:
    """JSON-friendly copy of a candidate's info (numpy scalars to Python)."""
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in d.items()}
