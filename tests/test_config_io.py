"""Every YAML-backed config refuses an unknown key the same way: ``UnknownKeyError`` with the key and the valid keys."""

from __future__ import annotations

import pytest

from reranker.ablations import StudyConfig
from reranker.config_io import from_dict
from reranker.dataset.config import DatasetConfig
from reranker.errors import InvalidInputError, UnknownKeyError, UnknownNameError
from reranker.robots import RobotConfig
from reranker.scorer.config import ScorerConfig
from reranker.scorer.config import from_dict as scorer_from_dict


@pytest.mark.parametrize("load, text, key, valid", [
    (StudyConfig.from_yaml, "name: x\nepisods: 3\n", "episods", "'episodes'"),
    (DatasetConfig.from_yaml, "base_seed: 1\nsizez: 3\n", "sizez", "'sizes'"),
])
def test_a_config_file_with_an_unknown_key_is_refused(tmp_path, load, text, key, valid):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(UnknownKeyError, match=rf"\['{key}'\].*valid keys: .*{valid}"):
        load(path)


def test_every_loader_raises_the_same_error():
    for build in (lambda: from_dict(RobotConfig, {"nam": "x"}),
                  lambda: scorer_from_dict(ScorerConfig, {"model": {"d_modle": 3}}),
                  lambda: DatasetConfig.from_dict({"sizez": {}})):
        with pytest.raises(UnknownKeyError, match="valid keys") as info:
            build()
        assert isinstance(info.value, InvalidInputError) and isinstance(info.value, UnknownNameError)


def test_sections_become_dataclasses_and_lists_tuples():
    cfg = DatasetConfig.from_dict({"seen_template_groups": ["A"], "sampler": {"rates": {"correct": 1}}})
    assert cfg.seen_template_groups == ("A",) and cfg.sampler.rates == {"correct": 1.0}
    assert from_dict(StudyConfig, {"name": "s", "n_values": [4, 8]}).n_values == (4, 8)
