"""The PMAP scorer in a worker process, so that scoring overlaps the feasibility checker on another core.

A scorer on a second *thread* (``SelectConfig.concurrent``) shares the interpreter lock with the checker,
whose thousands of small numpy calls and the network's hundreds of small torch calls then take turns:
at N = 64 the two overlapped by only ~10% (``benchmarks/results/decision.md``). In a process of its own
the scorer runs truly in parallel. ``ScorerProcess(path)`` starts a ``spawn`` worker that loads the
checkpoint at ``path`` once; ``submit(image, text, candidates)`` sends one request and ``result()`` waits
for its probabilities (uncalibrated, as ``PMAPScorer.score`` returns them); it can also compute the
consensus term's candidate distances (``select.consensus_distances``), which need no feasibility verdict.

As with any ``multiprocessing`` code, a script that uses it must guard its entry point with
``if __name__ == "__main__":`` (the worker imports the main module).
"""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from reranker.errors import CheckpointError

START_TIMEOUT_S = 300.0  # importing torch and loading the encoders on a loaded 2-core machine
RESULT_TIMEOUT_S = 120.0


def _worker(conn, path: str, device: str, threads: int) -> None:
    import torch

    from reranker.decision import consensus_distances
    from reranker.scorer.model import PMAPScorer

    torch.set_num_threads(threads)
    try:
        scorer = PMAPScorer.from_checkpoint(path, device=device)
    except BaseException as e:  # reported to the parent, which raises it there
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except EOFError:  # the parent went away
            return
        if msg is None:
            return
        try:
            image, text, candidates, consensus = msg
            t0 = time.perf_counter()
            p = scorer.score(image, text, candidates)
            seconds = time.perf_counter() - t0
            d = consensus_distances(candidates) if consensus else None
            conn.send(("ok", (p, seconds, d)))
        except Exception as e:
            conn.send(("error", f"{type(e).__name__}: {e}"))


class ScorerProcess:
    """A scorer checkpoint served by a worker process: ``submit`` a request, then ``result`` it."""

    def __init__(self, path: str | Path, *, device: str = "cpu", threads: int = 1) -> None:
        path = Path(path)
        if not (path / "model.safetensors").is_file():
            raise CheckpointError(f"no scorer checkpoint at {path} (expected model.safetensors there)")
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_worker, args=(child, str(path), device, int(threads)), daemon=True,
                                 name="pmap-scorer")
        self._proc.start()
        child.close()
        self._pending = False
        self.last_seconds = float("nan")  # the worker's own scoring time for the last request [s]
        self.last_distances: np.ndarray | None = None  # consensus_distances of the last request, if asked
        status, info = self._recv(START_TIMEOUT_S, "start")
        if status != "ready":
            self.close()
            raise CheckpointError(f"the scorer process could not load {path}: {info}")

    def _recv(self, timeout: float, what: str):
        if not self._conn.poll(timeout):
            alive = self._proc.is_alive()
            self.close()
            raise RuntimeError(f"the scorer process did not answer ({what}) within {timeout:.0f} s"
                               + ("" if alive else f"; it exited with code {self._proc.exitcode}"))
        try:
            return self._conn.recv()
        except EOFError:
            self.close()
            raise RuntimeError(f"the scorer process died ({what}); exit code {self._proc.exitcode}") from None

    def submit(self, image: np.ndarray, text: str, candidates, *, consensus: bool = False) -> None:
        """Send one request; ``consensus``: also compute ``select.consensus_distances`` of the candidates
        (``last_distances`` after ``result``)."""
        if self._pending:
            raise RuntimeError("ScorerProcess.submit: the previous request has no result() yet")
        if not self._proc.is_alive():
            raise RuntimeError(f"the scorer process is not running (exit code {self._proc.exitcode})")
        self._conn.send((image, text, candidates, bool(consensus)))
        self._pending = True

    def result(self, timeout: float = RESULT_TIMEOUT_S) -> np.ndarray:
        if not self._pending:
            raise RuntimeError("ScorerProcess.result: nothing was submitted")
        self._pending = False
        status, value = self._recv(timeout, "score")
        if status != "ok":
            raise RuntimeError(f"the scorer process failed: {value}")
        p, self.last_seconds, self.last_distances = value
        return np.asarray(p)

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def close(self) -> None:
        if self._proc.is_alive():
            try:
                self._conn.send(None)
            except (OSError, ValueError):
                pass
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=5)
        self._conn.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
