"""The PMAP scorer in a worker process, so that scoring overlaps the feasibility checker on another core.

A scorer on a second *thread* (``SelectConfig.concurrent``) shares the interpreter lock with the checker,
whose thousands of small numpy calls and the network's hundreds of small torch calls then take turns:
at N = 64 the two overlapped by only ~10% (``benchmarks/results/decision.md``). In a process of its own
the scorer runs truly in parallel. ``ScorerProcess(path)`` starts a worker process that loads the
checkpoint at ``path`` once; ``submit(image, text, candidates)`` sends one request and ``result()`` waits
for its probabilities (uncalibrated, as ``PMAPScorer.score`` returns them); it can also compute the
consensus term's candidate distances (``reranker.consensus.consensus_distances``), which need no feasibility verdict.

Faults are bounded. Every wait has a deadline (``start_timeout_s`` for loading, ``timeout_s`` from
``submit`` to the answer); a worker that misses it, dies, or breaks the pipe is killed by its pid
(SIGKILL, which also ends a stopped process), reaped, and reported as a ``ScorerWorkerError``; the object
is then dead (``alive`` False) and ``reranker.scorer.backends.ProcessScoring`` starts a new one and retries
the scoring (``SelectConfig.scorer_retries``). Requests are sent from a helper thread, so a worker that stops reading
cannot block the caller. ``close()`` returns within ``CLOSE_TIMEOUT_S`` and leaves no process behind.
An error the scorer raises on purpose (a ``RerankerError``) is raised again in the caller as the same type.

The worker is a fresh interpreter (``python -c``, ``_WorkerProcess``) that imports this module and nothing of the
caller's: unlike a ``multiprocessing`` spawn, it never imports the caller's ``__main__``, so a script that uses it
needs no ``if __name__ == "__main__":`` guard. It ignores SIGINT (a Ctrl-C in the terminal stops the caller, whose
``close`` or exit then ends the worker: a worker whose caller is gone reads the end of its socket and exits).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
import torch

from reranker import errors
from reranker.consensus import consensus_distances
from reranker.errors import CheckpointError, ScorerWorkerError
from reranker.scorer.model import PMAPScorer

START_TIMEOUT_S = 120.0  # importing torch and loading the encoders on a loaded 2-core machine takes 5-30 s
RESULT_TIMEOUT_S = 30.0  # from submit to the answer; a decision at the largest supported batch takes ~1 s
CLOSE_TIMEOUT_S = 1.0  # close(): the waits below together
_GRACEFUL_S = 0.4  # for an idle worker to exit on its own
_KILL_WAIT_S = 0.5  # for the kernel to end a SIGKILLed worker
_SENDER_WAIT_S = 0.1  # for the helper thread, unblocked by the closed pipe


def _worker(conn, path: str, device: str, threads: int) -> None:
    torch.set_num_threads(threads)
    try:
        scorer = PMAPScorer.from_checkpoint(path, device=device)
    except BaseException as e:  # reported to the parent, which raises it there
        conn.send(("error", (type(e).__name__, str(e))))
        return
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the parent went away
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
        except Exception as e:  # noqa: BLE001 - every failure goes back to the caller, typed there
            conn.send(("error", (type(e).__name__, str(e))))


_CHILD = ("import signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
          "from multiprocessing.connection import Connection; from reranker.scorer.service import _worker; "
          "_worker(Connection(int(sys.argv[1])), sys.argv[2], sys.argv[3], int(sys.argv[4]))")


class _WorkerProcess:
    """The worker: ``python -c _CHILD`` serving ``_worker`` on one end of a socket pair (``conn`` is the other).
    The part of ``multiprocessing.Process`` that ``ScorerProcess`` uses (``pid``, ``is_alive``, ``kill``, ``join``,
    ``exitcode``: negative for a signal), without importing the caller's ``__main__`` in the child. The child gets
    the caller's ``sys.path`` (as a spawn would), so it imports this very package."""

    def __init__(self, path: str, device: str, threads: int) -> None:
        mine, theirs = socket.socketpair()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([p for p in sys.path if p] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH")
                                                                          else []))
        try:
            fd = theirs.fileno()
            self._popen = subprocess.Popen([sys.executable, "-c", _CHILD, str(fd), path, device, str(threads)],
                                           pass_fds=(fd,), stdin=subprocess.DEVNULL, env=env)
        except BaseException:
            mine.close()
            raise
        finally:
            theirs.close()
        self.conn = Connection(mine.detach())
        self.pid = self._popen.pid

    def is_alive(self) -> bool:
        return self._popen.poll() is None

    def kill(self) -> None:
        if self._popen.poll() is None:
            self._popen.kill()

    def join(self, timeout: float) -> None:
        try:
            self._popen.wait(timeout)  # also reaps it: no zombie keeps its pid
        except subprocess.TimeoutExpired:
            pass

    @property
    def exitcode(self) -> int | None:
        return self._popen.poll()


def _raise_remote(kind: str, message: str, what: str):
    """Raise the worker's error in the caller: the same project error type, else a ScorerWorkerError."""
    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, errors.RerankerError):
        raise cls(message)
    raise ScorerWorkerError(f"the scorer process failed ({what}): {kind}: {message}")


class ScorerProcess:
    """A scorer checkpoint served by a worker process: ``submit`` a request, then ``result`` it."""

    def __init__(self, path: str | Path, *, device: str = "cpu", threads: int = 1,
                 start_timeout_s: float = START_TIMEOUT_S, timeout_s: float = RESULT_TIMEOUT_S) -> None:
        path = Path(path)
        if not (path / "model.safetensors").is_file():
            raise CheckpointError(f"no scorer checkpoint at {path} (expected model.safetensors there)")
        for key, v in (("start_timeout_s", start_timeout_s), ("timeout_s", timeout_s)):
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < float("inf")):
                raise errors.InvalidInputError(f"ScorerProcess {key} must be a finite number of seconds > 0; got {v!r}")
        self.path, self.timeout_s = path, float(timeout_s)
        self._proc = _WorkerProcess(str(path), device, int(threads))
        self._conn = self._proc.conn
        self.pid = self._proc.pid
        self._closed = False
        self._pending = False
        self._deadline = 0.0
        self._sender: threading.Thread | None = None
        self.last_seconds = float("nan")  # the worker's own scoring time for the last request [s]
        self.last_distances: np.ndarray | None = None  # consensus_distances of the last request, if asked
        status, info = self._recv(time.monotonic() + float(start_timeout_s), "start")
        if status != "ready":
            self.close()
            kind, message = info
            raise CheckpointError(f"the scorer process could not load {path}: {kind}: {message}")

    # --- faults ------------------------------------------------------------------------------------------
    def _fail(self, why: str) -> ScorerWorkerError:
        """Kill the worker (by pid), reap it, and return the error to raise."""
        code = self._kill()
        return ScorerWorkerError(f"the scorer process (pid {self.pid}) {why}; it was killed and must be restarted"
                                 + ("" if code is None else f" (exit code {code})"))

    def _kill(self) -> int | None:
        if self._proc.is_alive():
            self._proc.kill()  # SIGKILL by pid: ends a stuck or stopped worker too
        self._proc.join(_KILL_WAIT_S)
        code = self._proc.exitcode
        self._shutdown_pipe()
        return code

    def _shutdown_pipe(self) -> None:
        self._pending = False
        if not self._closed:
            self._closed = True
            self._conn.close()
        if self._sender is not None:
            self._sender.join(_SENDER_WAIT_S)
            self._sender = None

    def _recv(self, deadline: float, what: str):
        """The next message before ``deadline`` (``time.monotonic``), or a ScorerWorkerError."""
        while True:
            left = deadline - time.monotonic()
            try:
                if self._conn.poll(max(0.0, min(left, 0.5))):
                    return self._conn.recv()
            except (EOFError, OSError):
                raise self._fail(f"died or closed its pipe ({what})") from None
            if not self._proc.is_alive():
                raise self._fail(f"died ({what})")
            if left <= 0:
                raise self._fail(f"did not answer ({what}) within its timeout")

    # --- requests ------------------------------------------------------------------------------------------
    def submit(self, image: np.ndarray, text: str, candidates, *, consensus: bool = False) -> None:
        """Send one request (from a helper thread: a worker that stops reading cannot block the caller);
        ``consensus``: also compute ``reranker.consensus.consensus_distances`` (``last_distances`` after ``result``)."""
        if self._pending:
            raise ScorerWorkerError("ScorerProcess.submit: the previous request has no result() yet")
        if self._closed or not self._proc.is_alive():
            raise self._fail("is not running")
        msg = (image, text, candidates, bool(consensus))
        self._deadline = time.monotonic() + self.timeout_s
        self._pending = True

        def send():
            try:
                self._conn.send(msg)
            except (OSError, ValueError):  # the worker died or the pipe was closed: result() reports it
                pass

        self._sender = threading.Thread(target=send, name="pmap-scorer-send", daemon=True)
        self._sender.start()

    def result(self) -> np.ndarray:
        """The probabilities of the submitted request, by ``timeout_s`` after ``submit``."""
        if not self._pending:
            raise ScorerWorkerError("ScorerProcess.result: nothing was submitted")
        status, value = self._recv(self._deadline, "score")
        self._pending = False
        if self._sender is not None:
            self._sender.join()  # it finished: the answer came after the whole request was read
            self._sender = None
        if status != "ok":
            kind, message = value  # the worker sends ("error", (type name, message))
            _raise_remote(kind, message, what="score")
        p, self.last_seconds, self.last_distances = value
        return np.asarray(p)

    @property
    def alive(self) -> bool:
        return not self._closed and self._proc.is_alive()

    def close(self) -> None:
        """Stop the worker: a graceful stop when it is idle, SIGKILL otherwise or if it does not exit;
        returns within ``CLOSE_TIMEOUT_S`` with the process reaped and the pipe closed."""
        if self._proc.is_alive() and not self._closed and not self._pending:
            try:
                self._conn.send(None)  # a few bytes into an empty pipe: cannot block
            except (OSError, ValueError):
                pass
            self._proc.join(_GRACEFUL_S)
        self._kill()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
