"""Untrusted files (issue 16): checkpoints whose digest covers config and calibration, validated calibration,
no remote code unless asked, no pickled encoder weights, and dataset resume state that is data, never
pickle, and never mixes two runs."""

import json
import shutil
import warnings

import numpy as np
import pytest

from reranker.dataset.config import DatasetConfig
from reranker.dataset.generate import RUN_FILE, generate
from reranker.decision import Reranker
from reranker.errors import CheckpointError, RerankerWarning, ResumeError
from reranker.robustness.faults import (
    MARKER,
    _config_edit,
    _evil_model_dir,
    _forge,
    _model_edit,
    _pickled_dinov2_dir,
    _planted_pickle,
)
from reranker.scorer.checkpoint import embed_calibration, read_calibration, upgrade_checkpoint
from reranker.scorer.model import load_model


@pytest.fixture
def ckpt(tiny_checkpoint, tmp_path):
    d = tmp_path / "ckpt"
    shutil.copytree(tiny_checkpoint, d)
    return d


def _quiet_load(d):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RerankerWarning)
        return Reranker.from_pretrained(d)


def test_the_digest_covers_the_embedded_config_and_calibration(ckpt):
    from safetensors.torch import load_file, safe_open, save_file

    embed_calibration(ckpt, {"temperature": 2.5})
    assert _quiet_load(ckpt).temperature == 2.5
    assert json.loads((ckpt / "calibration.json").read_text())["temperature"] == 2.5
    f = ckpt / "model.safetensors"
    with safe_open(str(f), framework="pt") as fh:
        meta = dict(fh.metadata())
    tensors = load_file(str(f))
    for key, value in (("config", meta["config"].replace('"max_text_tokens": 32', '"max_text_tokens": 31')),
                       ("calibration", json.dumps({"temperature": 9.0})), ("new_field", "x")):
        save_file(tensors, str(f), metadata={**meta, key: value})  # the recorded sha256 kept
        with pytest.raises(CheckpointError, match="corrupt or was edited: tensor and metadata digest"):
            Reranker.from_pretrained(ckpt)
    save_file(tensors, str(f), metadata=meta)
    assert _quiet_load(ckpt).temperature == 2.5


@pytest.mark.parametrize("text, match", [
    ('{"temperature": Infinity}', "not valid JSON"), ('{"temperature": 1e400}', "finite number"),
    ('{"temperature": -1}', "finite number"), ('{"temperature": "3"}', "finite number"),
    ('{"T": 3}', "'temperature'"), ("[", "not valid JSON"), ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("[2.0]", "must be a JSON object"),
    ('{"temperature": 3.0}', "disagrees with the calibration the weights carry"),
])
def test_calibration_json_is_validated(ckpt, text, match):
    embed_calibration(ckpt, {"temperature": 2.5})
    (ckpt / "calibration.json").write_text(text)
    with pytest.raises(CheckpointError, match=match):
        Reranker.from_pretrained(ckpt)


def test_missing_calibration_is_said_loudly_and_a_planted_one_refused(ckpt):
    with pytest.warns(RerankerWarning, match="has no calibration: p\\(aligned\\) is used uncalibrated"):
        rr = Reranker.from_pretrained(ckpt)
    assert rr.calibration is None and rr.temperature == 1.0
    (ckpt / "calibration.json").write_text('{"temperature": 0.5}')  # added after the digest was made
    with pytest.raises(CheckpointError, match="not covered by the checkpoint's digest"):
        Reranker.from_pretrained(ckpt)


def test_config_json_that_is_not_utf8_or_nested_too_deep_is_refused(ckpt):
    (ckpt / "config.json").write_bytes(b'{"model": "\xff"}')
    with pytest.raises(CheckpointError, match="not valid UTF-8"):
        load_model(ckpt)
    (ckpt / "config.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(CheckpointError, match="nested too deeply"):
        load_model(ckpt)


def test_version_1_checkpoints_load_with_a_warning_and_upgrade(ckpt):
    from safetensors.torch import load_file, safe_open, save_file

    from reranker.scorer.checkpoint import tensor_digest

    f = ckpt / "model.safetensors"
    with safe_open(str(f), framework="pt") as fh:
        meta = dict(fh.metadata())
    tensors = load_file(str(f))
    save_file(tensors, str(f), metadata={**meta, "version": "1", "sha256": tensor_digest(tensors)})
    (ckpt / "calibration.json").write_text('{"temperature": 1.5}')
    with pytest.warns(RerankerWarning, match="version-1 checkpoint: its digest covers the tensors only"):
        assert Reranker.from_pretrained(ckpt).temperature == 1.5
    upgrade_checkpoint(ckpt)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_model(ckpt)
        assert read_calibration(ckpt)["temperature"] == 1.5
    assert all((load_file(str(f))[k] == v).all() for k, v in tensors.items())


def test_the_shipped_checkpoint_is_version_2_and_calibrated():
    from reranker.decision import DEFAULT_CHECKPOINT

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_model(DEFAULT_CHECKPOINT)
    fitted = json.loads((DEFAULT_CHECKPOINT / "metrics.json").read_text())["calibration"]["temperature"]
    assert read_calibration(DEFAULT_CHECKPOINT)["temperature"] == pytest.approx(fitted, abs=1e-9) != 1.0


def test_a_config_asking_for_a_huge_model_is_refused_before_allocating_it(ckpt):
    """A forged config (digest recomputed) with d_model = d_ff = 2^20 would need ~10^13 bytes (torch would fail to
    allocate them): refused from the shapes on torch's meta device, before any of it is allocated."""
    (ckpt / "config.json").unlink()
    _forge(ckpt, _model_edit(d_model=2**20, d_ff=2**20))
    with pytest.raises(CheckpointError, match="does not fit its config: .*shape mismatches"):
        load_model(ckpt)[1](_spec(ckpt))


def _spec(ckpt):
    from reranker.scorer.config import load_config
    from reranker.scorer.model import build_extractor, feature_spec

    return feature_spec(load_config("configs/scorer/tiny.yaml"),
                        build_extractor(load_config("configs/scorer/tiny.yaml")))


def test_a_checkpoint_cannot_run_the_code_of_an_encoder_folder(ckpt, tmp_path):
    """A crafted checkpoint (digest recomputed) names a folder with custom model code as its Stella encoder:
    refused with a CheckpointError, and the code never runs unless the caller passes trust_remote_code."""
    evil = _evil_model_dir(tmp_path / "evil")
    (ckpt / "config.json").unlink()
    _forge(ckpt, _config_edit(text="stella", text_path=str(evil)))
    with pytest.raises(CheckpointError, match="ships its own Python code, which runs only with trust_remote_code"):
        _quiet_load(ckpt)
    assert not (evil / MARKER).exists()


def test_a_dinov2_folder_with_pickled_weights_is_refused(ckpt, tmp_path):
    dino = _pickled_dinov2_dir(tmp_path / "dino")
    assert (dino / "pytorch_model.bin").is_file()
    (ckpt / "config.json").unlink()
    _forge(ckpt, _config_edit(image="dinov2", image_path=str(dino)))
    with pytest.raises(CheckpointError, match=r"weights are pickled \(pytorch_model.bin\)"):
        _quiet_load(ckpt)


TINY = DatasetConfig(sizes={"train": 4, "val": 2}, candidates_per_scene=2, backend="serial", workers=1,
                     batch_scenes=3, base_seed=5)


def test_resume_state_is_data_and_a_planted_pickle_never_runs(tmp_path):
    out = tmp_path / "ds"
    generate(TINY, out, write=False, progress=False, max_scenes=1)
    scenes = out / ".work" / "scenes"
    assert [f.suffix for f in scenes.iterdir()] == [".npz"]
    with np.load(next(scenes.iterdir()), allow_pickle=False) as z:  # readable without pickle
        assert {"image", "q_start", "meta", "trajectory_0"} <= set(z.files)
    _planted_pickle(scenes / "0000001.pkl", out / MARKER)
    generate(TINY, out, write=False, progress=False, max_scenes=1)
    assert not (out / MARKER).exists()
    next(scenes.glob("*.npz")).write_bytes(b"PK\x03\x04 broken")
    with pytest.raises(ResumeError, match="unreadable or not a scene record.*delete it"):
        generate(TINY, out, write=False, progress=False)


def test_resume_refuses_another_config_or_code_and_says_why(tmp_path):
    out = tmp_path / "ds"
    generate(TINY, out, write=False, progress=False, max_scenes=1)
    with pytest.raises(ResumeError, match="config.base_seed: then 5, now 6"):
        generate(TINY.replace(base_seed=6), out, write=False, progress=False, max_scenes=1)
    generate(TINY.replace(workers=2, batch_scenes=4), out, write=False, progress=False, max_scenes=1)  # how, not what
    rec = json.loads((out / ".work" / RUN_FILE).read_text())
    rec["code"]["source_sha256"] = "0" * 16
    (out / ".work" / RUN_FILE).write_text(json.dumps(rec))
    with pytest.raises(ResumeError, match="code.source_sha256: then '0000000000000000'"):
        generate(TINY, out, write=False, progress=False, max_scenes=1)
    old = tmp_path / "old" / ".work" / "scenes"
    old.mkdir(parents=True)
    (old / "0000000.pkl").write_bytes(b"")
    with pytest.raises(ResumeError, match="no run.json"):
        generate(TINY, tmp_path / "old", write=False, progress=False, max_scenes=1)


def test_png_scratch_files_stay_in_the_output_folder_and_a_stale_one_is_cleared(tmp_path):
    from reranker.dataset.lerobot_io import PMAPWriter, scratch_dir

    root = tmp_path / "split"
    stale = scratch_dir(root)
    stale.mkdir()
    (stale / "img0000000.png").write_bytes(b"left by a killed run")
    w = PMAPWriter(root, "local/test", image_size=(16, 16))
    assert w._tmp == stale and not (stale / "img0000000.png").exists()
    traj = np.tile(np.r_[0.5, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 0.0], (3, 1)).astype(np.float32)
    w.add(np.zeros((16, 16, 3), np.uint8), np.zeros(8), traj, 1, "pick up the can", {})
    w.close()
    assert not stale.exists() and (root / "meta" / "pmap_episodes.jsonl").is_file()


def _same_record(a, b) -> None:
    """Every field equal: arrays bit for bit (and dtype), the rest as the JSON they are written as."""
    import dataclasses

    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), f.name
        elif dataclasses.is_dataclass(x):
            _same_record(x, y)
        elif isinstance(x, list) and x and dataclasses.is_dataclass(x[0]):
            for u, v in zip(x, y, strict=True):
                _same_record(u, v)
        else:
            assert json.dumps(x, default=float) == json.dumps(y, default=float), f.name


def test_the_scene_cache_round_trips_every_field_including_image_twins(tmp_path):
    from reranker.dataset.generate import SceneCache

    cfg = TINY.replace(sizes={"train": 6}, twin_splits=("train",), same_category_share=1.0, base_seed=11)
    summary = generate(cfg, tmp_path, write=False, progress=False)
    recs = {r.index: r for r, _, _ in summary["selector"].samples["train"]}
    assert any(r.twin is not None for r in recs.values())
    cache = SceneCache(tmp_path / ".work")
    for i, rec in recs.items():
        loaded = cache.load(i)
        _same_record(loaded, rec)
        assert loaded.twin is None or isinstance(loaded.twin.swap, tuple)
