"""The shipped scorer checkpoint under test: ``reranker/checkpoints/default`` with its calibration makes a fixed
decision on a fixed scene, through ``Reranker.from_pretrained`` and through the README's ``reranker.select``.

The golden decision lives in ``tests/golden/shipped_decision.{npz,json}`` (the scene's image, instruction,
start configuration and 16 sampler candidates; the checkpoint digest, temperature, winner and every
candidate's scores). After replacing the checkpoint, regenerate it with

    .venv/bin/python scripts/regenerate_golden.py

and commit both files.
"""

import json
from pathlib import Path

import numpy as np
import pytest

import reranker
from reranker.decision import CALIBRATION_FILE, DEFAULT_CHECKPOINT, Reranker

GOLDEN = Path(__file__).resolve().parent / "golden" / "shipped_decision"
REGENERATE = ".venv/bin/python scripts/regenerate_golden.py"
P_ATOL = 2e-5  # float32 scorer numerics across CPUs


@pytest.fixture(scope="module")
def golden():
    record = json.loads(GOLDEN.with_suffix(".json").read_text())
    arrays = np.load(GOLDEN.with_suffix(".npz"))
    cands = list(arrays["candidates"]) if "candidates" in arrays else [
        arrays[k] for k in sorted(arrays.files) if k.startswith("candidate_")]
    return record, arrays["image"], arrays["q_start"], cands


@pytest.fixture(scope="module")
def shipped():
    return Reranker.from_pretrained(DEFAULT_CHECKPOINT)


def test_the_golden_file_was_made_for_the_shipped_checkpoint(golden):
    from safetensors import safe_open

    with safe_open(str(DEFAULT_CHECKPOINT / "model.safetensors"), "np") as f:
        digest = f.metadata()["sha256"]
    assert golden[0]["checkpoint_sha256"] == digest, f"the shipped checkpoint changed: run `{REGENERATE}`"


def test_the_calibration_is_loaded(shipped, golden):
    temperature = json.loads((DEFAULT_CHECKPOINT / CALIBRATION_FILE).read_text())["temperature"]
    assert shipped.config.temperature is None  # None: the checkpoint's own calibration
    assert shipped.temperature == temperature == golden[0]["temperature"] and temperature != 1.0


def _assert_golden(res, record):
    assert (res.index, res.abstained, res.retimed) == (record["index"], record["abstained"], record["retimed"])
    assert (None if res.abstain_reason is None else res.abstain_reason.value) == record["abstain_reason"]
    assert sorted(res.dropped) == record["dropped"]
    assert len(res.scores) == len(record["scores"])
    for s, want in zip(res.scores, record["scores"], strict=True):
        assert (s.feasible, list(s.reasons)) == (want["feasible"], want["reasons"]), s.index
        assert s.p_raw == pytest.approx(want["p_raw"], abs=P_ATOL), s.index
        assert s.p_aligned == pytest.approx(want["p_aligned"], abs=P_ATOL), s.index
        assert s.terms.keys() == want["terms"].keys()
        for k, v in want["terms"].items():
            assert s.terms[k] == pytest.approx(v, abs=1e-4), (s.index, k)
        assert s.total == pytest.approx(sum(s.terms.values()))
    plan = record["plan"]
    if plan is None:
        assert res.plan is None
    else:
        assert (len(res.plan.q), res.plan.duration) == (plan["n_samples"], pytest.approx(plan["duration"]))
        np.testing.assert_allclose(res.plan.q[plan["rows"]], plan["q"], atol=1e-9)


def test_the_shipped_model_makes_the_golden_decision(shipped, golden):
    record, image, q0, cands = golden
    res = shipped.select(image, record["instruction"], cands, q_start=q0)
    _assert_golden(res, record)
    assert not res.abstained and 0 < res.n_infeasible < len(cands)  # a decision worth pinning down
    # the image is read: another image moves the scores
    blank = shipped.select(np.zeros_like(image), record["instruction"], cands, q_start=q0)
    assert max(abs(a.p_raw - b.p_raw) for a, b in zip(res.scores, blank.scores, strict=True)) > 1e-3


def test_the_readme_select_makes_the_same_decision(golden):
    """``reranker.select(image, text, candidates, q_start=...)`` as the README shows it (default checkpoint, panda)."""
    record, image, q0, cands = golden
    _assert_golden(reranker.select(image, record["instruction"], cands, q_start=q0), record)
