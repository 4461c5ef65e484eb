"""``SelectConfig(check="ranked")``: the checker takes the candidates lazily, in rank order, and stops at the best
feasible one. What must hold, against ``check="all"`` (every candidate checked first) as the reference:

- without the consensus term the two give the same decision (winner, abstention and its reason, dropped
  candidates) and the same verdicts, margins and totals for every candidate ranked checked;
- with it, the winner is the first feasible candidate (with a checked plan) in the order ``_rank_key`` gives
  the totals ``log p + w log density`` with the density over *all* candidates, computed here from the parts;
- every candidate ranked above the winner is checked (a whole tie group at once); one never checked never
  wins and is reported as unchecked, not as infeasible;
- the winner's plan is the plan ``checked_plan`` gives it.
"""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from policies.adversarial import AdversarialScorer, generate
from policies.candidates import Observation
from policies.vla_sampler import VLALikeSampler
from reranker.consensus import consensus_log_density
from reranker.decision import (
    RANKED_BATCH,
    AbstainReason,
    CandidateScore,
    Reranker,
    SelectConfig,
    _rank_key,
    calibrate,
    checked_plan,
)
from reranker.errors import InvalidInputError


class FixedScorer:
    """p(aligned) drawn once per batch size from a seeded generator (``ties``: one value for all)."""

    image_size = (32, 32)

    def __init__(self, seed: int, ties: bool = False):
        self.seed, self.ties = seed, ties

    def score(self, image, text, candidates) -> np.ndarray:
        rng = np.random.default_rng([self.seed, len(candidates)])
        return np.full(len(candidates), 0.7) if self.ties else rng.uniform(0.05, 0.95, len(candidates))


@pytest.fixture(scope="module")
def batches(panda):
    """(q0, image, text, candidates): sampler batches of 16 in env scenes, then adversarial ones of 14."""
    env = gym.make("TabletopPanda-v0").unwrapped
    out = []
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        cands = VLALikeSampler().sample(Observation.from_env(env, obs["pixels"]), 16, np.random.default_rng([5, seed]))
        out.append((env.joint_positions(), obs["pixels"], info["task"], [c.trajectory for c in cands]))
    env.close()
    rng = np.random.default_rng(6)
    out.append((panda.q_start, np.zeros((32, 32, 3), np.uint8), "pick up the can",
                [x for _, x in generate(panda, panda.q_start, 14, rng)]))
    return out


def _decide(panda, scorer, batch, **cfg):
    q0, image, text, X = batch
    rr = Reranker(scorer, robot=panda, config=SelectConfig(threshold=0.0, **cfg))
    return rr, rr.select(image, text, X, q_start=q0)


def _fields(s: CandidateScore):
    return s.feasible, s.reasons, s.margins, s.total, s.p_aligned


@pytest.mark.parametrize("concurrent", [True, False])
def test_without_consensus_ranked_gives_the_decision_of_checking_everything(panda, batches, concurrent):
    unchecked = 0
    for b, batch in enumerate(batches):
        for seed in range(3):
            scorer = FixedScorer(seed) if b < 2 else AdversarialScorer(panda, batch[0])
            _, ref = _decide(panda, scorer, batch, consensus_weight=0.0, concurrent=concurrent, check="all")
            _, res = _decide(panda, scorer, batch, consensus_weight=0.0, concurrent=concurrent, check="ranked")
            assert (res.index, res.abstain_reason, res.dropped) == (ref.index, ref.abstain_reason, ref.dropped)
            assert res.n_infeasible <= ref.n_infeasible and ref.n_unchecked == 0
            for s, r in zip(res.scores, ref.scores, strict=True):
                assert s.checked == (res.feasibility[s.index] is not None)
                if s.checked:
                    assert _fields(s) == _fields(r)
                else:  # ranked below the winner, never a candidate to execute
                    assert not s.feasible and s.reasons == () and "feasibility" not in s.terms
                    assert _rank_key(r, 1e-6) > _rank_key(ref.scores[ref.index], 1e-6) or not r.feasible
            if ref.index is not None:
                np.testing.assert_array_equal(res.plan.q, ref.plan.q)
                # everything ranked above the winner was checked
                above = [r.index for r in ref.scores if _rank_key(r, 1e-6) < _rank_key(ref.scores[ref.index], 1e-6)]
                assert all(res.scores[i].checked for i in above)
            unchecked += res.n_unchecked
    assert unchecked > 0  # the lazy part ran: some decisions stopped before the last candidate


def test_with_consensus_the_winner_is_the_first_feasible_by_the_density_over_all_candidates(panda, batches):
    wins = 0
    for batch in batches:
        q0, image, text, X = batch
        for seed in range(3):
            scorer = FixedScorer(10 + seed)
            rr, res = _decide(panda, scorer, batch, consensus_weight=1.0, check="ranked")
            # the reference from the parts: every candidate checked, the density over all of them
            reports = rr.checker.check(X, q0)
            p = calibrate(scorer.score(None, text, X), 1.0)
            ld = consensus_log_density(X, np.ones(len(X), bool), 0.03)
            total = np.log(p) + ld
            ref = [CandidateScore(i, p[i], p[i], r.feasible, (), {"collision_distance": r.margins.collision_distance},
                                  {}, total[i] if r.feasible else -np.inf) for i, r in enumerate(reports)]
            order = [s.index for s in sorted(ref, key=lambda s: _rank_key(s, 1e-6)) if s.feasible]
            winner = next((i for i in order if checked_plan(rr.executor, rr.checker, X[i], q0, reports[i])[0]
                           is not None), None)
            assert res.index == winner
            if winner is not None:
                assert res.scores[winner].terms["consensus"] == pytest.approx(ld[winner], abs=1e-12)
                assert res.scores[winner].total == pytest.approx(total[winner], abs=1e-12)
                wins += 1
    assert wins >= 6


def test_a_tie_across_the_batch_boundary_is_checked_whole_and_goes_to_the_larger_margin(panda, batches):
    """Every total equal (one p for all, no consensus term): every candidate is checked, as with check="all",
    and the larger collision margin wins, wherever it lies in the order."""
    batch = batches[0]
    assert len(batch[3]) > RANKED_BATCH
    _, ref = _decide(panda, FixedScorer(0, ties=True), batch, consensus_weight=0.0, check="all")
    _, res = _decide(panda, FixedScorer(0, ties=True), batch, consensus_weight=0.0, check="ranked")
    assert res.n_unchecked == 0 and res.index == ref.index
    best = max((s for s in ref.scores if s.feasible), key=lambda s: (s.margins["collision_distance"], -s.index))
    assert res.index == best.index


def test_abstentions_and_dropped_winners_match_checking_everything(panda, batches):
    q0, image, text, X = batches[2]
    infeasible = [x for x, r in zip(X, Reranker(FixedScorer(0), robot=panda).checker.check(X, q0), strict=True)
                  if not r.feasible]
    assert len(infeasible) >= 2
    for cands, cfg, reason in (
        (infeasible, {}, AbstainReason.NO_FEASIBLE),
        (X, {"threshold": 0.99}, AbstainReason.BELOW_THRESHOLD),
    ):
        for check in ("all", "ranked"):
            rr = Reranker(FixedScorer(1), robot=panda, config=SelectConfig(check=check, **cfg))
            res = rr.select(image, text, cands, q_start=q0)
            assert res.abstained and res.abstain_reason is reason and res.plan is None
            if reason is AbstainReason.NO_FEASIBLE:
                assert res.n_unchecked == 0 and res.n_infeasible == len(cands)
    # every feasible winner's timing refused: each is dropped in rank order, everything ends up checked
    from reranker.executor import Executor, ExecutorConfig
    out = {}
    for check in ("all", "ranked"):
        rr = Reranker(FixedScorer(2), robot=panda, config=SelectConfig(threshold=0.0, check=check))
        rr.executor = Executor(panda, ExecutorConfig(max_duration=0.05))
        out[check] = rr.select(image, text, X, q_start=q0)
    assert out["ranked"].abstain_reason is AbstainReason.TIMING_FAILED
    assert out["ranked"].dropped == out["all"].dropped and out["ranked"].n_unchecked == 0


def test_the_winners_plan_is_its_checked_plan_and_the_repr_counts_unchecked(panda, batches):
    q0, image, text, X = batches[0]
    rr, res = _decide(panda, FixedScorer(3), batches[0], check="ranked")
    rep = res.feasibility[res.index]
    plan, retimed, _ = checked_plan(rr.executor, rr.checker, X[res.index], q0, rep)
    np.testing.assert_array_equal(res.plan.q, plan.q)
    np.testing.assert_array_equal(res.plan.gripper, plan.gripper)
    assert res.retimed == retimed and rep.feasible and res.scores[res.index].checked
    assert res.timings["feasibility"] > 0 and res.timings["timing"] > 0
    if res.n_unchecked:
        assert "unchecked" in repr(res) and f"{res.n_unchecked} ranked below" in repr(res)


def test_check_mode_is_validated():
    with pytest.raises(InvalidInputError, match=r"check must be one of \['all', 'ranked'\]"):
        SelectConfig(check="lazy")
