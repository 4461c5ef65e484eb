"""The decision: ``reranker.select(image, text, candidates, q_start=q)`` picks the best of N candidate trajectories.

``reranker.select`` and ``reranker.Reranker`` (exported by the package) live here.

The decision, for one image and one instruction:

1. **feasibility** (``reranker.feasibility``): every candidate is checked from the start
   configuration (IK, branch flips, joint limits, self and table collision, manipulability, speed);
2. **alignment** (``reranker.scorer``): the PMAP scorer gives each candidate p(aligned), with the
   image and text side computed once; probabilities are calibrated by temperature scaling
   ``p_cal = sigmoid(logit(p) / T)`` (``T`` fitted on the validation split, stored with the model);
3. **ranking**: each candidate's score is a sum of named terms,
   ``total = log p_cal + feasibility`` with ``feasibility = 0`` (feasible) or ``-inf`` (not), so an
   infeasible candidate can never win; ties (within ``tie_tolerance``) go to the larger collision margin,
   then the lower index;
4. **abstention**: when no candidate is feasible, or the best calibrated probability is below
   ``threshold``, the result abstains with the reason and no trajectory (and, when nothing is feasible,
   ``warnings`` says if the candidates look like another convention: ``reranker.plausibility``);
5. **timing**: only the winner is time-parameterised with Ruckig (``Executor.plan``, which refuses a plan
   breaking a position, velocity, acceleration or jerk limit), and its timed samples, what the robot will be
   commanded, are checked again for collisions and position limits (``FeasibilityChecker.check_joint_path``:
   every sample and the straight segment between consecutive ones). Ruckig's blended corners may cut below the
   checked path (a low grasp over the table); such a plan is retimed from rest at every waypoint, exactly on
   the checked segments, and checked again. A winner whose timing or timed plan fails is dropped
   (``SelectionResult.dropped`` says why) and the next one is tried, so nothing that failed a check is returned.

With ``SelectConfig(check="ranked")`` stage 1 is lazy, as collision checking is in lazy motion planners: the
candidates are checked in rank order (batches of ``RANKED_BATCH``; a tie group whole) until the best-ranked
feasible one is found, so the winner and every candidate ranked above it carry the same verdicts as with
``check="all"`` and those ranked below it are not checked (``CandidateScore.checked``). While the scorer runs, the
checker takes the first ``RANKED_BATCH`` candidates in the order of the consensus term (which needs no scorer). The
consensus density is then over all candidates, not only the feasible ones.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import time
import warnings
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from reranker.consensus import consensus_log_density
from reranker.errors import InvalidInputError, RerankerWarning
from reranker.inputs import check_text, to_numpy
from reranker.scorer.backends import InlineScoring, ProcessScoring, ScoringBackend, ThreadScoring, WorkerSettings
from reranker.trajectory import as_batch, valid_stack

if TYPE_CHECKING:  # the executor, the checker and the worker load with a Reranker (see Reranker.__init__)
    from reranker.executor import Executor, JointPlan
    from reranker.feasibility import FeasibilityChecker
    from reranker.feasibility.report import FeasibilityReport, PathReport
    from reranker.robots import Robot
    from reranker.scorer.service import ScorerProcess

# Supported inputs (larger ones are refused with an InvalidInputError / InvalidTrajectoryError): N <= 256
# candidates and N x T <= 65,536 waypoints in all (reranker.trajectory.MAX_CANDIDATES, MAX_BATCH_WAYPOINTS),
# images up to MAX_IMAGE_SIDE pixels a side, instructions up to MAX_TEXT_CHARS characters.
MAX_TEXT_CHARS = 1000
MAX_IMAGE_SIDE = 4096  # [px] the scorer sees 224 x 224 anyway
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "default"
CALIBRATION_FILE = "calibration.json"
CHECK_MODES = ("all", "ranked")  # SelectConfig.check
# check="ranked": candidates checked per checker call (a call costs ~2.5 ms plus ~0.4 ms a candidate at T = 64)
RANKED_BATCH = 8
RETREAT_LIFT_M = 0.10  # [m] Reranker.plan_retreat: the hand rises this much before the arm returns to its start pose
RETREAT_LIFT_STEP_M = 0.01  # [m] between the lift's waypoints


class AbstainReason(str, Enum):
    NO_FEASIBLE = "no_feasible_candidate"
    BELOW_THRESHOLD = "no_candidate_above_threshold"
    TIMING_FAILED = "timing_failed_for_every_candidate"


@dataclass(frozen=True)
class SelectConfig:
    """Policy of the decision: thresholds, ties and which stages run."""

    threshold: float = 0.5  # abstain when the best calibrated p(aligned) is below this
    abstain: bool = True  # False: always return the best feasible candidate
    # False: skip the filter and the timed plan's collision check (an ablation: the plan then keeps its limits
    # only, and an unreachable winner fails timing)
    feasibility: bool = True
    # calibration: None = the checkpoint's (its calibration.json, validated; 1.0 with a warning if it has
    # none); a number overrides it. So SelectConfig(threshold=0.3) keeps the checkpoint's temperature.
    temperature: float | None = None
    tie_tolerance: float = 1e-6  # totals closer than this are ties
    # Score on a second thread while the checker runs (the scorer then scores every candidate, including those
    # the checker rejects; the ranking is the same). The scorer's inputs are prepared on this thread and the
    # second one runs the whole network as one ONNX Runtime call (``PMAPScorer.prepare_score``), which holds no
    # interpreter lock, so the Pinocchio/coal checks and the network overlap on two cores. (Eager PyTorch takes
    # the lock back after each operator and waited for the checker's Python each time: both ran 2-3x slower.)
    concurrent: bool = True
    # Score in a worker process instead (``reranker.scorer.service.ScorerProcess``, started on the first
    # decision; needs a checkpoint on disk, i.e. ``Reranker.from_pretrained``): no interpreter lock shared
    # with the checker, so the two really overlap: at N = 64 the decision drops to about the checker's time
    # plus the winner's timing (benchmarks/results/decision.md). The worker is a fresh interpreter that never
    # imports the caller's ``__main__``: a script needs no ``if __name__ == "__main__":`` guard.
    scorer_process: bool = False
    # Faults of that worker: an answer later than ``scorer_timeout_s`` [s] after the request, or a worker that
    # died, gets the worker killed (by pid) and restarted, and the scoring retried up to ``scorer_retries``
    # times; then the decision fails with a ScorerWorkerError. Loading waits up to ``scorer_start_timeout_s``.
    scorer_timeout_s: float = 30.0
    scorer_start_timeout_s: float = 120.0
    scorer_retries: int = 1
    # Consensus term (not in the paper): ``consensus_weight * log density`` with density = mean over the other
    # feasible candidates of exp(-d^2 / 2 sigma^2), d = mean waypoint distance [m] after resampling both to
    # ``reranker.consensus.CONSENSUS_WAYPOINTS`` (+ 5 cm per unit of mean gripper mismatch),
    # sigma = ``consensus_bandwidth_m``.
    # A policy's samples concentrate on its mode; a plan far from every other sample is more often a
    # failure. 0 turns it off (the ranking is PMAP alone). 1.0 is the smallest of {0.5, 1, 2, 4} that reached
    # the best success rate on the tuning episodes (seeds 2,000,000+, disjoint from the reported ones).
    consensus_weight: float = 1.0
    consensus_bandwidth_m: float = 0.03
    # Which candidates the checker checks (with the filter on).
    # "all": every one, before the ranking; every CandidateScore has its verdict, and the consensus density is
    #   over the feasible candidates.
    # "ranked": lazily, in rank order, until the best-ranked feasible candidate is found (lazy collision
    #   checking, as in lazy motion planners): the winner and every candidate ranked above it are checked
    #   exactly as with "all", those ranked below the winner are not (``CandidateScore.checked`` False, their
    #   ``feasibility`` report None), and a winner's timed plan is checked as always. The consensus density is
    #   then over all candidates, feasible or not (it cannot wait for every verdict): the one difference in
    #   what wins. While the scorer runs, the checker takes the first RANKED_BATCH candidates in the consensus
    #   term's order (it needs no scorer).
    check: str = "all"

    def __post_init__(self):
        inf = math.inf
        for key, lo, hi, strict in (("threshold", 0.0, 1.0, False), ("tie_tolerance", 0.0, inf, False),
                                    ("consensus_weight", 0.0, inf, False), ("consensus_bandwidth_m", 0.0, inf, True),
                                    ("scorer_timeout_s", 0.0, inf, True), ("scorer_start_timeout_s", 0.0, inf, True)):
            _check_number(key, getattr(self, key), lo, hi, strict)
        if self.temperature is not None:
            _check_number("temperature", self.temperature, 0.0, inf, True)
        for key in ("abstain", "feasibility", "concurrent", "scorer_process"):
            if not isinstance(getattr(self, key), (bool, np.bool_)):
                raise InvalidInputError(f"SelectConfig.{key} must be True or False; got {getattr(self, key)!r}")
        if self.check not in CHECK_MODES:
            raise InvalidInputError(f"SelectConfig.check must be one of {list(CHECK_MODES)}; got {self.check!r}")
        r = self.scorer_retries
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 0 <= r <= 10:
            raise InvalidInputError(f"SelectConfig.scorer_retries must be an integer in [0, 10]; got {r!r}")


def _check_number(key: str, v, lo: float, hi: float, strict_low: bool) -> None:
    """A real, finite (or, for an upper bound of inf, not NaN/inf) number in [lo, hi] ((lo, hi] if strict)."""
    ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
    ok = ok and math.isfinite(v) and (v > lo if strict_low else v >= lo) and v <= hi
    if not ok:
        rng = f"{'(' if strict_low else '['}{lo:g}, {hi:g}{']' if hi < math.inf else ')'}"
        raise InvalidInputError(f"SelectConfig.{key} must be a finite number in {rng}; got {v!r}")


@dataclass(frozen=True)
class CandidateScore:
    """Why a candidate ranks where it does: ``total == sum(terms.values())``."""

    index: int
    p_aligned: float  # calibrated scorer probability
    p_raw: float  # before calibration
    feasible: bool
    reasons: tuple[str, ...]  # feasibility Reason names, empty when feasible
    margins: dict[str, float]  # collision distance [m], joint-limit distance [rad], manipulability
    terms: dict[str, float]
    total: float
    # False: not checked, ranked below the winner with SelectConfig(check="ranked") (feasible False, no reasons,
    # no margins, no feasibility term: it was never a candidate to execute)
    checked: bool = True


@dataclass
class SelectionResult:
    index: int | None  # the chosen candidate, None when abstaining
    trajectory: np.ndarray | None  # (T, 8)
    abstained: bool
    abstain_reason: AbstainReason | None
    scores: list[CandidateScore]
    plan: JointPlan | None = None  # the winner's timed joint trajectory
    feasibility: list[FeasibilityReport | None] = field(default_factory=list)  # per candidate (None when skipped)
    timings: dict[str, float] = field(default_factory=dict)  # [s] per stage
    q_start: np.ndarray | None = None  # (nq,) [rad] the configuration every candidate was checked and timed from
    warnings: tuple[str, ...] = ()  # hints about inputs that look like another convention (reranker.plausibility)
    dropped: dict[int, str] = field(default_factory=dict)  # candidates dropped at the timing stage -> why
    retimed: bool = False  # the winner's blended plan failed its check; the plan rests at every waypoint

    @property
    def n_infeasible(self) -> int:
        """Candidates the checker rejected (not those it never checked: ``n_unchecked``)."""
        return sum(s.checked and not s.feasible for s in self.scores)

    @property
    def n_unchecked(self) -> int:
        """Candidates ranked below the winner and never checked (``SelectConfig(check="ranked")``), else 0."""
        return sum(not s.checked for s in self.scores)

    def __repr__(self) -> str:
        """A short summary: the winner (or why it abstained), its p(aligned), why the others were rejected."""
        n = len(self.scores)
        if self.abstained or self.index is None:
            head = f"abstained: {self.abstain_reason.value if self.abstain_reason else 'unknown'}"
        else:
            w = self.scores[self.index]
            dur = getattr(self.plan, "duration", None)
            head = (f"winner {self.index}, p_aligned {w.p_aligned:.3f}, total {w.total:.3f}"
                    + (f", plan {dur:.2f} s" if dur is not None else ""))
        reasons = Counter(r for s in self.scores for r in s.reasons)
        why = ", ".join(f"{r} x{k}" for r, k in reasons.most_common()) or "none"
        tail = f"; {len(self.warnings)} warning(s)" if self.warnings else ""
        n_checked = n - self.n_unchecked
        checked = f"{n_checked - self.n_infeasible}/{n} feasible" if n_checked == n else \
            f"{n_checked - self.n_infeasible}/{n_checked} checked feasible ({self.n_unchecked} ranked below, unchecked)"
        return f"SelectionResult({head}; {checked}; rejected for: {why}{tail})"


def validate_image(image) -> np.ndarray:
    """An RGB image, uint8 (H, W, 3), 8 to ``MAX_IMAGE_SIDE`` pixels a side (a torch tensor is converted; any
    memory layout, e.g. ``img[::-1]``, is accepted and made contiguous); anything else is refused."""
    image = to_numpy(image)
    if not isinstance(image, np.ndarray):
        raise InvalidInputError(f"image must be a numpy uint8 array (H, W, 3); got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 8:
        raise InvalidInputError(f"image must have shape (H, W, 3) with H, W >= 8 (RGB, HWC); got {image.shape}")
    if max(image.shape[:2]) > MAX_IMAGE_SIDE:
        raise InvalidInputError(f"image is {image.shape[0]} x {image.shape[1]} pixels; at most {MAX_IMAGE_SIDE} a side "
                                "are supported (the scorer sees 224 x 224: downscale it first)")
    if image.dtype != np.uint8:
        raise InvalidInputError(f"image must be uint8 in [0, 255]; got dtype {image.dtype}")
    return np.ascontiguousarray(image)


def validate_text(text) -> str:
    """An instruction: see ``reranker.inputs.check_text`` (visible characters, valid Unicode, bounded length)."""
    return check_text(text, name="text", max_chars=MAX_TEXT_CHARS)


def calibrate(p: np.ndarray, temperature: float) -> np.ndarray:
    """Temperature scaling of a 2-way softmax: ``sigmoid(logit(p) / T)``."""
    p = np.clip(np.asarray(p, dtype=np.float64), 1e-12, 1 - 1e-12)
    return 1.0 / (1.0 + np.exp(-np.log(p / (1 - p)) / temperature))


class Reranker:
    """Loads the scorer, its encoders and the robot once; ``select`` makes one decision."""

    def __init__(self, scorer, *, robot="panda", scene=None, config: SelectConfig = SelectConfig(),
                 calibration: dict | None = None):
        # the checker and executor (Pinocchio) load with a Reranker: `import reranker` stays light
        from reranker.executor import Executor
        from reranker.feasibility import FeasibilityChecker

        if not isinstance(config, SelectConfig):
            raise InvalidInputError(f"config must be a SelectConfig; got {type(config).__name__}")
        self.scorer = scorer
        self.config = config
        self.calibration = calibration  # the checkpoint's validated calibration report; None: uncalibrated
        self.checker = FeasibilityChecker(robot, scene)
        self.robot = self.checker.robot
        self.executor = Executor(self.robot)
        self._scorer_path: Path | None = None  # the checkpoint on disk (from_pretrained), for scorer_process
        self._lexicon_extended = False  # extend_lexicon: the scorer in memory differs from the one on disk
        self._device = "cpu"
        self._trust_remote_code = False
        # the scoring back-ends (reranker.scorer.backends), one per mode, created on the first decision that asks
        # for it; a copy of this reranker (select(config=...)) shares them, so a worker it starts stays here
        self._backends: dict[str, ScoringBackend] = {}

    @property
    def temperature(self) -> float:
        """The calibration temperature in use: ``config.temperature`` if set, else the checkpoint's, else 1."""
        if self.config.temperature is not None:
            return float(self.config.temperature)
        return 1.0 if self.calibration is None else float(self.calibration["temperature"])

    @classmethod
    def from_pretrained(cls, path: str | Path = DEFAULT_CHECKPOINT, *, robot="panda", scene=None,
                        config: SelectConfig | None = None, device: str = "cpu", revision: str | None = None,
                        cache_dir: str | Path | None = None, trust_remote_code: bool = False) -> Reranker:
        """A reranker on the scorer checkpoint ``path`` (default: the model shipped with the project): a
        checkpoint folder, its ``model.safetensors``, or a Hub repo id in the local Hub cache (``reranker.hub``;
        nothing is downloaded).

        The checkpoint is validated (``reranker.scorer.checkpoint``: digest over weights, config and
        calibration); its calibration is used unless ``config.temperature`` is set, and a checkpoint without
        one is loaded with a ``RerankerWarning``. ``trust_remote_code``: allow an encoder folder that the
        checkpoint's config names to run the Python code it ships (never implied by the checkpoint).
        """
        # the scorer (torch) loads with a Reranker: `import reranker` stays light (tests/test_architecture.py)
        from reranker.hub import resolve_pretrained
        from reranker.scorer.checkpoint import read_calibration
        from reranker.scorer.hub import MODEL_FILE, TRAIN_HINT
        from reranker.scorer.model import PMAPScorer

        path = resolve_pretrained(path, required=MODEL_FILE, what="scorer checkpoint", revision=revision,
                                  cache_dir=cache_dir, hint=TRAIN_HINT)
        scorer = PMAPScorer.from_pretrained(path, device=device, trust_remote_code=bool(trust_remote_code))
        cfg = config or SelectConfig()
        calibration = read_calibration(path)
        if calibration is None and cfg.temperature is None:
            warnings.warn(f"the scorer checkpoint {path} has no calibration: p(aligned) is used uncalibrated "
                          "(temperature 1.0), which moves abstention and the ranking against the other terms; "
                          "calibrate it (reranker.calibration.calibrate_checkpoint) or set "
                          "SelectConfig(temperature=...)",
                          RerankerWarning, stacklevel=2)
        rr = cls(scorer, robot=robot, scene=scene, config=cfg, calibration=calibration)
        rr._scorer_path, rr._device, rr._trust_remote_code = path, device, bool(trust_remote_code)
        return rr

    def _scoring(self) -> ScoringBackend:
        """The back-end of this decision's mode: the scorer in a worker process while the checker runs
        (``scorer_process``), on a second thread (``concurrent``), or after the checker (also whenever the
        filter is off)."""
        cfg = self.config
        mode = "inline"
        if cfg.feasibility and (cfg.scorer_process or cfg.concurrent):
            mode = "process" if cfg.scorer_process else "thread"
        settings = WorkerSettings(timeout_s=cfg.scorer_timeout_s, start_timeout_s=cfg.scorer_start_timeout_s,
                                  retries=cfg.scorer_retries)
        backend = self._backends.get(mode)
        if backend is None:
            if mode == "process":
                backend = ProcessScoring(self._worker_checkpoint(), device=self._device, settings=settings)
            else:
                backend = (ThreadScoring if mode == "thread" else InlineScoring)(self.scorer)
            self._backends[mode] = backend
        if isinstance(backend, ProcessScoring):
            backend.settings = settings  # the config may have changed since the last decision
        return backend

    def extend_lexicon(self, entries: Mapping[str, str]) -> None:
        """Say how objects look that the scorer's lexicon does not name (``{"sprite can": "green sprite can"}``;
        ``PMAPScorer.extend_lexicon``), for the decisions that follow. A scorer worker loads its checkpoint from
        disk, so with ``SelectConfig.scorer_process`` save the extended scorer (``rr.scorer.save_pretrained``)
        and load that folder instead."""
        self.scorer.extend_lexicon(entries)
        self._lexicon_extended = True
        backend = self._backends.pop("process", None)
        if backend is not None:
            backend.close()

    def _worker_checkpoint(self) -> Path:
        """The checkpoint a scorer worker loads: the one ``from_pretrained`` read, without remote code."""
        if self._lexicon_extended:
            raise InvalidInputError("SelectConfig.scorer_process loads the scorer from disk, but its lexicon was "
                                    "extended in memory (Reranker.extend_lexicon): save it with "
                                    "rr.scorer.save_pretrained(folder) and load that folder, or set "
                                    "scorer_process=False")
        if self._scorer_path is None:
            raise InvalidInputError("SelectConfig.scorer_process needs the scorer checkpoint on disk: build the "
                                    "Reranker with Reranker.from_pretrained(path), or set scorer_process=False")
        if self._trust_remote_code:
            raise InvalidInputError("SelectConfig.scorer_process does not run encoders with trust_remote_code; "
                                    "set scorer_process=False")
        return self._scorer_path

    @property
    def scorer_worker(self) -> ScorerProcess | None:
        """The scorer's worker process (``SelectConfig.scorer_process``): the last one started, alive or not;
        None before the first and after ``close``."""
        backend = self._backends.get("process")
        return backend.worker if isinstance(backend, ProcessScoring) else None

    def close(self) -> None:
        """Stop the scorer's worker process (within a second, nothing left running) and thread, if any; the next
        decision starts them again."""
        for backend in self._backends.values():
            backend.close()

    def _resize(self, image: np.ndarray) -> np.ndarray:
        """Resize to the scorer's input size, with the same preprocessing as its training data."""
        # reranker.scorer.data imports torch: `import reranker` stays light (tests/test_architecture.py)
        from reranker.scorer.data import resize_image

        return resize_image(image, tuple(self.scorer.image_size))

    def select(self, image: np.ndarray, text: str, candidates, *, q_start: np.ndarray | None = None,
               time_winner: bool = True) -> SelectionResult:
        """One decision (see the module docstring) for ``image`` uint8 (H, W, 3), the instruction ``text`` and
        N ``candidates`` (T, 8) (arrays, an (N, T, 8) array, ``EETrajectory`` or ``Candidate`` objects),
        from the robot's current joint positions ``q_start`` (nq,) [rad], which is required: a plan timed
        from anywhere else would start where the arm is not."""
        cfg = self.config
        image, text = validate_image(image), validate_text(text)
        if q_start is None:
            raise InvalidInputError(
                f"q_start is required: the robot's current {self.robot.nq} joint positions [rad] (joints "
                f"{list(self.robot.config.arm_joints)}; TabletopEnv: env.joint_positions()), since every candidate "
                f"is checked and timed from there; to plan from the robot config's start pose pass "
                f"q_start=Reranker.robot.q_start ({np.round(self.robot.q_start, 3).tolist()})")
        q0 = self.robot.validate_q_start(q_start)
        X = valid_stack(candidates)  # the common case, validated at once: one (N, T, 8) array
        cands = as_batch(candidates) if X is None else X
        timings = {}
        t0 = time.perf_counter()
        small = self._resize(image)
        if cfg.feasibility and cfg.check == "ranked":
            return self._select_ranked(small, text, cands, q0, t0, time_winner=time_winner)

        def check() -> list[FeasibilityReport | None]:
            reports: list[FeasibilityReport | None] = [None] * len(cands)  # the filter off: no verdicts
            if cfg.feasibility:
                reports = list(self.checker.check(cands, q0))
            timings["feasibility"] = time.perf_counter() - t0
            return reports

        reports, scored = self._scoring().score(small, text, cands, meanwhile=check,
                                                consensus=cfg.consensus_weight > 0)
        p_raw, timings["scoring"], distances = scored.p_raw, scored.seconds, scored.distances  # (N,)
        timings["feasibility_and_scoring"] = time.perf_counter() - t0  # wall time of both (they may overlap)
        p_cal = calibrate(p_raw, self.temperature)
        feasible_mask = np.array([True if rep is None else bool(rep.feasible) for rep in reports])
        log_density = consensus_log_density(cands, feasible_mask, cfg.consensus_bandwidth_m, distances) \
            if cfg.consensus_weight > 0 else None
        scores = []
        for i, (p, pr, rep) in enumerate(zip(p_cal, p_raw, reports, strict=True)):
            feasible = bool(feasible_mask[i])
            terms = {"log_p_aligned": float(np.log(p)), "feasibility": 0.0 if feasible else float("-inf")}
            if log_density is not None:
                terms["consensus"] = float(cfg.consensus_weight * log_density[i])
            margins = {} if rep is None else {k: float(v) for k, v in _margins(rep).items()}
            reasons = () if rep is None else tuple(r.name for r in rep.reasons)
            scores.append(CandidateScore(index=i, p_aligned=float(p), p_raw=float(pr), feasible=feasible,
                                         reasons=reasons, margins=margins, terms=terms,
                                         total=float(sum(terms.values()))))
        order = sorted(range(len(scores)), key=lambda i: _rank_key(scores[i], cfg.tie_tolerance))
        result = SelectionResult(index=None, trajectory=None, abstained=True, abstain_reason=None, scores=scores,
                                 timings=timings, feasibility=list(reports), q_start=q0)
        feasible_order = [i for i in order if scores[i].feasible]
        result.warnings = _hints(cands, q0, self.robot, any_feasible=bool(feasible_order))
        if not feasible_order:
            result.abstain_reason = AbstainReason.NO_FEASIBLE
            return result
        if cfg.abstain and scores[feasible_order[0]].p_aligned < cfg.threshold:
            result.abstain_reason = AbstainReason.BELOW_THRESHOLD
            return result
        t3 = time.perf_counter()
        for i in feasible_order:
            plan, retimed = None, False
            if time_winner:
                plan, retimed, why = self._checked_plan(cands[i], q0, reports[i])
                if plan is None:
                    result.dropped[i] = why
                    continue
            result.index, result.trajectory, result.plan, result.retimed = i, cands[i], plan, retimed
            result.abstained, result.abstain_reason = False, None
            break
        else:
            result.abstain_reason = AbstainReason.TIMING_FAILED
        timings["timing"] = time.perf_counter() - t3
        return result

    def _checked_plan(self, trajectory: np.ndarray, q0: np.ndarray,
                      report: FeasibilityReport | None) -> tuple[JointPlan | None, bool, str]:
        return checked_plan(self.executor, self.checker, trajectory, q0, report)

    def plan_retreat(self, q_now: np.ndarray, *, lift_m: float = RETREAT_LIFT_M) -> tuple[JointPlan | None, str]:
        """A checked motion from ``q_now`` [rad] back to the robot's start pose ``robot.q_start``, the gripper
        open: (its timed plan, "") or (None, why). The start pose is where a pre-manipulation decision is taken
        from: the pose of the scorer's training images and of a base policy's demonstrations, so deciding again
        after a motion that did not succeed is best done from there.

        The hand first rises ``lift_m`` [m] straight up (solved and checked like a candidate,
        ``FeasibilityChecker.check``, from ``q_now``), then the arm moves in joint space to the start pose. The
        path is timed from rest at every vertex, exactly on its straight joint segments
        (``Executor.plan_joint_path``: every limit kept), and its timed samples are checked for collisions and
        position limits (``FeasibilityChecker.check_joint_path``), as a winner's are. If the lift is refused the
        arm goes straight back; if that is refused too, None and why. Already at the start pose: a one-sample
        plan.

        Raises:
            InvalidInputError: ``q_now`` not a valid (nq,) configuration, ``lift_m`` not a finite number >= 0.
        """
        from reranker.robots import Q_LIMIT_TOL_RAD

        q0 = self.robot.validate_q_start(q_now, name="q_now")
        if isinstance(lift_m, bool) or not (isinstance(lift_m, (int, float, np.integer, np.floating))
                                            and math.isfinite(lift_m) and lift_m >= 0):
            raise InvalidInputError(f"lift_m must be a finite number >= 0 [m]; got {lift_m!r}")
        home = np.asarray(self.robot.q_start, dtype=np.float64)
        if np.abs(q0 - home).max() <= Q_LIMIT_TOL_RAD:
            return self.executor.plan_joint_path(np.stack([q0, q0]), gripper=0.0)
        why = []
        paths = []
        if lift_m > 0:
            x = self.robot.fk_xyzquat(q0)  # (x, y, z, qx, qy, qz, qw) of the hand now
            K = max(2, math.ceil(lift_m / RETREAT_LIFT_STEP_M) + 1)
            lift = np.zeros((K, 8))
            lift[:, :7] = x
            lift[:, 2] = x[2] + np.linspace(0.0, lift_m, K)
            report = self.checker.check(lift[None], q0)[0]
            if report.feasible:
                paths.append(("lift", np.vstack([q0, report.q_path, home])))
            else:
                why.append(f"lift: {', '.join(r.name for r in report.reasons)}")
        paths.append(("straight", np.vstack([q0, home])))
        for name, path in paths:
            plan, message = self.executor.plan_joint_path(path, gripper=0.0)
            if plan is None:
                why.append(f"{name}: {message}")
                continue
            verdict = self.checker.check_joint_path(plan.q)
            if verdict.feasible:
                return plan, ""
            why.append(f"{name}: {_path_failure(verdict)}")
        return None, "; ".join(why)

    def _select_ranked(self, small: np.ndarray, text: str, cands, q0: np.ndarray, t0: float, *,
                       time_winner: bool) -> SelectionResult:
        """``select`` with ``SelectConfig(check="ranked")``: stages 1-5 of the module docstring, the checker
        taking the candidates in rank order and stopping at the best feasible one (``_RankedChecks``)."""
        cfg = self.config
        backend = self._scoring()
        lazy = _RankedChecks(self, cands, q0)
        _, scored = backend.score(small, text, cands, meanwhile=lazy.meanwhile, consensus=False)
        timings = {"scoring": scored.seconds, "feasibility_and_scoring": time.perf_counter() - t0}
        p_raw = scored.p_raw  # (N,)
        p_cal = calibrate(p_raw, self.temperature)
        terms = [{"log_p_aligned": float(np.log(p))} for p in p_cal]
        if cfg.consensus_weight > 0:
            for i, term in enumerate(terms):
                term["consensus"] = float(cfg.consensus_weight * lazy.log_density[i])
        totals = np.array([float(sum(term.values())) for term in terms])
        result = SelectionResult(index=None, trajectory=None, abstained=True, abstain_reason=None, scores=[],
                                 timings=timings, q_start=q0)
        reason = AbstainReason.NO_FEASIBLE  # until a feasible candidate comes up
        for k, i in enumerate(lazy.feasible_in_rank_order(totals, cfg.tie_tolerance)):
            if k == 0 and cfg.abstain and p_cal[i] < cfg.threshold:
                reason = AbstainReason.BELOW_THRESHOLD
                break
            reason = AbstainReason.TIMING_FAILED  # until one of them gets a checked plan
            plan, retimed = None, False
            if time_winner:
                plan, retimed, why_not = lazy.plan(i)
                if plan is None:
                    result.dropped[i] = why_not
                    continue  # the next feasible candidate in rank order
            result.index, result.trajectory, result.plan, result.retimed = i, cands[i], plan, retimed
            result.abstained = False
            break
        result.abstain_reason = None if not result.abstained else reason
        for i, (p, pr, term) in enumerate(zip(p_cal, p_raw, terms, strict=True)):
            rep = lazy.reports.get(i)
            if rep is None:  # ranked below the winner: never checked, never a candidate to execute
                result.scores.append(CandidateScore(index=i, p_aligned=float(p), p_raw=float(pr), feasible=False,
                                                    reasons=(), margins={}, terms=term, total=float(totals[i]),
                                                    checked=False))
                continue
            ok = bool(rep.feasible)
            term = {"log_p_aligned": term["log_p_aligned"], "feasibility": 0.0 if ok else float("-inf"),
                    **({"consensus": term["consensus"]} if "consensus" in term else {})}
            result.scores.append(CandidateScore(index=i, p_aligned=float(p), p_raw=float(pr), feasible=ok,
                                                reasons=tuple(r.name for r in rep.reasons),
                                                margins={k: float(v) for k, v in _margins(rep).items()},
                                                terms=term, total=float(sum(term.values()))))
        result.feasibility = [lazy.reports.get(i) for i in range(len(cands))]
        result.warnings = _hints(cands, q0, self.robot, any_feasible=reason is not AbstainReason.NO_FEASIBLE)
        timings["feasibility"], timings["timing"] = lazy.seconds["feasibility"], lazy.seconds["timing"]
        return result


def checked_plan(executor: Executor, checker: FeasibilityChecker, trajectory: np.ndarray, q0: np.ndarray,
                 report: FeasibilityReport | None) -> tuple[JointPlan | None, bool, str]:
    """Stage 5 for one candidate: (its timed plan or None, whether it was retimed on the path, why not).

    The plan crosses the checker's joint path ``report.q_path`` and keeps every limit (``Executor.plan``); its
    samples must pass ``checker.check_joint_path``, first as blended, then timed from rest to rest at every
    waypoint (``max_deviation_rad=0``). With the filter off (``report`` None) the plan is not checked.
    """
    q_path = None if report is None else report.q_path
    plan, rep = executor.plan(trajectory, q0, q_path=q_path)
    if plan is None:
        return None, False, rep.message
    if report is None:
        return plan, False, ""
    verdict = checker.check_joint_path(plan.q)
    if verdict.feasible:
        return plan, False, ""
    blended = _path_failure(verdict)
    plan, rep = executor.plan(trajectory, q0, q_path=q_path, max_deviation_rad=0.0)
    if plan is None:
        return None, True, f"blended plan: {blended}; rest-to-rest plan: {rep.message}"
    verdict = checker.check_joint_path(plan.q)
    if verdict.feasible:
        return plan, True, ""
    return None, True, f"blended plan: {blended}; rest-to-rest plan: {_path_failure(verdict)}"


class _RankedChecks:
    """``SelectConfig(check="ranked")``: the checker's verdicts of one decision, taken lazily.

    ``meanwhile`` runs while the scorer does (``ScoringBackend.score``): the consensus term over all candidates,
    then the first ``RANKED_BATCH`` candidates in its order are checked. ``feasible_in_rank_order`` then yields the
    feasible candidates in the order ``Reranker.select`` with ``check="all"`` ranks them (``_rank_key``: total, then
    collision margin, then index), checking every candidate before it yields one ranked below it, a whole tie group
    at once, in batches of ``RANKED_BATCH``.
    """

    def __init__(self, rr: Reranker, cands, q0: np.ndarray) -> None:
        self.rr, self.cands, self.q0 = rr, cands, q0
        self.reports: dict[int, FeasibilityReport] = {}
        self.seconds = {"feasibility": 0.0, "timing": 0.0}
        self.log_density = np.zeros(len(cands))

    def check(self, idx: list[int]) -> None:
        t = time.perf_counter()
        batch = self.cands[idx] if isinstance(self.cands, np.ndarray) else [self.cands[i] for i in idx]
        for i, rep in zip(idx, self.rr.checker.check(batch, self.q0), strict=True):
            self.reports[i] = rep
        self.seconds["feasibility"] += time.perf_counter() - t

    def plan(self, i: int) -> tuple[JointPlan | None, bool, str]:
        """``checked_plan`` of the checked candidate ``i``."""
        t = time.perf_counter()
        out = self.rr._checked_plan(self.cands[i], self.q0, self.reports[i])
        self.seconds["timing"] += time.perf_counter() - t
        return out

    def meanwhile(self) -> None:
        cfg, N = self.rr.config, len(self.cands)
        if cfg.consensus_weight > 0:
            self.log_density = consensus_log_density(self.cands, np.ones(N, dtype=bool), cfg.consensus_bandwidth_m)
        prior = sorted(range(N), key=lambda i: (-self.log_density[i], i))
        self.check(prior[:RANKED_BATCH])

    def feasible_in_rank_order(self, totals: np.ndarray, tol: float):
        """The feasible candidates, best first by ``_rank_key`` with ``totals`` (N,) (no feasibility term)."""
        with np.errstate(invalid="ignore"):
            q = np.floor(totals / tol) if tol > 0 else totals.copy()
        q = np.where(np.isfinite(totals), q, totals)
        order = sorted(range(len(totals)), key=lambda i: (-q[i], i))
        start = 0
        while start < len(order):
            stop = start + 1
            while stop < len(order) and q[order[stop]] == q[order[start]]:
                stop += 1
            group = order[start:stop]  # equal quantised totals: the collision margin decides among them
            todo = [i for i in group if i not in self.reports]
            if todo:
                ahead = [i for i in order[stop:] if i not in self.reports][:max(0, RANKED_BATCH - len(todo))]
                self.check(todo + ahead)
            group.sort(key=lambda i: (-_collision_margin(_margins(self.reports[i])), i))
            yield from (i for i in group if self.reports[i].feasible)
            start = stop


def _collision_margin(margins: Mapping[str, float]) -> float:
    """The margin ties are broken with: the collision distance among ``margins`` (0 without one)."""
    return next((float(v) for k, v in margins.items() if "collision" in k), 0.0)


def _hints(cands: np.ndarray | list[np.ndarray], q0: np.ndarray, robot: Robot, *,
           any_feasible: bool) -> tuple[str, ...]:
    """``reranker.plausibility.convention_hints``, each also issued as a ``RerankerWarning``."""
    # light and no cycle, so it could be a top import; left here while decision.py is mutation-tested
    from reranker.plausibility import convention_hints

    hints = convention_hints(cands, q0, robot, any_feasible=any_feasible)
    for h in hints:
        warnings.warn(h, RerankerWarning, stacklevel=3)
    return hints


def _path_failure(verdict: PathReport) -> str:
    """What a failed ``PathReport`` says, e.g. ``scene_collision at sample 212 (distance 0.0012 m)``."""
    where = ", ".join(f"{r.value} at sample {k}" for r, k in verdict.reason_samples.items())
    return f"{where} (closest distance {verdict.collision_distance:.4f} m)"


def _margins(report) -> dict[str, float]:
    m = report.margins
    if isinstance(m, dict):
        return m
    # the fields one by one: dataclasses.asdict deep-copies, 40 us a candidate
    return {f.name: getattr(m, f.name) for f in dataclasses.fields(m)}


def _rank_key(s: CandidateScore, tol: float):
    """Best first: higher total (quantised by ``tol``), then larger collision margin, then lower index."""
    total = s.total if np.isfinite(s.total) else -np.inf
    q = np.floor(total / tol) if tol > 0 and np.isfinite(total) else total
    margin = _collision_margin(s.margins)
    return (-q, -margin, s.index)


@functools.cache
def _default_reranker(checkpoint: str, robot: str) -> Reranker:
    return Reranker.from_pretrained(checkpoint, robot=robot)


def select(image: np.ndarray, text: str, candidates, *, q_start: np.ndarray | None = None, robot: str = "panda",
           checkpoint: str | Path = DEFAULT_CHECKPOINT, config: SelectConfig | None = None) -> SelectionResult:
    """One decision with a cached ``Reranker`` for (checkpoint, robot); see ``Reranker.select`` (``q_start``,
    the robot's current joint positions [rad], is required). ``config`` replaces the decision policy only:
    the checkpoint's calibration stays unless ``config.temperature`` is set."""
    if config is not None and not isinstance(config, SelectConfig):
        raise InvalidInputError(f"config must be a SelectConfig; got {type(config).__name__}")
    base = rr = _default_reranker(str(checkpoint), robot)
    if config is not None:  # same loaded scorer, checker, executor and calibration; another decision policy
        rr = copy.copy(base)
        rr.config = config
    return rr.select(image, text, candidates, q_start=q_start)  # a worker the copy starts stays in base._backends
