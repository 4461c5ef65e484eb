"""Where the scorer runs during a decision: one interface, three back-ends.

The decision (``reranker.decision.Reranker.select``) scores N candidates while the feasibility checker checks
them. A ``ScoringBackend`` does both: ``score(image, text, candidates, meanwhile=check)`` runs ``check()`` (the
checker, at most once) beside the scoring and returns its result with the scores. ``close()`` releases what the
back-end holds; a closed back-end starts again on its next ``score``.

- ``InlineScoring``: the check, then the scoring, one after the other on the caller's thread;
- ``ThreadScoring``: the scoring on a second thread while the check runs (``SelectConfig.concurrent``). The
  scorer's inputs are prepared on the caller's thread first (``PMAPScorer.prepare_score``), so that the second
  thread runs one ONNX Runtime call, which holds no interpreter lock: the two overlap fully (eager PyTorch gives
  the lock up and takes it back at each of its operators, and beside the checker's Python each take waited);
- ``ProcessScoring``: the scoring in a worker process (``reranker.scorer.service.ScorerProcess``,
  ``SelectConfig.scorer_process``), started on first use; a worker fault (a missed deadline, a death) kills
  it, starts a fresh one and scores again, up to ``WorkerSettings.retries`` times, then raises a
  ``ScorerWorkerError``.

The three give the same probabilities for the same scorer: the same ``PMAPScorer.score`` runs in each.
Importing this module loads neither torch nor the scorer's model: the worker's module is imported when a
worker starts.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from reranker.consensus import consensus_distances
from reranker.errors import ScorerWorkerError

if TYPE_CHECKING:
    from reranker.scorer.service import ScorerProcess

R = TypeVar("R")


@dataclass(frozen=True)
class Scores:
    """What the scorer said about one batch."""

    p_raw: np.ndarray  # (N,) p(aligned), uncalibrated
    seconds: float  # [s] the scoring's own time (in the worker, for ProcessScoring)
    distances: np.ndarray | None = None  # consensus_distances (N, N) [m], when the back-end computed them


class ScoringBackend(ABC):
    """Scores a batch while ``meanwhile`` (the feasibility check) runs; ``close`` releases threads and processes."""

    @abstractmethod
    def score(self, image: np.ndarray, text: str, candidates: Any, *, meanwhile: Callable[[], R],
              consensus: bool = False) -> tuple[R, Scores]:
        """(``meanwhile()``'s result, the scores of ``candidates`` (N, T, 8) for ``image`` (already resized to
        the scorer's input) and ``text``). ``consensus``: the back-end may also compute the consensus term's
        distances where it scores (``Scores.distances``; None means the caller computes them)."""

    @abstractmethod
    def close(self) -> None:
        """Release what the back-end holds (threads, processes); the next ``score`` acquires them again."""


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def _timed_since(fn: Callable[[], Any], t0: float) -> tuple[Any, float]:
    """``fn()`` and the seconds since ``t0`` (when its preparation began on the caller's thread)."""
    out = fn()
    return out, time.perf_counter() - t0


class InlineScoring(ScoringBackend):
    """The check, then the scoring, on the caller's thread."""

    def __init__(self, scorer: Any) -> None:
        self.scorer = scorer  # a PMAPScorer (anything with its score(image, text, candidates))

    def score(self, image: np.ndarray, text: str, candidates: Any, *, meanwhile: Callable[[], R],
              consensus: bool = False) -> tuple[R, Scores]:
        out = meanwhile()
        p, seconds = _timed(self.scorer.score, image, text, candidates)  # (N,)
        return out, Scores(p_raw=p, seconds=seconds)

    def close(self) -> None:
        """Nothing to release: the scoring ran on the caller's thread."""


class ThreadScoring(ScoringBackend):
    """The scoring on a one-thread pool (created on first use) while the check runs on the caller's thread."""

    def __init__(self, scorer: Any) -> None:
        self.scorer = scorer
        self._pool: ThreadPoolExecutor | None = None

    def score(self, image: np.ndarray, text: str, candidates: Any, *, meanwhile: Callable[[], R],
              consensus: bool = False) -> tuple[R, Scores]:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pmap-scorer")
        t0 = time.perf_counter()
        prepare = getattr(self.scorer, "prepare_score", None)
        if prepare is not None:  # the PyTorch glue here; the scorer thread gets one lock-free ONNX Runtime run
            run = prepare(image, text, candidates)
            scoring = self._pool.submit(_timed_since, run, t0)
        else:
            scoring = self._pool.submit(_timed, self.scorer.score, image, text, candidates)
        # the consensus distances need no scorer: on the same thread, after the scoring, while the check runs
        distances = self._pool.submit(consensus_distances, candidates) if consensus else None
        out = meanwhile()
        p, seconds = scoring.result()
        return out, Scores(p_raw=p, seconds=seconds, distances=None if distances is None else distances.result())

    def close(self) -> None:
        if self._pool is not None:
            pool, self._pool = self._pool, None
            pool.shutdown(wait=False)


@dataclass(frozen=True)
class WorkerSettings:
    """The worker's deadlines [s] (read when a worker starts) and the retries of one decision."""

    timeout_s: float  # from a request to its answer
    start_timeout_s: float  # loading the checkpoint
    retries: int  # fresh workers tried after a fault, per decision


class ProcessScoring(ScoringBackend):
    """The scoring in a worker process that loads the checkpoint at ``path`` (``ScorerProcess``).

    ``settings`` may be replaced between decisions (``Reranker.select`` sets it from its ``SelectConfig``);
    a running worker keeps the deadlines it was started with.
    """

    def __init__(self, path: Path, *, device: str, settings: WorkerSettings) -> None:
        self.path, self.device, self.settings = Path(path), device, settings
        self._worker: ScorerProcess | None = None

    @property
    def worker(self) -> ScorerProcess | None:
        """The last worker started (alive or not), None before the first and after ``close``."""
        return self._worker

    def _running_worker(self, restart: bool) -> ScorerProcess:
        """The worker, started on first use and again whenever the last one died or was killed (``restart``:
        kill the current one first)."""
        if restart and self._worker is not None:
            self._worker.close()
        if self._worker is None or not self._worker.alive:
            from reranker.scorer.service import ScorerProcess  # torch and the model load with the worker's module

            self._worker = None
            self._worker = ScorerProcess(self.path, device=self.device, start_timeout_s=self.settings.start_timeout_s,
                                         timeout_s=self.settings.timeout_s)
        return self._worker

    def score(self, image: np.ndarray, text: str, candidates: Any, *, meanwhile: Callable[[], R],
              consensus: bool = False) -> tuple[R, Scores]:
        """Submit to the worker, run ``meanwhile`` here (once, on the first attempt that got the request out),
        collect; a worker fault kills it, starts a fresh one and scores again, up to ``settings.retries`` times."""
        done: list[R] = []  # meanwhile's result, once it ran
        errors = []
        for attempt in range(self.settings.retries + 1):
            try:
                worker = self._running_worker(restart=attempt > 0)
                worker.submit(image, text, candidates, consensus=consensus)
                if not done:
                    done.append(meanwhile())
                p = worker.result()
                return done[0], Scores(p_raw=p, seconds=worker.last_seconds, distances=worker.last_distances)
            except ScorerWorkerError as e:
                errors.append(str(e))
        self.close()
        raise ScorerWorkerError(f"scoring failed {len(errors)} time(s) in the worker process: {' | '.join(errors)}; "
                                "nothing was selected (raise SelectConfig.scorer_timeout_s, or score in-process with "
                                "scorer_process=False)")

    def close(self) -> None:
        """Stop the worker (within ``reranker.scorer.service.CLOSE_TIMEOUT_S``, nothing left running)."""
        if self._worker is not None:
            worker, self._worker = self._worker, None
            worker.close()
