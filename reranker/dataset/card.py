"""The dataset card (README.md) of a generated PMAP dataset: how it was made, what it holds."""

from __future__ import annotations

import json

from reranker.dataset.stats import figures, markdown


def dataset_card(config, split: str | None, episodes: list[dict], code: dict | None = None) -> str:
    """The card; ``code`` (``generate.code_version()``) names the code and library versions the samples were made with:
    the same config on other versions of the simulation libraries gives other samples."""
    fig = figures(episodes) if episodes else None
    made_with = "" if code is None else (
        f"- Made with: reranker {code['reranker']} (source fingerprint `{code['source_sha256']}`), "
        + ", ".join(f"{k} {v}" for k, v in code["libraries"].items())
        + "; `benchmarks/check_dataset_repro.py` simulates the cached scenes again to check an installation.\n")
    where = f"split `{split}`" if split else "all splits"
    train_templates = ("" if getattr(config, "train_template_groups", None) is None else
                       f", the train split groups {list(config.train_template_groups)} (C: training-only paraphrases)")
    cfg = json.dumps(config.to_dict(), indent=1, default=str)
    return f"""---
license: apache-2.0
task_categories: [robotics]
tags: [LeRobot, PMAP, pre-manipulation-alignment]
---
# Simulated PMAP dataset ({where})

Samples for pre-manipulation alignment prediction (PMAP): a pre-manipulation egocentric image, an
instruction, a planned end-effector trajectory, and whether executing that plan accomplishes the
instruction. It follows SP-RT-1-Traj (13,915 RT-1 samples) in content, but every label is measured:
each candidate was executed in the `TabletopPanda-v0` MuJoCo simulation from the same initial state
(Pinocchio IK, Ruckig timing, 50 Hz joint servos) and the task's success predicate decided the label.

## How it was generated
- Scenes: `env.reset(seed)` with the seed derived from `(base_seed, scene index)`; one egocentric
  224x224 image per scene, rendered before anything moves.
- Candidates: `policies.vla_sampler.VLALikeSampler` (the scripted expert's plan, with noise, or
  turned into a named failure family: grounding, referring-expression and action-comprehension errors,
  grasp misses, release errors, rotated grasps, paths through the table, out-of-reach and too-fast
  paths), {config.candidates_per_scene} per scene, each executed; the feasibility checker's report is
  stored next to the executed outcome.
- Splits by scene (no scene in two splits); `test_unseen_templates` uses held-out instruction
  templates (groups {list(config.heldout_template_groups)}), `test_unseen_objects` tasks on held-out
  objects {list(config.heldout_objects)}, which never appear in the other splits. The other splits use the
  seen templates (groups {list(config.seen_template_groups)}){train_templates}.
- Hindsight relabelling in splits {list(config.hindsight_splits) or "(none)"}: each executed candidate is
  also evaluated against every other instruction its scene can host (the same success predicates, on the
  same physics, with per-object event tracking); up to {config.hindsight_positives} achieved and
  {config.hindsight_negatives} missed ones per candidate are added as samples (`hindsight` true), so the same
  image and trajectory appear with instructions they do and do not accomplish.
- Image twins in splits {list(config.twin_splits) or "(none)"}: a scene whose instruction names its objects by
  what they are (not where they are) is re-made with the target, or the receptacle, and another object of
  its category trading places, re-rendered, and every candidate executed there as well (`twin` true, the
  two names in `swap`): the same instruction and trajectory with another image, labelled by the physics.
- Scenes: {"objects drawn uniformly" if config.same_category_share is None else
           f"two objects of one category in a share {config.same_category_share} of the scenes"}.
- Balance: label-1 fraction {config.positive_fraction} per split (samples taken in scene order until each
  class quota is full).
- Command: `reranker generate-dataset --config <yaml> --out <dir>`.
{made_with}
## Format
LeRobotDataset v3.0, one dataset per split, one episode per sample; frames are the trajectory's
waypoints; `action` = waypoint (x, y, z [m], qx, qy, qz, qw, gripper in [0, 1]); `observation.image`
= the pre-manipulation image in frame 0 (black afterwards); `observation.state` = robot state at
planning time; `label` int64; task = instruction; `meta/pmap_episodes.jsonl` holds the per-episode
metadata. Read with `reranker.dataset.pmap.PMAPLeRobotDataset(root)`.

## Figures
{markdown(fig) if fig else "(no samples)"}
## Configuration
```json
{cfg}
```
"""
