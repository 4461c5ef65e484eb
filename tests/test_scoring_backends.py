"""The scoring back-ends (``reranker.scorer.backends``): one interface, the check run once beside the scoring.

The real worker process is exercised by tests/test_decision.py (same decision as in-process scoring) and the
fault cases of tests/test_robustness_fuzz.py (stopped, killed, stuck workers); here a stand-in worker checks
the retry loop's bookkeeping without starting one.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from reranker.errors import ScorerWorkerError
from reranker.scorer.backends import InlineScoring, ProcessScoring, Scores, ThreadScoring, WorkerSettings


class _Scorer:
    def __init__(self):
        self.threads = []

    def score(self, image, text, candidates):
        self.threads.append(threading.current_thread().name)
        return np.full(len(candidates), 0.25 + 0.5 * (text == "red"))


@pytest.mark.parametrize("backend_cls", [InlineScoring, ThreadScoring])
def test_in_process_backends_return_the_check_and_the_scorers_output(backend_cls):
    scorer = _Scorer()
    backend = backend_cls(scorer)
    calls = []
    for _ in range(2):  # and again after close(): a closed back-end starts again
        out, scores = backend.score(np.zeros((8, 8, 3), np.uint8), "red", np.zeros((3, 4, 8)),
                                    meanwhile=lambda: calls.append(1) or "reports")
        backend.close()
        assert out == "reports" and isinstance(scores, Scores) and scores.distances is None
        np.testing.assert_array_equal(scores.p_raw, [0.75] * 3)
        assert scores.seconds >= 0
    assert len(calls) == 2
    on_caller = [name == threading.current_thread().name for name in scorer.threads]
    assert on_caller == [backend_cls is InlineScoring] * 2


class _PreparingScorer(_Scorer):
    """A scorer with ``prepare_score`` (as ``PMAPScorer``): where each half runs is recorded."""

    def __init__(self):
        super().__init__()
        self.prepared, self.ran = [], []

    def prepare_score(self, image, text, candidates):
        self.prepared.append(threading.current_thread().name)
        p = self.score(image, text, candidates)

        def run():
            self.ran.append(threading.current_thread().name)
            return p
        return run


def test_the_thread_backend_prepares_on_the_callers_thread_and_runs_on_its_own():
    """With ``prepare_score``, the PyTorch glue stays on the caller's thread and only the returned run (one
    lock-free ONNX Runtime call for ``PMAPScorer``) goes to the scorer's thread; scoring time counts both."""
    scorer = _PreparingScorer()
    backend = ThreadScoring(scorer)
    out, scores = backend.score(np.zeros((8, 8, 3), np.uint8), "red", np.zeros((3, 4, 8)), meanwhile=lambda: "reports")
    backend.close()
    me = threading.current_thread().name
    assert out == "reports" and scorer.prepared == [me] and len(scorer.ran) == 1 and scorer.ran[0] != me
    np.testing.assert_array_equal(scores.p_raw, [0.75] * 3)
    assert scores.seconds >= 0


def test_the_thread_backend_computes_the_consensus_distances_beside_the_check():
    """``consensus=True``: the scorer's thread also computes ``consensus_distances`` (off the caller's thread, as the
    worker process does); the same matrix as computed on the caller's thread."""
    from reranker.consensus import consensus_distances

    rng = np.random.default_rng(0)
    cands = np.concatenate([rng.uniform(0.2, 0.6, (5, 9, 3)), np.tile([1.0, 0, 0, 0], (5, 9, 1)),
                            rng.uniform(0, 1, (5, 9, 1))], axis=-1)
    backend = ThreadScoring(_Scorer())
    _, scores = backend.score(np.zeros((8, 8, 3), np.uint8), "red", cands, meanwhile=lambda: None, consensus=True)
    backend.close()
    assert scores.distances is not None and scores.distances.shape == (5, 5)
    np.testing.assert_array_equal(scores.distances, consensus_distances(cands))


class _Worker:
    """Stands in for ScorerProcess: answers, or fails as a killed worker does."""

    def __init__(self, fail: bool):
        self.fail, self.alive, self.closed = fail, True, False
        self.last_seconds, self.last_distances = 0.01, np.zeros((2, 2))

    def submit(self, image, text, candidates, *, consensus=False):
        self.consensus = consensus

    def result(self):
        if self.fail:
            self.alive = False
            raise ScorerWorkerError("the scorer process (pid 0) died (score)")
        return np.array([0.1, 0.9])

    def close(self):
        self.alive, self.closed = False, True


def _process_backend(monkeypatch, fails: list[bool], retries: int):
    """A ProcessScoring whose workers are stand-ins, the n-th failing if ``fails[n]``."""
    import reranker.scorer.service as service

    started = []

    def start(path, *, device, start_timeout_s, timeout_s):
        started.append(_Worker(fails[len(started)]))
        return started[-1]

    monkeypatch.setattr(service, "ScorerProcess", start)
    settings = WorkerSettings(timeout_s=1.0, start_timeout_s=1.0, retries=retries)
    return ProcessScoring("unused", device="cpu", settings=settings), started


def test_process_backend_retries_on_a_fresh_worker_and_checks_once(monkeypatch):
    backend, started = _process_backend(monkeypatch, [True, False], retries=1)
    calls = []
    out, scores = backend.score(np.zeros((8, 8, 3), np.uint8), "red", np.zeros((2, 4, 8)),
                                meanwhile=lambda: calls.append(1) or "reports", consensus=True)
    assert out == "reports" and calls == [1]  # the check is not run again for the retry
    assert len(started) == 2 and started[0].closed  # the failed worker was stopped before the next one
    assert backend.worker is started[1] and started[1].consensus is True
    np.testing.assert_array_equal(scores.p_raw, [0.1, 0.9])
    assert scores.seconds == 0.01 and scores.distances.shape == (2, 2)


def test_process_backend_without_retries_left_raises_and_stops_its_worker(monkeypatch):
    backend, started = _process_backend(monkeypatch, [True, True], retries=1)
    with pytest.raises(ScorerWorkerError, match=r"scoring failed 2 time\(s\) in the worker process"):
        backend.score(np.zeros((8, 8, 3), np.uint8), "red", np.zeros((2, 4, 8)), meanwhile=lambda: "reports")
    assert len(started) == 2 and started[1].closed and backend.worker is None


def _answered(status, value):
    """A ScorerProcess with a submitted request whose worker answers ``(status, value)`` (no process started)."""
    from reranker.scorer.service import ScorerProcess

    proc = ScorerProcess.__new__(ScorerProcess)
    proc._pending, proc._sender, proc._deadline = True, None, 0.0
    proc._recv = lambda deadline, what: (status, value)
    return proc


def test_a_workers_error_is_raised_in_the_caller_with_its_type():
    """The worker answers ``("error", (type name, message))``: a project error comes back as that type, any other
    as a ScorerWorkerError naming it."""
    from reranker.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match="^bad image$"):
        _answered("error", ("InvalidInputError", "bad image")).result()
    with pytest.raises(ScorerWorkerError, match=r"failed \(score\): RuntimeError: out of memory"):
        _answered("error", ("RuntimeError", "out of memory")).result()
    p = _answered("ok", (np.array([0.25, 0.75]), 0.5, None)).result()
    assert p.tolist() == [0.25, 0.75]
