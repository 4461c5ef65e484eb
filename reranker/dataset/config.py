"""The configuration of a simulated PMAP dataset (typed, validated, loadable from YAML).

Splits are named; the name fixes what kind of scenes the split holds:

=========================== ===================================================================
split name                  scenes
=========================== ===================================================================
``train``, ``val``, ``test`` seen templates (``seen_template_groups``), catalogue minus ``heldout_objects``
``test_unseen_templates``   held-out templates (``heldout_template_groups``), seen objects
``test_unseen_objects``     seen templates; the target or reference is one of ``heldout_objects``
=========================== ===================================================================

The default is SP-RT-1-Traj's size (11,915 / 1,000 / 1,000) plus 500 samples in each generalisation
split, balanced 1:1 (``positive_fraction`` = 0.5), 4 candidates per scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

from envs.tabletop.catalogue import CATALOGUE
from envs.tabletop.tasks import FAMILIES as TASK_FAMILIES
from policies.vla_sampler import SamplerConfig
from reranker.config_io import from_dict, read_yaml
from reranker.errors import InvalidInputError, UnknownNameError
from reranker.resources import config_path

SPLIT_KINDS = {"train": "seen", "val": "seen", "test": "seen",
               "test_unseen_templates": "unseen_templates", "test_unseen_objects": "unseen_objects"}
BACKENDS = ("serial", "local", "ray")
TEMPLATE_GROUPS = ("A", "B", "C")  # envs/tabletop/tasks.py: seen, held out, training-only paraphrases


def _default_sizes() -> dict[str, int]:
    return {"train": 11915, "val": 1000, "test": 1000, "test_unseen_templates": 500, "test_unseen_objects": 500}


@dataclass(frozen=True)
class DatasetConfig:
    # --- size and splits
    sizes: dict[str, int] = field(default_factory=_default_sizes)  # samples per split (after balancing)
    positive_fraction: float | None = 0.5  # share of label-1 samples per split; None keeps the natural ratio
    # --- scenes
    base_seed: int = 0
    candidates_per_scene: int = 4
    task_families: tuple[str, ...] | None = None  # None = all four families
    seen_template_groups: tuple[str, ...] = ("A",)
    heldout_template_groups: tuple[str, ...] = ("B",)
    # the train split's templates; None: seen_template_groups (val and the tests keep those, so adding "C", the
    # training-only paraphrases, changes the training instructions and not one evaluation sample)
    train_template_groups: tuple[str, ...] | None = None
    # green can, blue block: attributes seen, combinations not
    heldout_objects: tuple[str, ...] = ("7up can", "blue block")
    # --- candidates
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    # --- hindsight relabelling: in these splits, every executed candidate is also evaluated against every
    # other instruction the scene can host (``tasks.all_tasks``; the physics decides each label, as for the
    # original one) and up to ``hindsight_positives`` achieved / ``hindsight_negatives`` missed ones are
    # added as samples with the same image and trajectory (same-family instructions first).
    hindsight_splits: tuple[str, ...] = ()
    hindsight_positives: int = 2
    hindsight_negatives: int = 2
    # --- image twins: in these splits, a scene whose instruction names its objects by what they are (not
    # where) is re-made with the target (or the receptacle) and another object of its category trading
    # places, re-rendered, and every candidate executed there too: samples with the same instruction and
    # trajectory whose images differ, each labelled by the physics (``worker.SceneWorker.twin``).
    twin_splits: tuple[str, ...] = ()
    # --- scenes: None draws objects uniformly; p puts two objects of one category in a share p of scenes
    same_category_share: float | None = None
    # --- storage
    repo_id_prefix: str = "local/pmap-sim"
    fps: int = 10  # frames are waypoints; the timestamps carry no physical time
    # --- execution
    backend: str = "local"
    workers: int = 2
    batch_scenes: int = 64  # scenes scheduled per round (only affects how many extra scenes get simulated)
    ray_address: str | None = None  # None: start a local Ray cluster with ``workers`` CPUs

    def __post_init__(self):
        if not isinstance(self.sizes, dict) or not self.sizes:
            raise InvalidInputError(f"DatasetConfig.sizes must map split names to sizes; got {self.sizes!r}")
        unknown = sorted(set(self.sizes) - set(SPLIT_KINDS))
        if unknown:
            raise UnknownNameError(f"unknown split {unknown}; valid: {list(SPLIT_KINDS)}")
        bad = {k: v for k, v in self.sizes.items() if isinstance(v, bool) or not isinstance(v, int) or v < 0}
        if bad or sum(self.sizes.values()) == 0:
            raise InvalidInputError(f"DatasetConfig.sizes must be integers >= 0, not all zero; got {self.sizes}")
        pf = self.positive_fraction
        if pf is not None and not (0.0 < pf < 1.0):
            raise InvalidInputError(f"DatasetConfig.positive_fraction must be in (0, 1) or None; got {pf!r}")
        n = self.candidates_per_scene
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise InvalidInputError(f"DatasetConfig.candidates_per_scene must be an integer >= 1; got {n!r}")
        if self.task_families is not None:
            bad_f = sorted(set(self.task_families) - set(TASK_FAMILIES))
            if bad_f or not self.task_families:
                raise UnknownNameError(f"unknown task family {bad_f or '(empty)'}; valid: {list(TASK_FAMILIES)} or "
                                       "None")
        for key in ("seen_template_groups", "heldout_template_groups"):
            groups = getattr(self, key)
            if not groups or set(groups) - set(TEMPLATE_GROUPS):
                raise InvalidInputError(f"DatasetConfig.{key} must be a non-empty subset of {TEMPLATE_GROUPS}; got "
                                        f"{groups!r}")
        train_groups = self.train_template_groups
        if train_groups is not None and (not train_groups or set(train_groups) - set(TEMPLATE_GROUPS)):
            raise InvalidInputError(f"DatasetConfig.train_template_groups must be None or a non-empty subset of "
                                    f"{TEMPLATE_GROUPS}; got {train_groups!r}")
        if (self.sizes.get("test_unseen_templates", 0)
                and set(self.seen_template_groups) & set(self.heldout_template_groups)):
            raise InvalidInputError(f"seen_template_groups {self.seen_template_groups} and heldout_template_groups "
                                    f"{self.heldout_template_groups} overlap; the held-out split would not be held out")
        if (self.sizes.get("test_unseen_templates", 0) and train_groups is not None
                and set(train_groups) & set(self.heldout_template_groups)):
            raise InvalidInputError(f"train_template_groups {train_groups} and heldout_template_groups "
                                    f"{self.heldout_template_groups} overlap; the held-out split would not be held out")
        names = {o.name for o in CATALOGUE}
        bad_o = sorted(set(self.heldout_objects) - names)
        if bad_o:
            raise UnknownNameError(f"unknown heldout object {bad_o}; catalogue: {sorted(names)}")
        if self.sizes.get("test_unseen_objects", 0) and not self.heldout_objects:
            raise InvalidInputError("test_unseen_objects needs at least one name in heldout_objects")
        for key in ("hindsight_splits", "twin_splits"):
            bad_h = sorted(set(getattr(self, key)) - set(SPLIT_KINDS))
            if bad_h:
                raise UnknownNameError(f"unknown split {bad_h} in {key}; valid: {list(SPLIT_KINDS)}")
        sc = self.same_category_share
        if sc is not None and (isinstance(sc, bool) or not isinstance(sc, (int, float)) or not 0.0 <= sc <= 1.0):
            raise InvalidInputError(f"DatasetConfig.same_category_share must be in [0, 1] or None; got {sc!r}")
        for key in ("hindsight_positives", "hindsight_negatives"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InvalidInputError(f"DatasetConfig.{key} must be an integer >= 0; got {v!r}")
        if self.backend not in BACKENDS:
            raise UnknownNameError(f"unknown backend {self.backend!r}; valid: {list(BACKENDS)}")
        for key in ("workers", "batch_scenes", "fps"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InvalidInputError(f"DatasetConfig.{key} must be an integer >= 1; got {v!r}")
        if not isinstance(self.sampler, SamplerConfig):
            raise InvalidInputError(f"DatasetConfig.sampler must be a SamplerConfig; got {type(self.sampler).__name__}")

    @property
    def splits(self) -> tuple[str, ...]:
        return tuple(s for s in SPLIT_KINDS if self.sizes.get(s, 0) > 0)

    def quotas(self, split: str) -> tuple[int, int]:
        """(label-1, label-0) samples wanted in ``split``; with ``positive_fraction`` None, (size, -1)."""
        n = self.sizes.get(split, 0)
        if self.positive_fraction is None:
            return n, -1
        pos = int(round(n * self.positive_fraction))
        return pos, n - pos

    def replace(self, **changes) -> DatasetConfig:
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return DatasetConfig(**values)

    @classmethod
    def from_dict(cls, d: dict) -> DatasetConfig:
        d = dict(d or {})
        sampler = d.get("sampler")
        if isinstance(sampler, dict) and isinstance(sampler.get("rates"), dict):  # YAML may write a rate as 1
            d["sampler"] = {**sampler, "rates": {str(k): float(v) for k, v in sampler["rates"].items()}}
        return from_dict(cls, d)

    @classmethod
    def from_yaml(cls, path: str | Path) -> DatasetConfig:
        """A file, or the name of a shipped config (``configs/dataset/default.yaml``, ``reranker.resources``)."""
        return cls.from_dict(read_yaml(config_path(path)))

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["sampler"] = {f.name: getattr(self.sampler, f.name) for f in fields(self.sampler)}
        for k, v in list(d.items()):
            if isinstance(v, tuple):
                d[k] = list(v)
        return d
