"""The fuzzing and fault-injection harness (``reranker.robustness``), a fast subset: every mutation of every
input class once or more, corrupted checkpoints, the scorer worker's faults, and the memory of a decision at
the largest supported batch. The full run: ``benchmarks/bench_robustness.py`` (figures in BENCHMARKS.md)."""

import json
import multiprocessing
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from reranker.decision import Reranker, SelectConfig
from reranker.errors import RerankerWarning
from reranker.feasibility import FeasibilityChecker
from reranker.robustness import cases as C
from reranker.robustness import faults as F
from reranker.robustness.harness import Case, Outcome, Tally, run_case
from reranker.robustness.memory import MEMORY_BOUND_MIB

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def scene():
    return C.make_scene(0, n=6)


@pytest.fixture(scope="module")
def rr(tiny_checkpoint):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RerankerWarning)
        return Reranker.from_pretrained(tiny_checkpoint, config=SelectConfig(threshold=0.0))


def _assert_clean(tally: Tally, classes: dict[str, int]) -> None:
    assert tally.clean, "\n".join(tally.failure_lines())
    for cls, at_least in classes.items():
        c = tally.counts[cls]
        assert sum(c.values()) >= at_least and c["typed"] > 0, (cls, c)


def test_the_harness_classifies_outcomes():
    from reranker.errors import InvalidInputError

    def typed():
        raise InvalidInputError("bad x; valid: y")

    outcomes = [run_case(c).outcome for c in (
        Case("t", "typed", typed, False), Case("t", "silent", lambda: 1, False), Case("t", "ok", lambda: 1, True),
        Case("t", "refused", typed, True), Case("t", "crash", lambda: {}["k"], False),
        Case("t", "wrong result", lambda: 1, True, lambda out: "not 2"),
        Case("t", "hang", lambda: [None for _ in iter(int, 1)], False, timeout_s=0.2))]
    assert outcomes == [Outcome.TYPED, Outcome.SILENT, Outcome.OK, Outcome.REFUSED, Outcome.CRASH, Outcome.CRASH,
                        Outcome.HANG]


def test_inputs_of_select_checker_config_and_env(rr, scene):
    rng = np.random.default_rng(0)
    n_select = len(C.IMAGE) + len(C.TEXT) + len(C.CANDIDATES) + len(C.Q_START)
    tally = Tally().run(C.select_cases(rr, scene, rng, n_select, limits=False))
    tally.run(C.checker_cases(FeasibilityChecker("panda"), scene, rng, len(C.CANDIDATES) + len(C.Q_START) - 1))
    tally.run(C.decision_cases(rr, [scene], rng, 8))
    tally.run(C.config_cases())
    tally.run(C.env_cases(rng, 20))
    _assert_clean(tally, {"select inputs": n_select, "checker inputs": 40, "SelectConfig": 30, "env": 20})
    assert tally.counts["valid decisions"]["ok"] == 8


def test_corrupted_checkpoints_and_calibration_files(tiny_checkpoint, tmp_path):
    rng = np.random.default_rng(1)
    tally = Tally().run(F.checkpoint_cases(tiny_checkpoint, tmp_path, rng, 2 * len(F.CHECKPOINT)))
    _assert_clean(tally, {"checkpoints": 2 * len(F.CHECKPOINT)})


@pytest.mark.slow
def test_scorer_worker_faults_are_recovered_or_typed_and_leave_nothing_running(tiny_checkpoint, scene, tmp_path):
    """Stopped, killed idle and killed mid-decision workers are killed by pid and replaced, the decision retried;
    without retries, or with a checkpoint gone bad, a typed error; close() leaves no process behind."""
    tally = Tally().run(F.worker_cases(tiny_checkpoint, scene, tmp_path, timed_close=False))
    _assert_clean(tally, {"scorer worker": 10})
    assert tally.counts["scorer worker"]["ok"] == 6 and tally.counts["scorer worker"]["typed"] == 4
    assert not [p for p in multiprocessing.active_children() if p.name == "pmap-scorer"]


@pytest.mark.slow
def test_memory_of_a_decision_at_the_largest_supported_batch():
    """The shipped scorer, N x T = 256 x 256 and 16 x 4096 (the corners of the supported range), in a fresh
    process: the peak resident memory grows by less than MEMORY_BOUND_MIB over the loaded reranker's."""
    out = subprocess.run([sys.executable, "-m", "reranker.robustness.memory", "256", "256", "16", "4096"],
                         capture_output=True, text=True, cwd=ROOT, check=True, timeout=600)
    m = json.loads(out.stdout.strip().splitlines()[-1])
    assert [d["N"] * d["T"] for d in m["decisions"]] == [65_536, 65_536]
    assert m["increase_mib"] < MEMORY_BOUND_MIB, m
