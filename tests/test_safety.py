"""Safety invariants: what ``select`` returns is what was checked, and what the robot is commanded keeps every limit.

Properties over random, adversarial and sampler candidates, judged by the independent reference
(``ReferenceChecker``) and by limits recomputed here from the robot config:

- with a scorer that ranks the candidates the filter must reject first, ``select`` never returns one of them;
- every plan ``select``'s timing stage returns (``decision.checked_plan``) starts where the robot is, ends at
  the checked path's last configuration, strays at most ``ExecutorConfig.max_deviation_rad`` from the checked
  joint path, keeps the position, velocity, acceleration and jerk limits it was timed for, and every one of its
  samples is at least the collision margin from the table and from the robot itself (coal, pair by pair);
- executed in MuJoCo, the measured joint velocities stay within the robot's limits;
- ``q_start`` is validated (finite, real, the right length, within the URDF limits up to ``Q_LIMIT_TOL_RAD``).

The same properties over 5,000+ candidates: ``benchmarks/bench_plan_safety.py`` (figures in BENCHMARKS.md).
"""

import dataclasses
import time

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from envs.tabletop.scene import ARM_JOINTS
from policies.adversarial import AdversarialScorer, corners, generate
from policies.candidates import Observation
from policies.scripted_expert import ScriptedExpert
from policies.vla_sampler import VLALikeSampler
from reranker.decision import AbstainReason, Reranker, SelectConfig, checked_plan
from reranker.errors import InvalidInputError
from reranker.executor import ExecStatus, Executor, ExecutorConfig, PlanLimit, check_plan_limits
from reranker.feasibility import FeasibilityChecker, ReferenceChecker
from reranker.feasibility.reference import compare_reports, plan_violations
from reranker.robots import Q_LIMIT_TOL_RAD
from reranker.timing import JointLimits, rest_to_rest_duration


@pytest.fixture(scope="module")
def reference(panda):
    return ReferenceChecker(panda)


def _scaled(robot, cfg: ExecutorConfig) -> JointLimits:
    return JointLimits(robot.v_max * cfg.velocity_scale, robot.a_max * cfg.acceleration_scale,
                       robot.j_max * cfg.jerk_scale)


def assert_safe_plan(plan, q0, q_path, robot, reference, cfg: ExecutorConfig, *, retimed: bool):
    """Every property of a returned plan (``plan_violations``: first principles, none of the code under test;
    its arrays one row per sample, dt apart, then the path, the limits and the margin)."""
    bad = plan_violations(plan, q0, q_path, reference, _scaled(robot, cfg), cfg.control_dt,
                          1e-6 if retimed else cfg.max_deviation_rad)
    assert not bad, bad


def _batches(panda, scenes=(0, 1, 2), generated=3):
    """(q0, image, text, trajectories): sampler candidates in env scenes, then adversarial generated ones."""
    env = gym.make("TabletopPanda-v0").unwrapped
    sampler = VLALikeSampler()
    for seed in scenes:
        obs, info = env.reset(seed=seed)
        cands = sampler.sample(Observation.from_env(env, obs["pixels"]), 16, np.random.default_rng([11, seed]))
        yield env.joint_positions(), obs["pixels"], info["task"], [c.trajectory for c in cands]
    env.close()
    rng = np.random.default_rng(12)
    image = np.zeros((32, 32, 3), np.uint8)
    for b in range(generated):
        q0 = panda.q_start if b % 2 == 0 else np.clip(panda.q_start + rng.normal(0.0, 0.2, panda.nq),
                                                      panda.q_lower + 0.05, panda.q_upper - 0.05)
        yield q0, image, "pick up the can", [x for _, x in generate(panda, q0, 14, rng)]


@pytest.mark.slow
@pytest.mark.parametrize("check", ["all", "ranked"])
def test_select_never_returns_what_the_filter_rejects_even_when_the_scorer_prefers_it(panda, reference, check):
    cfg = SelectConfig(threshold=0.0, abstain=False, consensus_weight=0.0, concurrent=False, check=check)
    rejected_on_top = winners = 0
    for q0, image, text, X in _batches(panda):
        scorer = AdversarialScorer(panda, q0)
        rr = Reranker(scorer, robot=panda, config=cfg)
        res = rr.select(image, text, X, q_start=q0)
        p = np.array([s.p_aligned for s in res.scores])
        order = np.argsort(-p, kind="stable")
        rejected_on_top += not res.scores[order[0]].feasible  # the adversary's favourite is one to reject
        if not any(s.feasible for s in res.scores):
            assert res.abstained and res.abstain_reason is AbstainReason.NO_FEASIBLE and res.n_unchecked == 0
            continue
        assert not res.abstained and res.scores[res.index].feasible, res.abstain_reason
        assert res.scores[res.index].checked and res.feasibility[res.index] is not None
        assert all(res.scores[i].checked for i in order[: int(np.flatnonzero(order == res.index)[0])])
        # the winner is the adversary's favourite among the feasible candidates, unless timing dropped it
        ahead = order[: int(np.flatnonzero(order == res.index)[0])]
        assert all(not res.scores[i].feasible or i in res.dropped for i in ahead)
        # ... and the reference agrees it is feasible (up to the checker's resolution)
        rep = res.feasibility[res.index]
        ref = reference.check(X[res.index], q0, q_path=rep.q_path)
        assert rep.feasible and not compare_reports(rep, ref, margin=reference.config.collision_margin_m)
        assert_safe_plan(res.plan, q0, rep.q_path, panda, reference, rr.executor.config, retimed=res.retimed)
        winners += 1
    assert rejected_on_top >= 4 and winners >= 5


@pytest.mark.slow
def test_every_plan_of_the_timing_stage_is_safe(panda, reference):
    """Not only winners: the timing stage of every candidate the checker accepts."""
    checker, executor = FeasibilityChecker(panda), Executor(panda)
    plans = retimed = 0
    for q0, _, _, X in _batches(panda, scenes=(3, 4), generated=2):
        for x, rep in zip(X, checker.check(X, q0), strict=True):
            if not rep.feasible:
                continue
            plan, was_retimed, why = checked_plan(executor, checker, x, q0, rep)
            assert plan is not None, why  # a plan of the checked path exists (rest to rest, on the path)
            assert_safe_plan(plan, q0, rep.q_path, panda, reference, executor.config, retimed=was_retimed)
            plans += 1
            retimed += was_retimed
    assert plans >= 30


@pytest.mark.parametrize("check", ["all", "ranked"])
def test_a_blended_corner_below_the_margin_is_retimed_on_the_checked_path(panda, reference, check):
    """A joint-space walk just above the table whose blended plan cuts below the 5 mm margin (coal says so at its
    samples): select retimes it from rest at every waypoint, on the checked segments, and that plan clears the
    margin at every sample."""
    checker, executor = FeasibilityChecker(panda), Executor(panda)
    rng = np.random.default_rng(0)
    margin = checker.config.collision_margin_m
    for _ in range(60):
        q0, x = corners(panda, reference.distances, rng)
        rep = checker.check([x], q0)[0]
        if not rep.feasible:
            continue
        blended, _ = executor.plan(x, q0, q_path=rep.q_path)
        low = min(min(d.min() for d in reference.distances(q)) for q in blended.q)
        if low < margin:
            break
    else:
        pytest.fail("no walk over the table whose blended plan cuts below the margin in 60 draws")
    assert not checker.check_joint_path(blended.q).feasible
    res = Reranker(AdversarialScorer(panda, q0), robot=panda,
                   config=SelectConfig(threshold=0.0, concurrent=False, check=check)).select(
        np.zeros((32, 32, 3), np.uint8), "wipe the table", [x], q_start=q0)
    assert res.index == 0 and res.retimed and res.plan.duration > blended.duration
    assert_safe_plan(res.plan, q0, rep.q_path, panda, reference, executor.config, retimed=True)


@pytest.mark.parametrize("check", ["all", "ranked"])
def test_a_winner_whose_timing_fails_is_dropped_and_the_next_one_wins(panda, check):
    """The timing stage drops a winner whose plan is refused (here: longer than ExecutorConfig.max_duration)
    and returns the next feasible candidate, with the reason recorded."""
    env = gym.make("TabletopPanda-PickUp-v0").unwrapped
    obs, info = env.reset(seed=1)
    long_plan = ScriptedExpert().plan(env).data
    short = long_plan[:6].copy()  # the first six waypoints only: a short motion
    q0 = env.joint_positions()
    env.close()
    rr = Reranker(AdversarialScorer(panda, q0), robot=panda,
                  config=SelectConfig(threshold=0.0, concurrent=False, consensus_weight=0.0, check=check))
    durations = [rr.executor.plan(x, q0)[0].duration for x in (long_plan, short)]
    rr.executor = Executor(panda, ExecutorConfig(max_duration=0.5 * (durations[0] + durations[1])))
    res = rr.select(obs["pixels"], info["task"], [long_plan, short], q_start=q0)
    assert res.index == 1 and "max_duration" in res.dropped[0] and set(res.dropped) == {0}
    rr.executor = Executor(panda, ExecutorConfig(max_duration=0.5 * min(durations)))
    res = rr.select(obs["pixels"], info["task"], [long_plan, short], q_start=q0)
    assert res.abstained and res.abstain_reason is AbstainReason.TIMING_FAILED and set(res.dropped) == {0, 1}


def test_plans_use_the_limits_they_are_timed_for_and_no_more(panda):
    """A long single-joint move: as fast as the scaled limits allow (never faster than the time-optimal
    rest-to-rest duration at those limits, and reaching the scaled acceleration), and ``check_plan_limits``
    names the limit a corrupted copy breaks."""
    ex = Executor(panda)
    cfg, lim = ex.config, _scaled(panda, ex.config)
    q1 = panda.q_start.copy()
    q1[0] += 1.5
    q_path = np.stack([0.5 * (panda.q_start + q1), q1])
    x = np.column_stack([[panda.fk_xyzquat(q) for q in q_path], np.zeros(2)])
    plan, report = ex.plan(x, panda.q_start, q_path=q_path)
    fastest = rest_to_rest_duration(np.abs(q1 - panda.q_start), lim.v_max, lim.a_max, lim.j_max).max()
    assert plan.duration >= fastest - cfg.control_dt and plan.duration <= 2 * fastest + 0.1
    assert np.abs(plan.qdd[:, 0]).max() >= 0.95 * lim.a_max[0]
    assert np.abs(plan.qd[:, 0]).max() >= 0.95 * lim.v_max[0]
    assert check_plan_limits(plan, panda, lim, cfg.control_dt).ok and plan.limits_ok
    for field, value, status in (("q", panda.q_upper[3] + 0.01, PlanLimit.POSITION),
                                 ("qd", 1.01 * lim.v_max[3], PlanLimit.VELOCITY),
                                 ("qdd", 1.01 * lim.a_max[3], PlanLimit.ACCELERATION)):
        bad = dataclasses.replace(plan, **{field: getattr(plan, field).copy()})
        getattr(bad, field)[9, 3] = value
        verdict = check_plan_limits(bad, panda, lim, cfg.control_dt)
        assert (verdict.status, verdict.sample, verdict.joint) == (status, 9, 3), verdict
    # at 50 Hz a sampled jerk above the Panda's limits needs an acceleration above its limits; a robot with 1%
    # of its jerk limits shows the jerk check at work on the same plan
    slow_jerk = JointLimits(lim.v_max, lim.a_max, 0.01 * lim.j_max)
    verdict = check_plan_limits(plan, panda, slow_jerk, cfg.control_dt)
    assert verdict.status == PlanLimit.JERK and verdict.joint == 0 and verdict.value > verdict.limit
    # a joint path past a position limit is timed, then refused by Executor.plan (never returned)
    past = q_path.copy()
    past[1, 3] = panda.q_upper[3] + 0.05
    refused, report = ex.plan(x, panda.q_start, q_path=past)
    assert refused is None and report.status is ExecStatus.TIMING_FAILED
    assert "position limit of joint 3" in report.message


def _measured_velocities(env, plan) -> np.ndarray:
    """(K - 1, nq) joint velocities [rad/s] MuJoCo reaches after each control step of ``plan``."""
    dof = np.array([env.model.joint(n).dofadr[0] for n in ARM_JOINTS])
    out = []
    for q, g in zip(plan.q[1:], plan.gripper[1:], strict=True):
        env.apply_action(np.append(q, g))
        out.append(env.data.qvel[dof].copy())
    return np.array(out)


def test_joint_velocities_measured_in_mujoco_stay_within_the_limits(panda):
    """The fastest plans the executor makes (long single-joint moves at the velocity limit, wrist included) and
    an expert pick-and-place: the PD servos overshoot a commanded velocity by up to ~13%, which
    ``ExecutorConfig.velocity_scale`` leaves room for."""
    ex = Executor(panda)
    env = gym.make("TabletopPanda-PickPlace-v0").unwrapped
    worst = 0.0
    for joint, dq in ((0, 2.0), (4, -2.0), (6, 2.5)):
        env.reset(seed=0)
        q0 = env.joint_positions()
        q1 = q0.copy()
        q1[joint] = np.clip(q1[joint] + dq, panda.q_lower[joint] + 0.05, panda.q_upper[joint] - 0.05)
        q_path = np.stack([0.5 * (q0 + q1), q1])
        plan, _ = ex.plan(np.column_stack([[panda.fk_xyzquat(q) for q in q_path], np.zeros(2)]), q0, q_path=q_path)
        assert np.abs(plan.qd[:, joint]).max() >= 0.99 * ex.config.velocity_scale * panda.v_max[joint]
        worst = max(worst, (np.abs(_measured_velocities(env, plan)) / panda.v_max).max())
    env.reset(seed=4)
    plan, _ = ex.plan(ScriptedExpert().plan(env).data, env.joint_positions())
    worst = max(worst, (np.abs(_measured_velocities(env, plan)) / panda.v_max).max())
    env.close()
    assert 0.8 < worst <= 1.0, worst


@pytest.mark.parametrize("bad, match", [
    (np.zeros(6), r"shape \(7,\)"),
    (np.full(7, np.nan), "non-finite"),
    (np.r_[np.inf, np.zeros(6)], "non-finite"),
    (np.zeros(7, dtype=complex), r"\(7,\) joint positions \[rad\] of real numbers; got an array of complex"),
    ("home", r"\(7,\) joint positions \[rad\]; got str 'home'"),
    ({"panda_joint1": 0.0}, r"\(7,\) joint positions \[rad\]; got dict"),
    ([0.0, [1.0, 2.0]], "not a regular array"),
    (np.r_[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 1e4], r"q_start\[6\] \(panda_joint7\) = 10000 rad is outside"),
    (np.degrees([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]), r"q_start\[1\] .* in radians"),
])
def test_q_start_is_validated_with_a_clear_error(panda, bad, match):
    checker, executor = FeasibilityChecker(panda), Executor(panda)
    x = np.tile(np.r_[panda.fk_xyzquat(panda.q_start), 0.0], (4, 1))
    t = time.perf_counter()
    for call in (lambda: checker.check([x], bad), lambda: executor.plan(x, bad),
                 lambda: panda.validate_q_start(bad)):
        with pytest.raises(InvalidInputError, match=match):
            call()
    assert time.perf_counter() - t < 5.0  # refused up front, not after sampling a 1e4 rad motion


def test_q_start_just_past_a_limit_is_accepted_within_the_stated_tolerance(panda):
    checker = FeasibilityChecker(panda)
    q = panda.q_start.copy()
    q[6] = panda.q_upper[6] + 0.5 * Q_LIMIT_TOL_RAD  # sensor noise at the limit
    assert np.array_equal(panda.validate_q_start(q), q)
    x = np.tile(np.r_[panda.fk_xyzquat(panda.q_start), 0.0], (4, 1))
    assert checker.check([x], q)[0].q_path.shape == (4, 7)
    q[6] = panda.q_upper[6] + 5e-3  # 5 mrad past: refused
    with pytest.raises(InvalidInputError, match=r"q_start\[6\] \(panda_joint7\).*tolerance 0.001 rad"):
        checker.check([x], q)


def test_execute_runs_a_given_plan_only_from_where_it_starts_and_within_its_limits(panda):
    env = gym.make("TabletopPanda-PickUp-v0").unwrapped
    env.reset(seed=2)
    x = ScriptedExpert().plan(env).data
    ex = Executor(panda)
    plan, _ = ex.plan(x, env.joint_positions())
    saved = env.save_state()
    report = ex.execute(env, x, plan=plan)
    assert report.status is ExecStatus.EXECUTED and report.plan is plan and report.success
    with pytest.raises(InvalidInputError, match="plan starts .* from the robot's joint positions"):
        ex.execute(env, x, plan=plan)  # the arm is now where the plan ended
    env.restore_state(saved)
    fast = dataclasses.replace(plan, qd=plan.qd * 3.0)  # peaks near 0.4 of the limit: now past it
    with pytest.raises(InvalidInputError, match="refusing to execute the given plan: .*velocity limit"):
        ex.execute(env, x, plan=fast)
    env.close()


@pytest.mark.parametrize("cls", [
    "reranker.feasibility.scene:TableConfig", "reranker.feasibility.scene:Obstacle",
    "reranker.feasibility.scene:StaticScene", "reranker.feasibility.config:FeasibilityConfig",
    "reranker.feasibility.report:Margins", "reranker.feasibility.report:FeasibilityReport",
    "reranker.feasibility.report:PathReport", "reranker.timing:JointLimits", "reranker.timing:TimedPath",
    "reranker.executor:ExecutorConfig", "reranker.executor:LimitCheck", "reranker.ik:IKConfig",
    "reranker.ik:PathIKResult", "reranker.ik:BatchSolution", "reranker.decision:SelectConfig",
    "reranker.decision:CandidateScore",
])
def test_verdicts_configs_and_limits_are_frozen(cls):
    """What the checker, the timing, the executor and ``select`` hand each other (configs, limits, verdicts,
    margins, scores) cannot be edited after the fact: a verdict is the one that was computed."""
    import dataclasses
    import importlib

    module, name = cls.split(":")
    c = getattr(importlib.import_module(module), name)
    assert dataclasses.is_dataclass(c) and c.__dataclass_params__.frozen, f"{cls} is not frozen"


def _low_configuration(panda, checker, dz=-0.40):
    """A configuration with the hand ``dz`` below the start pose's (0.49 m above the table: 9 cm above it by
    default), checked like a candidate from the start pose."""
    x = panda.fk_xyzquat(panda.q_start)
    path = np.zeros((12, 8))
    path[:, :7] = x
    path[:, 2] = x[2] + np.linspace(0.0, dz, 12)
    rep = checker.check([path], panda.q_start)[0]
    assert rep.feasible, rep.reasons
    return rep.q_path[-1]


def test_the_retreat_lifts_the_open_hand_then_returns_to_the_start_pose_within_every_check(panda, reference,
                                                                                            checker):
    """``Reranker.plan_retreat``: from a hand 9 cm above the table, the plan starts where the arm is, ends at the
    start pose, keeps every limit and clears the table and the robot by the margin at every sample (the
    independent reference, coal pair by pair); the hand first rises the lift straight up, the gripper open."""
    rr = Reranker(AdversarialScorer(panda, panda.q_start), robot=panda)
    q_low = _low_configuration(panda, checker)
    plan, why = rr.plan_retreat(q_low, lift_m=0.10)
    assert plan is not None, why
    cfg = rr.executor.config
    bad = plan_violations(plan, q_low, panda.q_start[None], reference, _scaled(panda, cfg), cfg.control_dt, np.inf)
    assert not bad, bad
    assert np.all(plan.gripper == 0.0)
    tcp = np.stack([panda.fk_xyzquat(q)[:3] for q in plan.q])  # (K, 3) [m]
    top = int(np.argmax(tcp[:, 2] >= tcp[0, 2] + 0.10 - 1e-4))  # the first sample at the top of the lift
    assert top > 0 and np.abs(tcp[: top + 1, :2] - tcp[0, :2]).max() < 2e-3  # straight up
    assert np.all(np.diff(tcp[: top + 1, 2]) >= -1e-6)
    assert plan.duration > 0 and len(plan.q) == round(plan.duration / cfg.control_dt) + 1


def test_the_retreat_never_returns_a_motion_that_failed_its_check(panda, checker, monkeypatch):
    """With the timed samples' check failing (collision-free configurations, a verdict forced here), no plan:
    None and why, for the lift and for the straight way back; from the start pose, one sample at rest."""
    from reranker.feasibility.report import PathReport, Reason

    rr = Reranker(AdversarialScorer(panda, panda.q_start), robot=panda)
    q_low = _low_configuration(panda, checker)
    monkeypatch.setattr(rr.checker, "check_joint_path",
                        lambda q: PathReport(False, (Reason.SCENE_COLLISION,), {Reason.SCENE_COLLISION: 3}, 0.001))
    plan, why = rr.plan_retreat(q_low)
    assert plan is None and "lift: scene_collision at sample 3" in why and "straight: scene_collision" in why
    monkeypatch.undo()
    still, why = rr.plan_retreat(panda.q_start)
    assert len(still.q) == 1 and why == ""


def test_a_retreat_from_inside_the_table_is_refused(panda, checker):
    """A hand already 2 cm into the table: neither the lift (its first waypoint collides) nor the straight way
    back (its first sample does) passes, so there is no plan."""
    rr = Reranker(AdversarialScorer(panda, panda.q_start), robot=panda)
    x = panda.fk_xyzquat(panda.q_start)
    from reranker.ik import solve_path_ik

    target = np.zeros((2, 8))
    target[:, :7] = x
    target[1, 2] = x[2] - 0.51  # 2 cm below the table top
    ik = solve_path_ik(panda, target, panda.q_start)
    assert ik.converged
    plan, why = rr.plan_retreat(ik.q[-1])
    assert plan is None and "lift:" in why and "straight:" in why


@pytest.mark.parametrize("lift", [-0.01, float("nan"), float("inf"), True, "0.1"])
def test_the_retreat_refuses_a_bad_lift(panda, lift):
    rr = Reranker(AdversarialScorer(panda, panda.q_start), robot=panda)
    with pytest.raises(InvalidInputError, match="lift_m"):
        rr.plan_retreat(panda.q_start + 0.1, lift_m=lift)
