"""Run a case, classify what happened, tally per class.

A ``Case`` is a call and a verdict on what it must do: ``valid`` cases must return (and pass their
``check`` of the result, if any), invalid ones must raise one of the project's errors (``RerankerError``)
with a message. The outcome of a run:

============ ===================================================================================
outcome      meaning
============ ===================================================================================
``ok``       a valid case returned and its result passed ``check``
``typed``    an invalid case raised a ``RerankerError`` with a non-empty message (what must happen)
``refused``  a valid case raised a ``RerankerError`` (a false refusal)
``crash``    any other exception (for either kind), or a valid result that failed ``check``
``silent``   an invalid case returned normally: bad input accepted without a word
``hang``     the call ran past ``timeout_s`` (interrupted by SIGALRM where Python gets control back)
============ ===================================================================================

The targets are 0 crash, 0 silent, 0 hang (``Tally.clean``).
"""

from __future__ import annotations

import signal
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

from reranker.errors import RerankerError

OUTCOMES = ("ok", "typed", "refused", "crash", "silent", "hang")


class Outcome(str, Enum):
    OK = "ok"
    TYPED = "typed"
    REFUSED = "refused"
    CRASH = "crash"
    SILENT = "silent"
    HANG = "hang"


class _Hang(BaseException):  # BaseException: the code under test must not be able to catch it as an Exception
    pass


@dataclass
class Case:
    cls: str  # the class it is tallied under (e.g. "select inputs")
    name: str  # what was done, e.g. "candidates: complex dtype"
    call: Callable[[], object]
    valid: bool  # True: must return (and pass ``check``); False: must raise a RerankerError
    check: Callable[[object], str | None] | None = None  # a problem with a valid result, or None
    timeout_s: float = 60.0


@dataclass
class Result:
    case: Case
    outcome: Outcome
    seconds: float
    detail: str = ""  # the error's message, or what went wrong


def _alarm(signum, frame):
    raise _Hang()


def run_case(case: Case) -> Result:
    """Run one case and classify it (see the module docstring)."""
    use_alarm = threading.current_thread() is threading.main_thread()
    if use_alarm:
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, case.timeout_s)
    t0 = time.perf_counter()
    try:
        out = case.call()
    except _Hang:
        return Result(case, Outcome.HANG, time.perf_counter() - t0, f"ran past {case.timeout_s:g} s")
    except RerankerError as e:
        msg = str(e)
        if case.valid:
            return Result(case, Outcome.REFUSED, time.perf_counter() - t0, f"{type(e).__name__}: {msg}")
        if not msg.strip():
            return Result(case, Outcome.CRASH, time.perf_counter() - t0, f"{type(e).__name__} without a message")
        return Result(case, Outcome.TYPED, time.perf_counter() - t0, f"{type(e).__name__}: {msg}")
    except Exception as e:  # noqa: BLE001 - classifying every failure is the point
        tb = traceback.extract_tb(e.__traceback__)[-1]
        return Result(case, Outcome.CRASH, time.perf_counter() - t0,
                      f"{type(e).__name__}: {e} ({tb.filename.rsplit('/', 1)[-1]}:{tb.lineno})")
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    seconds = time.perf_counter() - t0
    if seconds > case.timeout_s:  # returned, but only after the deadline (C code that ignores the alarm)
        return Result(case, Outcome.HANG, seconds, f"returned after {seconds:.1f} s > {case.timeout_s:g} s")
    if not case.valid:
        return Result(case, Outcome.SILENT, seconds, f"returned {type(out).__name__}")
    problem = case.check(out) if case.check is not None else None
    if problem:
        return Result(case, Outcome.CRASH, seconds, f"wrong result: {problem}")
    return Result(case, Outcome.OK, seconds)


@dataclass
class Tally:
    counts: dict[str, dict[str, int]] = field(default_factory=dict)  # class -> outcome -> count
    failures: list[Result] = field(default_factory=list)  # crash, silent, hang and refused results
    seconds: dict[str, float] = field(default_factory=dict)  # class -> total time
    names: dict[str, dict[str, None]] = field(default_factory=dict)  # class -> the case names tried, in order

    def add(self, r: Result) -> None:
        self.names.setdefault(r.case.cls, {})[r.case.name] = None
        c = self.counts.setdefault(r.case.cls, dict.fromkeys(OUTCOMES, 0))
        c[r.outcome.value] += 1
        self.seconds[r.case.cls] = self.seconds.get(r.case.cls, 0.0) + r.seconds
        if r.outcome in (Outcome.CRASH, Outcome.SILENT, Outcome.HANG, Outcome.REFUSED):
            self.failures.append(r)

    def run(self, cases) -> Tally:
        for case in cases:
            self.add(run_case(case))
        return self

    @property
    def clean(self) -> bool:
        """0 crash, 0 silent, 0 hang, 0 refused valid input, in every class."""
        return not self.failures

    def markdown(self) -> str:
        lines = ["| class | tried | ok (valid) | typed error | refused valid | crash | silent | hang | time [s] |",
                 "|---|---|---|---|---|---|---|---|---|"]
        total = dict.fromkeys(OUTCOMES, 0)
        for cls, c in self.counts.items():
            lines.append(f"| {cls} | {sum(c.values())} | {c['ok']} | {c['typed']} | {c['refused']} | {c['crash']} | "
                         f"{c['silent']} | {c['hang']} | {self.seconds[cls]:.1f} |")
            for k in OUTCOMES:
                total[k] += c[k]
        lines.append(f"| **all** | {sum(total.values())} | {total['ok']} | {total['typed']} | {total['refused']} | "
                     f"{total['crash']} | {total['silent']} | {total['hang']} | {sum(self.seconds.values()):.1f} |")
        return "\n".join(lines)

    def failure_lines(self, limit: int = 50) -> list[str]:
        return [f"- [{r.outcome.value}] {r.case.cls} / {r.case.name}: {r.detail[:300]}" for r in self.failures[:limit]]
