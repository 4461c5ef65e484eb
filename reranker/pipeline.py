"""One decision in the loop: sample N candidates, choose one by a strategy, execute only the winner.

Strategies (the selection-strategy study of the ablation scripts):

- ``first``: the first candidate (no reranking);
- ``random``: a uniformly random candidate (the control: reranking must beat it);
- ``feasibility``: a random candidate among the feasible ones;
- ``consensus``: the feasible candidate closest to the others (``reranker.consensus.consensus_log_density``), no scorer;
- ``scorer``: the highest scorer probability, no feasibility filter;
- ``reranker``: feasibility filter + scorer (``reranker.select`` (``reranker.decision``)), with abstention;
- ``oracle``: executes every candidate from the same initial state and succeeds when any does
  (the ceiling at this N).

A strategy that picks a trajectory which fails IK or timing executes nothing and fails
(``failure_reason = "infeasible"``); an abstention executes nothing and fails (``"abstained"``). The
``reranker`` executes the plan ``select`` timed and checked (``SelectionResult.plan``), as it stands.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from policies.candidates import Observation
from reranker.consensus import consensus_log_density
from reranker.errors import InvalidInputError, UnknownNameError
from reranker.executor import Executor

STRATEGIES = ("first", "random", "feasibility", "consensus", "scorer", "reranker", "oracle")
NEEDS_RERANKER = ("feasibility", "consensus", "scorer", "reranker")


@dataclass
class EpisodeResult:
    seed: int
    strategy: str
    task_family: str
    instruction: str
    n: int
    n_infeasible: int
    chosen: int | None
    chosen_family: str | None
    p_chosen: float | None
    abstained: bool
    success: bool
    failure_reason: str
    timings: dict[str, float] = field(default_factory=dict)  # [s] sampling, feasibility, scoring, timing, execution


@dataclass
class Decision:
    """Everything about one decision: the summary, the candidates, the image they were chosen on."""

    result: EpisodeResult
    candidates: list  # policies.candidates.Candidate
    image: np.ndarray  # (H, W, 3) uint8 pre-manipulation egocentric image
    selection: object | None = None  # reranker.decision.SelectionResult
    report: object | None = None  # reranker.executor.ExecutionReport of the executed candidate


class Pipeline:
    """Candidate source + reranker + executor on a ``TabletopEnv``.

    ``reranker`` may be None for the strategies that need no scorer (first, random, oracle).
    """

    def __init__(self, source, reranker=None, executor=None):
        self.source = source
        self.reranker = reranker
        self.executor = executor or Executor(reranker.robot if reranker is not None else "panda")

    def run(self, env, seed: int, n: int, strategy: str = "reranker", *, record_every: int = 0,
            rng: np.random.Generator | None = None):
        """Reset ``env`` to ``seed``, decide with ``strategy`` among ``n`` candidates, execute.

        Returns a ``Decision``; the candidate generator is ``rng`` or ``default_rng([seed, n])``, so
        every strategy sees the same candidates.
        """
        if strategy not in STRATEGIES:
            raise UnknownNameError(f"unknown strategy '{strategy}'; valid: {list(STRATEGIES)}")
        if strategy in NEEDS_RERANKER and self.reranker is None:
            raise InvalidInputError(f"strategy '{strategy}' needs a Reranker; this Pipeline has none")
        u = env.unwrapped
        obs, info = env.reset(seed=seed)
        rng = rng if rng is not None else np.random.default_rng([seed, n])
        t0 = time.perf_counter()
        cands = self.source.sample(Observation(obs["pixels"], obs["agent_pos"], info["task"], u), n, rng)
        trajs = [c.trajectory for c in cands]
        timings = {"sampling": time.perf_counter() - t0}
        q0 = u.joint_positions()
        sel, reports = None, None
        if strategy in ("scorer", "reranker"):
            # the reranker times (and checks) its winner; the scorer alone executes its pick unchecked
            sel = self.reranker.select(obs["pixels"], info["task"], trajs, q_start=q0,
                                       time_winner=strategy == "reranker")
            timings.update({k: sel.timings[k] for k in ("feasibility", "scoring") if k in sel.timings})
            reports = sel.feasibility
        elif strategy in ("feasibility", "consensus"):  # the filter alone: no scoring
            t1 = time.perf_counter()
            reports = self.reranker.checker.check(trajs, q0)
            timings["feasibility"] = time.perf_counter() - t1
        if sel is not None:  # (with SelectConfig(check="ranked"), those ranked below the winner are unchecked)
            n_infeasible = sel.n_infeasible
        else:
            n_infeasible = 0 if reports is None or reports[0] is None else sum(not r.feasible for r in reports)
        chosen, abstained = self._pick(strategy, n, trajs, reports, sel, np.random.default_rng([seed, n, 1]))
        p_chosen = None
        if sel is not None and chosen is not None:
            p_chosen = sel.scores[chosen].p_aligned
        if strategy == "oracle":
            return Decision(self._oracle(env, seed, n, cands, info, timings), cands, obs["pixels"])
        report = None
        if chosen is None:
            success, reason = False, "abstained"
        else:
            t1 = time.perf_counter()
            q_path = None
            if strategy in ("reranker", "feasibility", "consensus") and reports[chosen] is not None:
                q_path = reports[chosen].q_path  # execute exactly the joint path the checker verified
            plan = sel.plan if strategy == "reranker" else None  # the plan select checked, executed as it is
            report = self.executor.execute(env, trajs[chosen], record_every=record_every, q_path=q_path, plan=plan)
            timings["timing"] = (sel.timings["timing"] if plan is not None else
                                 report.timings.get("timing", 0.0) + report.timings.get("ik", 0.0))
            timings["execution"] = time.perf_counter() - t1 - timings["timing"]
            success, reason = report.success, report.failure_reason
        res = EpisodeResult(seed, strategy, info["task_family"], info["task"], n, n_infeasible, chosen,
                            None if chosen is None else cands[chosen].family, p_chosen, abstained,
                            bool(success), reason or "none", timings)
        return Decision(res, cands, obs["pixels"], sel, report)

    def _pick(self, strategy: str, n: int, trajs, reports, sel,
              pick_rng: np.random.Generator) -> tuple[int | None, bool]:
        """(the candidate ``strategy`` picks among the ``n``, or None; whether it abstained)."""
        if strategy == "first":
            return 0, False
        if strategy == "random":
            return int(pick_rng.integers(n)), False
        if strategy == "feasibility":
            ok = [i for i, r in enumerate(reports) if r.feasible]
            return (int(pick_rng.choice(ok)) if ok else int(pick_rng.integers(n))), False
        if strategy == "consensus":
            feasible = np.array([r.feasible for r in reports])
            if not feasible.any():
                return int(pick_rng.integers(n)), False
            ld = consensus_log_density(trajs, feasible, self.reranker.config.consensus_bandwidth_m)
            return int(np.flatnonzero(feasible)[np.argmax(ld[feasible])]), False
        if strategy == "scorer":
            return int(np.argmax([s.p_raw for s in sel.scores])), False
        if strategy == "reranker":
            return sel.index, sel.abstained
        return None, False  # the oracle executes every candidate itself

    def _oracle(self, env, seed, n, cands, info, timings):
        u = env.unwrapped
        saved = u.save_state()
        t1 = time.perf_counter()
        chosen, reason = None, "no_candidate_succeeds"
        for i, c in enumerate(cands):
            u.restore_state(saved)
            r = self.executor.execute(env, c.trajectory)
            if r.success:
                chosen, reason = i, "none"
                break
        timings["execution"] = time.perf_counter() - t1
        return EpisodeResult(seed, "oracle", info["task_family"], info["task"], n, 0, chosen,
                             None if chosen is None else cands[chosen].family, None, False, chosen is not None,
                             reason, timings)
