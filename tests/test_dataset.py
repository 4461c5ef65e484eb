"""Dataset generation: determinism, resume equivalence, parallel = serial, splits, balance, bad configs."""

import numpy as np
import pytest

from reranker.dataset.config import DatasetConfig
from reranker.dataset.generate import generate
from reranker.dataset.worker import scene_seed, scene_split
from reranker.errors import InvalidInputError, UnknownNameError

TINY = DatasetConfig(sizes={"train": 4, "val": 2, "test_unseen_objects": 2}, candidates_per_scene=2, backend="serial",
                     workers=1, batch_scenes=3, base_seed=5)


def signature(summary) -> dict:
    """What the dataset would hold, per split: (scene seed, candidate, family, label, trajectory bytes)."""
    out = {}
    for split, pairs in summary["selector"].samples.items():
        out[split] = [(r.seed, k, r.candidates[k].family, r.candidates[k].label, r.instruction,
                       r.candidates[k].trajectory.tobytes(), r.image.tobytes()) for r, k, _ in pairs]
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return generate(TINY, tmp_path_factory.mktemp("ref"), write=False, progress=False)


def test_sizes_balance_and_split_disjointness(reference):
    sel = reference["selector"]
    for split, pairs in sel.samples.items():
        assert len(pairs) == TINY.sizes[split]
        labels = [r.candidates[k].label for r, k, _ in pairs]
        assert sum(labels) == TINY.quotas(split)[0]  # 1:1
    scenes = {s: {r.index for r, *_ in pairs} for s, pairs in sel.samples.items()}
    assert not scenes["train"] & scenes["val"] and not scenes["train"] & scenes["test_unseen_objects"]
    for r, *_ in sel.samples["test_unseen_objects"]:
        assert {r.target, r.reference} & set(TINY.heldout_objects)
    for split in ("train", "val"):
        for r, *_ in sel.samples[split]:
            assert not {o["name"] for o in r.objects} & set(TINY.heldout_objects)
            assert r.template_group in TINY.seen_template_groups


def test_train_template_groups_change_the_train_instructions_only(reference, tmp_path):
    """``train_template_groups``: the train split draws its instructions from those groups; its scenes, candidates
    and labels, and every sample of the other splits, stay those of the default groups."""
    more = generate(TINY.replace(train_template_groups=("C",)), tmp_path / "more", write=False, progress=False)
    ref, new = signature(reference), signature(more)
    for split in ref:
        if split == "train":
            assert [x[:4] + x[5:] for x in new[split]] == [x[:4] + x[5:] for x in ref[split]]  # all but the text
            assert {r.template_group for r, *_ in more["selector"].samples[split]} == {"C"}
            assert all(a[4] != b[4] for a, b in zip(new[split], ref[split], strict=True))
        else:
            assert new[split] == ref[split]


def test_same_seed_same_samples_and_resume(reference, tmp_path):
    out = tmp_path / "resumed"
    part = generate(TINY, out, write=False, progress=False, max_scenes=2)  # "interrupted" after 2 scenes
    assert not part["complete"]
    resumed = generate(TINY, out, write=False, progress=False)
    assert resumed["simulated"] > 0
    assert signature(resumed) == signature(reference)
    again = generate(TINY, out, write=False, progress=False)  # everything cached: nothing simulated
    assert again["simulated"] == 0 and signature(again) == signature(reference)


def test_process_pool_equals_serial(reference, tmp_path):
    par = generate(TINY.replace(backend="local", workers=2), tmp_path / "pool", write=False, progress=False)
    assert signature(par) == signature(reference)


def test_seeds_and_splits_are_pure_functions():
    assert scene_seed(0, 7) == scene_seed(0, 7) != scene_seed(1, 7)
    splits = [scene_split(TINY, i) for i in range(300)]
    assert splits == [scene_split(TINY, i) for i in range(300)]
    frac = np.mean([s == "train" for s in splits])
    assert 0.35 < frac < 0.65  # proportional to the sizes (4 of 8)


@pytest.mark.parametrize("bad, match", [
    ({"sizes": {"train": 10, "holdout": 3}}, "unknown split"),
    ({"sizes": {"train": -1}}, "integers >= 0"),
    ({"candidates_per_scene": 0}, "candidates_per_scene must be an integer >= 1"),
    ({"positive_fraction": 1.5}, "positive_fraction"),
    ({"backend": "dask"}, "unknown backend"),
    ({"heldout_objects": ("unicorn",)}, "unknown heldout object"),
    ({"task_families": ("juggle",)}, "unknown task family"),
    ({"seen_template_groups": ("A", "B")}, "overlap"),
    ({"train_template_groups": ("A", "B")}, "train_template_groups .* overlap"),
    ({"train_template_groups": ("A", "E")}, "train_template_groups must be None or a non-empty subset"),
    ({"hindsight_splits": ("training",)}, "unknown split .* in hindsight_splits"),
    ({"hindsight_negatives": -1}, "hindsight_negatives must be an integer >= 0"),
])
def test_bad_config_rejected(bad, match):
    with pytest.raises((InvalidInputError, UnknownNameError), match=match):
        DatasetConfig(**bad)


def test_yaml_configs_load_and_reject_unknown_keys(tmp_path):
    d = DatasetConfig.from_yaml("configs/dataset/default.yaml")
    assert sum(d.sizes[s] for s in ("train", "val", "test")) == 13915 and d.positive_fraction == 0.5
    DatasetConfig.from_yaml("configs/dataset/tiny.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("sizes: {train: 2}\nsampler: {rates: {correct: 1.0, teleport: 0.5}}\n")
    with pytest.raises(UnknownNameError, match="teleport"):
        DatasetConfig.from_yaml(p)
    p.write_text("sizez: {train: 2}\n")
    with pytest.raises(UnknownNameError, match="sizez"):
        DatasetConfig.from_yaml(p)


def test_hindsight_relabels_share_the_execution_and_keep_the_balance(tmp_path):
    cfg = TINY.replace(sizes={"train": 8, "val": 2}, hindsight_splits=("train",), hindsight_positives=1,
                       hindsight_negatives=2)
    summary = generate(cfg, tmp_path, progress=False)
    train, val = summary["selector"].samples["train"], summary["selector"].samples["val"]
    assert all(j is None for _, _, j in val)  # relabelling only where configured
    relabels = [(r, k, j) for r, k, j in train if j is not None]
    assert relabels, "no hindsight sample was selected"
    labels = []
    for r, k, j in train:
        c = r.candidates[k]
        labels.append(c.label if j is None else c.hindsight[j]["label"])
        if j is not None:
            h = c.hindsight[j]
            assert h["instruction"] != r.instruction and h["template_group"] in cfg.seen_template_groups
            assert (h["task_family"], h["target"], h["reference"], h["direction"]) != (
                r.task_family, r.target, r.reference, r.direction)
            if c.failure_reason == "infeasible":
                assert h["label"] == 0
    assert sum(labels) == cfg.quotas("train")[0]  # still 1:1
    for r, k, _ in train:  # every candidate carries its relabels; few achieve another instruction
        hs = r.candidates[k].hindsight
        assert hs and sum(h["label"] for h in hs) <= len(hs) // 2
    from reranker.dataset.pmap import PMAPLeRobotDataset

    ds = PMAPLeRobotDataset(tmp_path / "train")  # what the trainer reads: the relabelled instruction and label
    for i, (r, k, j) in enumerate(train):
        s = ds[i]
        assert s.label == labels[i] and s.metadata["hindsight"] == str(j is not None)
        assert s.instruction == (r.instruction if j is None else r.candidates[k].hindsight[j]["instruction"])
    groups = ds.ranking_groups()  # one decision per group: the same image and instruction, other trajectories
    assert len(groups) == len(ds) and len(set(groups)) < len(groups)
    for g in set(groups):
        members = [i for i, x in enumerate(groups) if x == g]
        assert len({ds[i].instruction for i in members}) == 1 and len({ds.image(i).tobytes() for i in members}) == 1
        assert len({train[i][0].index for i in members}) == 1


def test_round_size_shrinks_near_the_end():
    """Full rounds while much is missing, about a quarter scene per missing sample near the end, and never
    fewer than two scenes per worker."""
    from reranker.dataset.generate import Selector, round_size

    cfg = DatasetConfig(sizes={"train": 1000, "val": 100}, batch_scenes=64, workers=2)
    sel = Selector(cfg)
    assert round_size(cfg, sel) == 64
    sel.want = {"train": [10, 0], "val": [0, 30]}
    assert round_size(cfg, sel) == 10  # 40 missing samples / 4 per scene
    sel.want = {"train": [1, 0], "val": [0, 0]}
    assert round_size(cfg, sel) == 4  # two per worker


def test_image_twins_trade_two_objects_and_are_labelled_by_the_physics(tmp_path):
    """Twins: the same instruction and trajectory, two objects of one category traded places, a new image;
    a trajectory that goes to one place cannot accomplish the instruction in both scenes."""
    cfg = TINY.replace(sizes={"train": 12}, twin_splits=("train",), same_category_share=1.0, base_seed=11)
    summary = generate(cfg, tmp_path, progress=False)
    train = summary["selector"].samples["train"]
    twins = [(r, k) for r, k, j in train if j == "twin"]
    assert twins, "no twin sample was selected"
    for r, k in twins:
        t = r.twin
        before = {o["name"]: o for o in r.objects}
        after = {o["name"]: o for o in t.objects}
        a, b = t.swap
        assert before[a]["category"] == before[b]["category"] and r.target in t.swap or r.reference in t.swap
        for x, y in ((a, b), (b, a)):  # each now rests where the other was
            np.testing.assert_allclose(after[x]["init_pos"][:2], before[y]["init_pos"][:2], atol=5e-3)
        assert not np.array_equal(t.image, r.image)
        assert not (r.candidates[k].label == 1 and t.labels[k] == 1)
    from reranker.dataset.pmap import PMAPLeRobotDataset

    ds = PMAPLeRobotDataset(tmp_path / "train")
    for i, (r, k, j) in enumerate(train):
        s = ds[i]
        assert s.metadata["twin"] == str(j == "twin")
        assert s.instruction == (r.instruction if j in (None, "twin") else r.candidates[k].hindsight[j]["instruction"])
        np.testing.assert_array_equal(s.image, r.twin.image if j == "twin" else r.image)
        np.testing.assert_array_equal(s.trajectory, r.candidates[k].trajectory)


def test_generation_libraries_are_pinned_to_what_is_installed():
    """A scene record depends on the simulation libraries' exact versions (MuJoCo 4.1.0 and 4.2.0 give other
    trajectories and labels from the same seeds: benchmarks/results/dataset_repro.md), so pyproject.toml pins each
    of ``GENERATION_LIBRARIES`` and the environment holds exactly that version."""
    import importlib.metadata
    import re
    import tomllib
    from pathlib import Path

    from reranker.dataset.generate import GENERATION_LIBRARIES

    project = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())["project"]
    pins = {}
    for dep in project["dependencies"]:
        m = re.fullmatch(r"\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s;,]+)\s*(?:;.*)?", dep)
        if m:
            pins[m.group(1).lower().replace("_", "-")] = m.group(2)
    for lib in GENERATION_LIBRARIES:
        assert lib in pins, f"{lib} is not pinned with == in pyproject.toml: {project['dependencies']}"
        assert importlib.metadata.version(lib) == pins[lib], lib


def test_cached_scenes_simulate_again_to_the_same_records(tmp_path):
    """benchmarks/check_dataset_repro.py: every cached scene of a generated dataset simulates again to a record
    equal in every field, and a cached record that says another label is caught."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import check_dataset_repro as repro

    generate(TINY, tmp_path / "d", write=False, progress=False)
    repro._init(str(tmp_path / "d"))
    cache, _ = repro._WORKER
    cached = sorted(int(p.stem) for p in cache.dir.glob("*.npz"))
    assert len(cached) >= 4
    results = [repro._check(i) for i in cached]
    assert all(diffs == [] for _, diffs, _ in results), results
    ok = [i for i, _, labels in results if labels.get("candidate labels")]
    rec = cache.load(ok[0])
    rec.candidates[1].label ^= 1
    rec.candidates[0].trajectory = rec.candidates[0].trajectory + np.float32(1e-6)
    cache.save(rec)
    _, diffs, labels = repro._check(ok[0])
    assert diffs == ["candidates.0.trajectory", "candidates.1.label"]
    assert labels["candidate labels changed"] == 1
