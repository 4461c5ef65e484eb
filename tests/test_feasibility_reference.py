"""The batched checker against the independent reference (``reranker/feasibility/reference.py``).

The reference shares no code with the checker beyond the robot model: plain loops, coal for every pair at
every configuration, every segment sampled every 1 mrad. Given the checker's joint path it must reach the same
verdict, reasons, first failing waypoints and margins (``compare_reports``; the one allowed difference is a
contact shallower than ``SWEPT_SLACK_M`` inside a segment, below the checker's resolution). The full comparison
(1,200 generated candidates, 400 sampler candidates, 400 grazing segments) is
``benchmarks/bench_reference.py``; its figures are in BENCHMARKS.md.
"""

from collections import Counter

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from policies.adversarial import KINDS, dip, generate
from policies.candidates import Observation
from policies.vla_sampler import VLALikeSampler
from reranker.feasibility import FeasibilityChecker, FeasibilityConfig, Reason, ReferenceChecker
from reranker.feasibility.reference import compare_reports


@pytest.fixture(scope="module")
def reference(panda):
    return ReferenceChecker(panda, step_rad=2e-3)  # the benchmark's 1 mrad, halved for the suite's time


def _compare(checker, reference, X, q0):
    """(checker reports, differences per candidate) on the checker's own joint paths."""
    reports = checker.check(X, q0)
    margin = checker.config.collision_margin_m
    return reports, [compare_reports(r, reference.check(x, q0, q_path=r.q_path), margin=margin)
                     for x, r in zip(X, reports, strict=True)]


@pytest.mark.slow
def test_generated_candidates_agree_with_the_reference(panda, checker, reference):
    """56 candidates of the 7 adversarial kinds, from the ready pose and from random starts around it: every
    reason the checker has is exercised, and nothing differs."""
    rng = np.random.default_rng(20)
    reasons, n = Counter(), 0
    for b in range(4):
        q0 = panda.q_start if b % 2 == 0 else np.clip(panda.q_start + rng.normal(0.0, 0.3, panda.nq),
                                                      panda.q_lower + 0.05, panda.q_upper - 0.05)
        pairs = generate(panda, q0, len(KINDS) * 2, rng)
        reports, diffs = _compare(checker, reference, [x for _, x in pairs], q0)
        for (kind, _), rep, d in zip(pairs, reports, diffs, strict=True):
            assert not d, f"{kind} candidate (batch {b}): {d}"
            reasons.update(rep.reasons)
            n += 1
    assert n == 56
    for r in (Reason.IK_FAILED, Reason.IK_JUMP, Reason.JOINT_LIMIT, Reason.SELF_COLLISION, Reason.SCENE_COLLISION):
        assert reasons[r] >= 2, reasons  # the comparison is not vacuous
    assert 10 <= sum(reasons.values()) and reasons[Reason.NEAR_SINGULAR] >= 1


def test_sampler_candidates_agree_with_the_reference(checker, reference):
    env = gym.make("TabletopPanda-v0").unwrapped
    sampler = VLALikeSampler()
    infeasible = 0
    for seed in (1,):
        env.reset(seed=seed)
        cands = sampler.sample(Observation.from_env(env), 8, np.random.default_rng([7, seed]))
        reports, diffs = _compare(checker, reference, [c.trajectory for c in cands], env.joint_positions())
        for c, rep, d in zip(cands, reports, diffs, strict=True):
            assert not d, f"{c.family} candidate in scene {seed}: {d}"
            infeasible += not rep.feasible
    env.close()
    assert infeasible < 8


def test_duration_cap_rules_agree_with_the_reference(panda, reference):
    """With a duration cap between the closed-form bounds the checker runs Ruckig; either way it decides as the
    reference's exact timing does, and the reference's duration lies inside the checker's bounds."""
    rng = np.random.default_rng(3)
    X = [x for _, x in generate(panda, panda.q_start, 6, rng, kinds=("joint_walk", "far_joint"))]
    loose = FeasibilityChecker(panda).check(X, panda.q_start)
    lo, hi = np.array([r.duration_bounds_s for r in loose]).T
    too_fast = 0
    for cap in (float(np.median(lo)), float(np.median(hi)), float(np.median(0.5 * (lo + hi)))):
        cfg = FeasibilityConfig(max_duration_s=cap)
        capped = FeasibilityChecker(panda, config=cfg)
        ref = ReferenceChecker(panda, config=cfg, step_rad=2e-3)
        for x, r in zip(X, capped.check(X, panda.q_start), strict=True):
            assert not compare_reports(r, ref.check(x, panda.q_start, q_path=r.q_path), margin=cfg.collision_margin_m)
            too_fast += Reason.TOO_FAST in r.reasons
    assert 0 < too_fast < 18


def test_timed_plan_check_agrees_on_segments_that_graze(panda, checker, reference):
    """``check_joint_path`` (what every returned plan passes) on joint segments whose ends are clear and whose
    middle grazes the table or the robot within 3 mm of the margin: only the swept test sees those."""
    rng = np.random.default_rng(5)
    outcome = Counter()
    for which in ("scene", "self"):
        for _ in range(15):
            Q = dip(panda, reference.distances, rng, which)
            fast, ref = checker.check_joint_path(Q), reference.check_joint_path(Q)
            assert not compare_reports(fast, ref, margin=checker.config.collision_margin_m), (which, Q.tolist())
            outcome[which, fast.feasible] += 1
    # contacts of both kinds, and clear segments (the middle 0-3 mm above the margin): both verdicts
    assert outcome["scene", False] >= 3 and outcome["self", False] >= 3, outcome
    assert outcome["scene", True] + outcome["self", True] >= 3, outcome


def test_a_contact_of_one_kind_does_not_hide_a_later_one_of_the_other(panda, checker, reference):
    """A joint path that starts in table contact (its scene reason settled at sample 0), then a segment whose
    middle grazes the robot itself: the self contact inside that segment is still found. The bisection follows
    each kind's pairs until that kind is settled, whatever the other kind's state."""
    rng = np.random.default_rng(8)
    margin = checker.config.collision_margin_m
    q_table = next(q for q in rng.uniform(panda.q_lower, panda.q_upper, (500, panda.nq))
                   if reference.distances(q)[1].min() < 0.0 and reference.distances(q)[0].min() > margin + 0.01)
    found = 0
    for _ in range(8):
        Q = dip(panda, reference.distances, rng, "self")
        alone = checker.check_joint_path(Q)
        after = checker.check_joint_path(np.vstack([q_table, Q]))
        assert Reason.SCENE_COLLISION in after.reasons and after.reason_samples[Reason.SCENE_COLLISION] == 0
        if Reason.SELF_COLLISION in alone.reasons:  # inside the dip: between its clear ends
            assert Reason.SELF_COLLISION in after.reasons
            found += 1
    assert found >= 2


def test_reference_ik_finds_the_same_first_unreachable_waypoint(panda, checker, reference):
    """The reference's own IK (one waypoint at a time) and the checker's agree where a path leaves the reach."""
    rng = np.random.default_rng(9)
    X = [x for _, x in generate(panda, panda.q_start, 6, rng, kinds=("reach",))]
    failed = 0
    for x, rep in zip(X, checker.check(X, panda.q_start), strict=True):
        own = reference.check(x, panda.q_start)
        assert (Reason.IK_FAILED in own.reasons) == (Reason.IK_FAILED in rep.reasons)
        if Reason.IK_FAILED in rep.reasons:
            assert own.reason_waypoints[Reason.IK_FAILED] == rep.reason_waypoints[Reason.IK_FAILED]
            failed += 1
    assert failed >= 3


def test_the_swept_test_evaluates_only_the_segments_grid(panda, checker, reference):
    """Inside a segment the checker evaluates configurations of its grid only, ``q_s + (i / pieces) dq`` with
    integer i and ``pieces = ceil(max motion bound / swept_resolution_m)``: the configurations whose verdicts
    the bisection claims equal to checking every one of them."""
    cm, res = checker.collision, checker.config.swept_resolution_m
    rng = np.random.default_rng(6)
    seen: list = []
    real = {name: getattr(cm.kin, name) for name in ("transforms", "transforms_compiled")}  # numpy and compiled

    def recording(name):
        def call(Q, *args, **kwargs):
            seen.append(np.array(Q, copy=True) if not kwargs.get("batch_last") else None)
            return real[name](Q, *args, **kwargs)
        return call

    for name in real:
        setattr(cm.kin, name, recording(name))
    try:
        interior = 0
        for which in ("scene", "self"):
            for _ in range(5):
                Q = dip(panda, reference.distances, rng, which)
                seen.clear()
                checker.check_joint_path(Q)
                steps = np.diff(Q, axis=0)
                pieces = np.ceil(cm.motion_bounds(steps).max(axis=0) / res)
                for q in (row for batch in seen if batch is not None for row in np.atleast_2d(batch)):
                    # the segment it lies on, and its grid index there
                    s = int(np.argmin([np.abs(q - (Q[k] + steps[k] * np.clip(
                        (q - Q[k]) @ steps[k] / (steps[k] @ steps[k]), 0, 1))).max() for k in range(len(steps))]))
                    i = (q - Q[s]) @ steps[s] / (steps[s] @ steps[s]) * pieces[s]
                    np.testing.assert_allclose(q, Q[s] + round(i) / pieces[s] * steps[s], atol=1e-12)
                    assert abs(i - round(i)) < 1e-9 and 0 < round(i) < pieces[s]
                    interior += 1
        assert interior >= 20  # the dips do need the swept test
    finally:
        for name, f in real.items():
            setattr(cm.kin, name, f)
