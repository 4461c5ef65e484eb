"""The same generation code path on a local Ray cluster (2 CPUs on this machine) gives the same dataset."""

import pytest

from reranker.dataset.config import DatasetConfig
from reranker.dataset.generate import generate

ray = pytest.importorskip("ray")

CFG = DatasetConfig(sizes={"train": 3}, candidates_per_scene=2, backend="serial", workers=1, batch_scenes=2,
                    base_seed=21)


def key(summary):
    return [(r.seed, k, r.candidates[k].family, r.candidates[k].label, r.candidates[k].trajectory.tobytes())
            for r, k, _ in summary["selector"].samples["train"]]


def test_ray_local_cluster_matches_serial(tmp_path):
    serial = generate(CFG, tmp_path / "serial", write=False, progress=False)
    on_ray = generate(CFG.replace(backend="ray", workers=2), tmp_path / "ray", write=False, progress=False)
    assert not ray.is_initialized()  # the run started and stopped its own local cluster
    assert key(on_ray) == key(serial)
