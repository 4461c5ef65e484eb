"""LeRobotDataset round trip of generated samples, the scorer interface, and the real-data importer."""

import json

import numpy as np
import pytest
from PIL import Image

from reranker.dataset.config import DatasetConfig
from reranker.dataset.generate import generate
from reranker.dataset.importer import ImportConfig, import_lerobot, read_labels, trajectory_from_frames
from reranker.dataset.pmap import PMAPLeRobotDataset, load_split
from reranker.errors import InvalidInputError

TINY = DatasetConfig(sizes={"train": 3, "val": 1}, positive_fraction=None, candidates_per_scene=2,
                     backend="serial", workers=1, batch_scenes=2, base_seed=11)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("pmap")
    summary = generate(TINY, out, progress=False)
    return out, summary


def test_round_trip_through_lerobot_dataset(generated):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, summary = generated
    pairs = summary["selector"].samples["train"]
    raw = LeRobotDataset("local/pmap-sim-train", root=out / "train")  # plain LeRobot, offline
    assert raw.meta.info["codebase_version"] == "v3.0" and raw.num_episodes == len(pairs)
    ds = PMAPLeRobotDataset(out / "train")
    assert len(ds) == len(pairs)
    from reranker.scorer.attributes import intent_name
    from reranker.scorer.config import INTENTS

    for i, (rec, k, j) in enumerate(pairs):
        s = ds[i]
        c = rec.candidates[k]
        np.testing.assert_array_equal(s.image, rec.image)  # PNG is lossless
        np.testing.assert_allclose(s.trajectory, c.trajectory, atol=1e-7)
        assert s.instruction == rec.instruction and s.label == c.label
        assert s.metadata["candidate_family"] == c.family and s.metadata["scene_seed"] == str(rec.seed)
        assert intent_name(s.metadata) in INTENTS  # what the intent heads learn: the family, a push's direction
        if j is None:
            assert s.metadata["direction"] == str(rec.direction) and s.metadata["task_family"] == rec.task_family
    card = (out / "train" / "README.md").read_text()
    assert "execute" in card.lower() and "generate-dataset" in card
    assert (out / "README.md").is_file()


def test_generated_cards_name_the_code_and_library_versions(generated):
    """A generated dataset's cards say which code and simulation libraries made the samples (another MuJoCo gives
    other samples from the same config)."""
    import importlib.metadata

    from reranker.dataset.generate import GENERATION_LIBRARIES, code_version

    out, _ = generated
    for card in (out / "README.md", out / "train" / "README.md"):
        text = card.read_text()
        assert f"source fingerprint `{code_version()['source_sha256']}`" in text
        for lib in GENERATION_LIBRARIES:
            assert f"{lib} {importlib.metadata.version(lib)}" in text, lib


def test_scorer_collate_accepts_samples(generated):
    from reranker.scorer.data import collate

    out, _ = generated
    ds = load_split("train", (224, 224), root=str(out))
    batch = collate([ds[i] for i in range(len(ds))], (224, 224))
    assert batch.images.shape == (len(ds), 224, 224, 3) and batch.trajectories.shape[2] == 8
    with pytest.raises(InvalidInputError, match="no split 'nope'"):
        load_split("nope", (224, 224), root=str(out))


def _write_source(root, n_episodes=4, T=6):
    """A small 'real robot' LeRobotDataset: camera, EE state (xyz, quat, gripper), delta actions."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {"observation.images.cam": {"dtype": "image", "shape": (32, 40, 3),
                                        "names": ["height", "width", "channels"]},
             "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
             "action": {"dtype": "float32", "shape": (7,), "names": None}}
    ds = LeRobotDataset.create("test/robot", fps=5, features=feats, root=root, use_videos=False, image_writer_threads=0)
    rng = np.random.default_rng(0)
    states = []
    for e in range(n_episodes):
        p = np.array([0.5, 0.0, 0.3]) + rng.normal(0, 0.02, 3)
        ep = []
        for t in range(T):
            dp = np.array([0.01, -0.005 * e, -0.01])
            state = np.concatenate([p, [1.0, 0.0, 0.0, 0.0], [t / (T - 1)]]).astype(np.float32)
            img = np.full((32, 40, 3), 40 * e + t, np.uint8)
            ds.add_frame({"observation.images.cam": img, "observation.state": state,
                          "action": np.concatenate([dp, [0, 0, 0], [t / (T - 1)]]).astype(np.float32),
                          "task": f"move the block {e}"})
            ep.append(state)
            p = p + dp
        ds.save_episode()
        states.append(np.stack(ep))
    ds.finalize()
    return states


def test_import_from_lerobot_dataset(tmp_path):
    states = _write_source(tmp_path / "src")
    labels = tmp_path / "labels.csv"
    labels.write_text("episode_index,label\n0,1\n1,0\n3,1\n")  # episode 2 unlabelled: skipped
    n = import_lerobot("test/robot", tmp_path / "src", labels, tmp_path / "pmap")
    assert n == 3
    ds = PMAPLeRobotDataset(tmp_path / "pmap")
    assert [s.label for s in ds] == [1, 0, 1]
    s = ds[2]
    assert s.instruction == "move the block 3" and s.image.shape == (32, 40, 3)
    assert (s.image == 40 * 3).all()  # the first frame
    np.testing.assert_allclose(s.trajectory, states[3], atol=1e-6)
    # integrating the actions from the first state reproduces the recorded states here
    n = import_lerobot("test/robot", tmp_path / "src", labels, tmp_path / "pmap_act",
                       ImportConfig(trajectory_from="actions"))
    np.testing.assert_allclose(PMAPLeRobotDataset(tmp_path / "pmap_act")[2].trajectory, states[3], atol=1e-5)


def test_import_config_and_labels_errors(tmp_path):
    with pytest.raises(InvalidInputError, match="trajectory_from"):
        ImportConfig(trajectory_from="vibes")
    p = tmp_path / "l.json"
    p.write_text(json.dumps({"0": 2}))
    with pytest.raises(InvalidInputError, match="must be 0 or 1"):
        read_labels(p)
    with pytest.raises(InvalidInputError, match="needs the 'observation.state'"):
        trajectory_from_frames(None, None, ImportConfig())


def test_writer_rejects_existing_root_and_bad_image(tmp_path):
    from reranker.dataset.lerobot_io import PMAPWriter

    with pytest.raises(InvalidInputError, match="exists"):
        PMAPWriter(tmp_path, "local/x")
    w = PMAPWriter(tmp_path / "new", "local/x", image_size=(8, 8))
    with pytest.raises(InvalidInputError, match="uint8"):
        w.image_path(np.zeros((8, 8, 3), np.float32))
    Image  # noqa: B018 - PIL is a dependency of the writer


def test_fast_episode_save_writes_what_lerobot_writes(tmp_path):
    """The writer's Arrow fast path produces the same files as LeRobot's own episode save (the parquet
    schemas differ only in ``datasets``' in-memory fingerprint)."""
    import pyarrow.parquet as pq

    from reranker.dataset.lerobot_io import PMAPWriter

    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (16, 16, 3), dtype=np.uint8) for _ in range(3)]
    episodes = [(images[k // 2], rng.normal(size=8), rng.normal(size=(int(rng.integers(5, 12)), 8)), k % 2,
                 ("pick up the can", "put the block in the bowl")[k % 3 == 0]) for k in range(6)]
    roots = {}
    for fast in (False, True):
        w = PMAPWriter(tmp_path / str(fast), "local/eq", image_size=(16, 16), fast=fast)
        for k, (im, state, traj, label, text) in enumerate(episodes):
            w.add(im, state, traj, label, text, {"k": k}, image_id=k // 2)
        w.close()
        roots[fast] = tmp_path / str(fast)
    for f in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        a, b = pq.read_table(roots[False] / f), pq.read_table(roots[True] / f)
        assert a.schema.equals(b.schema) and a.equals(b), f
    for f in ("meta/info.json", "meta/stats.json"):
        assert json.loads((roots[False] / f).read_text()) == json.loads((roots[True] / f).read_text()), f
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/eq", root=roots[True])
    assert ds.num_episodes == 6 and len(ds) == sum(len(e[2]) for e in episodes)
    first = ds[int(ds.meta.episodes["dataset_from_index"][3])]
    assert int(first["label"]) == 1 and first["task"] == episodes[3][4]
    np.testing.assert_allclose(first["action"].numpy(), episodes[3][2][0].astype(np.float32))


def test_samples_record_every_object_and_train_a_glimpse_model(generated, tmp_path):
    """Every sample names the scene's objects, their positions and attributes; a glimpse scorer with attribute
    heads (full-resolution input, resized inside the model) trains a step on the generated LeRobot dataset and
    evaluates with the input-reliance variants."""
    from reranker.scorer.config import load_config
    from reranker.scorer.evaluate import RELIANCE_VARIANTS, evaluate_checkpoint
    from reranker.scorer.train import train

    out, summary = generated
    ds = load_split("train", (224, 224), root=str(out))
    rec = summary["selector"].samples["train"][0][0]
    s = ds[0]
    assert s.image.shape == (224, 224, 3)
    recorded = dict(item.split("=") for item in s.metadata["objects_xyz"].split(";"))
    assert set(recorded) == {o["name"] for o in rec.objects} and s.metadata["target"] in recorded
    cfg = load_config("configs/scorer/tiny.yaml",
                      {"model": {"glimpse": {"enabled": True},
                                 "attributes": {"enabled": True, "glimpse_targets": "footprint"}},
                                                   "train": {"epochs": 1, "batch_size": 2}})
    assert set(s.metadata["objects_attr"].split(";")) == {f"{o['name']}={o['colour']},{o['category']}"
                                                          for o in rec.objects}
    from envs.tabletop.catalogue import get_object

    radius = dict(item.split("=") for item in s.metadata["objects_radius"].split(";"))  # footprint targets
    assert {k: float(v) for k, v in radius.items()} == pytest.approx(
        {o["name"]: get_object(o["name"]).footprint_radius for o in rec.objects}, abs=1e-4)
    assert all(o["radius"] == get_object(o["name"]).footprint_radius for o in rec.objects)  # recorded
    assert cfg.input_image_size == (224, 224) and cfg.encoders.image_size == (32, 32)
    val = load_split("val", (224, 224), root=str(out))
    res = train(cfg, ds, val, tmp_path / "run", progress=False, log=lambda *a: None)
    assert np.isfinite(res.history[-1]["train_loss"])
    ev = evaluate_checkpoint(res.best_dir, val)
    assert set(RELIANCE_VARIANTS) <= set(ev["reliance"]) and ev["reliance"]["n"] == len(val)


def test_feature_statistics_equal_lerobots_bit_for_bit():
    """``fast_feature_stats`` (the writer's per-episode statistics) returns LeRobot's ``get_feature_stats`` exactly:
    the same keys, dtypes, shapes and bits, on trajectories, constant columns (a zero histogram step in float32),
    integer counters, values on bin edges, non-finite values and images of more pixels than histogram bins."""
    import lerobot.datasets.compute_stats as cs

    from reranker.dataset.lerobot_io import fast_feature_stats

    rng = np.random.default_rng(0)
    cases = []
    for k in range(60):
        n, d = int(rng.integers(1, 120)), int(rng.integers(1, 9))
        a = [rng.normal(size=(n, d)).astype(np.float32), rng.normal(size=(n, d)) * 10.0 ** rng.integers(-6, 7),
             np.tile(rng.normal(size=(1, d)).astype(np.float32) * 1e4, (n, 1)), np.arange(n) + 10**6,
             np.round(rng.normal(size=(n, d)), 1), (rng.integers(0, 2, size=(n, d)) * 1e6).astype(np.float32)][k % 6]
        cases.append((a, 0, a.ndim == 1))
    cases.append((np.array([[0.0, 1.0], [np.nan, 2.0], [3.0, np.inf]]), 0, False))
    cases.append((rng.normal(size=(6000, 3)).astype(np.float32), 0, False))
    cases.append((rng.integers(0, 256, (1, 3, 96, 96)).astype(np.uint8), (0, 2, 3), True))
    for a, axis, keepdims in cases:
        ref, new = cs.get_feature_stats(a, axis=axis, keepdims=keepdims), fast_feature_stats(a, axis, keepdims)
        assert list(ref) == list(new)
        for key in ref:
            assert ref[key].dtype == new[key].dtype and ref[key].shape == new[key].shape, (key, a.dtype, a.shape)
            assert np.array_equal(ref[key], new[key], equal_nan=True), (key, a.dtype, a.shape)
