"""Executing planned end-effector trajectories: IK + Ruckig + MuJoCo, and the scripted expert."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs.tabletop.tasks import FAMILIES
from policies.scripted_expert import ScriptedExpert, topdown_quat
from reranker.errors import InvalidInputError, InvalidTrajectoryError
from reranker.executor import ExecStatus, Executor


@pytest.fixture(scope="module")
def executor():
    return Executor()


@pytest.fixture(scope="module")
def expert():
    return ScriptedExpert()


@pytest.mark.parametrize("family", FAMILIES)
def test_scripted_expert_succeeds_without_warnings(family, executor, expert):
    """4 consecutive seeds per family, at least 3 successes (the 100-episode rate is in BENCHMARKS.md)."""
    env = gym.make("TabletopPanda-v0", task_family=family)
    wins = 0
    for seed in range(100, 104):
        env.reset(seed=seed)
        report = executor.execute(env, expert.plan(env).data)
        assert report.status is ExecStatus.EXECUTED, report.message
        d = env.unwrapped.data
        assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
        assert not d.warning.number.any()
        assert report.limits_ok
        wins += report.success
    assert wins >= 3
    env.close()


def test_plan_respects_joint_limits_and_starts_at_the_robot(executor, expert):
    env = gym.make("TabletopPanda-v0", task_family="pick_place")
    env.reset(seed=5)
    q0 = env.unwrapped.joint_positions()
    plan, report = executor.plan(expert.plan(env).data, q0)
    np.testing.assert_allclose(plan.q[0], q0)
    r = executor.robot
    dt = executor.config.control_dt
    qd_fd = np.diff(plan.q, axis=0) / dt
    assert np.all(np.abs(qd_fd) <= r.v_max * 1.02 + 1e-6)
    assert np.all((plan.q >= r.q_lower - 1e-9) & (plan.q <= r.q_upper + 1e-9))
    assert plan.duration == pytest.approx((len(plan.q) - 1) * dt)
    assert report.ik_pos_residual.max() < 1e-3 and report.ik_rot_residual.max() < 1e-2
    # the gripper closes only while the arm is at rest
    moving = np.abs(qd_fd).max(axis=1) > 0.05  # [rad/s]; IK re-solves of a repeated pose differ by micro-radians
    closing = np.abs(np.diff(plan.gripper)) > 1e-9
    assert not np.any(moving & closing)
    env.close()


def test_free_space_tracking_error_is_millimetric(executor):
    env = gym.make("TabletopPanda-v0", task_family="pick_up")
    env.reset(seed=0)
    T_now = executor.robot.fk(env.unwrapped.joint_positions())
    p0 = T_now.translation.copy()
    p = p0 + np.linspace(0, 1, 20)[:, None] * np.array([0.15, 0.2, -0.1])
    x = np.hstack([p, np.tile(topdown_quat(0.0), (20, 1)), np.zeros((20, 1))])
    report = executor.execute(env, x)
    assert report.status is ExecStatus.EXECUTED
    assert report.max_tracking_error_ee < 0.01  # [m]
    env.close()


def test_bad_trajectories_never_reach_the_env(executor):
    env = gym.make("TabletopPanda-v0")
    env.reset(seed=0)
    u = env.unwrapped
    with pytest.raises(InvalidTrajectoryError, match="non-finite"):
        executor.execute(env, np.full((5, 8), np.nan))
    with pytest.raises(InvalidTrajectoryError, match="shape"):
        executor.execute(env, np.zeros((5, 7)))
    far = np.tile(np.r_[2.0, 0.0, 0.3, topdown_quat(0.0), 0.0], (10, 1))  # 2 m away: out of reach
    steps = u._steps
    report = executor.execute(env, far)
    assert report.status is ExecStatus.IK_FAILED and not report.success
    assert "IK did not converge" in report.message
    assert u._steps == steps  # nothing was executed
    env.close()


def test_restore_state_replays_an_execution_exactly(executor, expert):
    """Executing from a restored state gives the same physics as executing right after reset."""
    env = gym.make("TabletopPanda-v0", task_family="pick_place")
    env.reset(seed=7)
    u = env.unwrapped
    saved = u.save_state()
    x = expert.plan(env).data
    first = executor.execute(env, x)
    qpos_first = u.data.qpos.copy()
    env.reset(seed=99)  # a different episode in between
    u.restore_state(saved)
    second = executor.execute(env, x)
    assert first.success == second.success
    np.testing.assert_allclose(u.data.qpos, qpos_first, atol=1e-9)
    env.close()


def test_protective_stop_when_the_arm_is_blocked(expert):
    """A grasp commanded 6 cm under the object presses it into the table: stopped, "blocked", not a success."""
    from reranker.executor import ExecutorConfig

    env = gym.make("TabletopPanda-PickUp-v0")
    env.reset(seed=7)
    saved = env.unwrapped.save_state()
    plan = expert.plan(env).data
    deep = plan.copy()
    low = plan[:, 2] < plan[:, 2].min() + 0.02  # the grasp waypoints
    deep[low, 2] -= 0.06
    rep = Executor().execute(env, deep)
    assert not rep.success and rep.failure_reason == "blocked" and "protective stop" in rep.message
    assert 0.03 < rep.max_tracking_error_ee < 0.05  # stopped right after crossing the limit
    env.unwrapped.restore_state(saved)
    free = Executor(config=ExecutorConfig(max_tracking_error_m=None)).execute(env, deep)
    assert free.failure_reason != "blocked" and free.max_tracking_error_ee > 0.03
    env.unwrapped.restore_state(saved)
    ok = Executor().execute(env, plan)
    assert ok.success and ok.max_tracking_error_ee < 0.01
    env.close()


def test_execution_holds_the_last_sample_for_the_settle_time(executor):
    """The plan's samples, then ``settle_time`` of its last one: the simulated time is their sum."""
    env = gym.make("TabletopPanda-v0", task_family="pick_up")
    env.reset(seed=0)
    u = env.unwrapped
    p0 = executor.robot.fk(u.joint_positions()).translation.copy()
    p = p0 + np.linspace(0, 1, 8)[:, None] * np.array([0.1, 0.0, 0.0])
    x = np.hstack([p, np.tile(topdown_quat(0.0), (8, 1)), np.zeros((8, 1))])
    t0 = u.data.time
    report = executor.execute(env, x)
    assert report.status is ExecStatus.EXECUTED
    steps = len(report.plan.q) - 1
    n_settle = round(executor.config.settle_time / executor.config.control_dt)
    assert n_settle >= 5
    assert u.data.time - t0 == pytest.approx((steps + n_settle) * executor.config.control_dt, abs=1e-6)
    env.close()


def test_a_path_with_a_constant_gripper_is_timed_as_one_blended_motion(executor):
    """No gripper event: one Ruckig chain through every waypoint, so the arm comes to rest only at the ends
    (an extra cut, e.g. before the last waypoint, would stop it there: qd = 0 at an interior sample)."""
    env = gym.make("TabletopPanda-v0", task_family="pick_up")
    env.reset(seed=0)
    q0 = env.unwrapped.joint_positions()
    p0 = executor.robot.fk(q0).translation.copy()
    p = p0 + np.linspace(0, 1, 12)[1:, None] * np.array([0.12, 0.15, -0.1])
    x = np.hstack([p, np.tile(topdown_quat(0.0), (11, 1)), np.zeros((11, 1))])
    plan, report = executor.plan(x, q0)
    assert plan is not None, report.message
    at_rest = np.flatnonzero(np.abs(plan.qd).max(axis=1) < 1e-9)
    assert at_rest.tolist() == [0, len(plan.q) - 1]
    env.close()


def test_a_protective_stop_reports_the_errors_up_to_the_stop_sample(expert):
    """The reported worst tracking error is over the samples run up to and including the one where the arm
    stopped (the first over the limit), not over the samples simulated past it and discarded."""
    env = gym.make("TabletopPanda-PickUp-v0")
    env.reset(seed=7)
    plan = expert.plan(env).data
    deep = plan.copy()
    deep[plan[:, 2] < plan[:, 2].min() + 0.02, 2] -= 0.06  # pressed into the table, as above
    u, seen = env.unwrapped, []
    real = u.apply_actions

    def recording(actions, *, stop=None):
        def spy(q):
            k = stop(q)
            seen.append((q.copy(), k))
            return k
        return real(actions, stop=None if stop is None else spy)

    u.apply_actions = recording
    executor = Executor()
    rep = executor.execute(env, deep)
    assert rep.failure_reason == "blocked"
    q_meas, k = seen[0]
    n = min(len(q_meas), len(rep.plan.q) - 1)  # the plan's samples (then the settle phase, not checked)
    assert k is not None and k + 1 < n  # samples past the stop were simulated
    kin = executor.robot.kinematics
    tcp = kin.ee_transform(kin.transforms(np.vstack([q_meas[:n], rep.plan.q[1: 1 + n]])))[:, 3]
    err = np.linalg.norm(tcp[:, :n] - tcp[:, n:], axis=0)
    assert err[k] > executor.config.max_tracking_error_m >= err[:k].max()
    assert rep.max_tracking_error_ee == pytest.approx(err[k], abs=1e-9)
    assert f"protective stop at sample {k + 1}/" in rep.message
    env.close()


def test_stage_timings_are_durations_within_the_call(executor, expert):
    """``ExecutionReport.timings`` [s]: each stage's duration, >= 0 and together no more than the call took."""
    import time

    env = gym.make("TabletopPanda-PickUp-v0")
    env.reset(seed=3)
    x = expert.plan(env).data
    t0 = time.perf_counter()
    rep = executor.execute(env, x)
    wall = time.perf_counter() - t0
    env.close()
    assert set(rep.timings) >= {"ik", "timing", "execution"}
    assert all(0.0 <= v <= wall for v in rep.timings.values()), rep.timings
    assert sum(rep.timings.values()) <= wall


def test_recording_frames_does_not_change_a_protective_stop(expert):
    """``record_every`` runs the plan in chunks with a render after each: the same stop sample, message, errors
    and final state as one call without frames, also when the stop falls on a chunk's last sample (the arm
    once ran one sample past the stop there)."""
    env = gym.make("TabletopPanda-PickUp-v0")
    env.reset(seed=7)
    saved = env.unwrapped.save_state()
    plan = expert.plan(env).data
    deep = plan.copy()
    deep[plan[:, 2] < plan[:, 2].min() + 0.02, 2] -= 0.06  # pressed into the table, as above
    plain = Executor().execute(env, deep)
    q_plain = env.unwrapped.joint_positions()
    stop_sample = int(plain.message.split("sample ")[1].split("/")[0])  # 1-based: control step k + 1
    for every in (7, stop_sample):  # stop_sample: the stop is the last step of the first chunk
        env.unwrapped.restore_state(saved)
        framed = Executor().execute(env, deep, record_every=every)
        assert plain.failure_reason == framed.failure_reason == "blocked" and len(framed.frames) >= 1
        assert framed.message == plain.message, every
        assert framed.max_tracking_error_ee == pytest.approx(plain.max_tracking_error_ee, abs=1e-12)
        np.testing.assert_allclose(env.unwrapped.joint_positions(), q_plain, atol=1e-9)
    # and a plan run to its end (the last chunks reach into the settle phase): the same outcome and state
    env.unwrapped.restore_state(saved)
    whole = Executor().execute(env, plan)
    q_whole = env.unwrapped.joint_positions()
    env.unwrapped.restore_state(saved)
    framed = Executor().execute(env, plan, record_every=7)
    assert whole.success and framed.success and framed.message == whole.message == ""
    assert framed.max_tracking_error_ee == pytest.approx(whole.max_tracking_error_ee, abs=1e-12)
    np.testing.assert_allclose(env.unwrapped.joint_positions(), q_whole, atol=1e-9)
    env.close()


def test_a_gripper_event_at_the_last_waypoint_is_held_for_its_stroke(executor):
    """A grasp on the final waypoint: the gripper closes while the arm moves there and then holds still for
    ``ceil(stroke * gripper_time / dt)`` samples, ending closed."""
    env = gym.make("TabletopPanda-v0", task_family="pick_up")
    env.reset(seed=0)
    q0 = env.unwrapped.joint_positions()
    p0 = executor.robot.fk(q0).translation.copy()
    p = p0 + np.linspace(0, 1, 6)[1:, None] * np.array([0.08, 0.0, -0.05])
    g = np.r_[np.zeros(4), 1.0]
    x = np.hstack([p, np.tile(topdown_quat(0.0), (5, 1)), g[:, None]])
    plan, report = executor.plan(x, q0)
    env.close()
    assert plan is not None, report.message
    n_hold = int(np.ceil(executor.config.gripper_time / executor.config.control_dt))
    assert plan.gripper[0] == 0.0 and plan.gripper[-1] == 1.0 and (np.diff(plan.gripper) >= 0).all()
    assert np.abs(plan.qd[-n_hold:]).max() == 0.0 and np.ptp(plan.q[-n_hold - 1:], axis=0).max() == 0.0
    assert np.abs(plan.qd[-n_hold - 2]).max() > 0.0  # moving until the hold


def test_a_joint_path_is_timed_from_rest_to_rest_exactly_on_its_segments(executor):
    """``plan_joint_path``: starts and ends at the path's ends, rests at every vertex (it passes through each one
    with zero velocity), never leaves the straight segments between them, keeps the limits and holds the gripper."""
    robot = executor.robot
    home = robot.q_start
    vertices = np.stack([home, home + np.r_[0.3, 0, 0, 0, 0, 0, 0], home + np.r_[0.3, 0.2, 0, -0.2, 0, 0, 0.4]])
    plan, why = executor.plan_joint_path(np.vstack([vertices[:2], vertices[1:]]), gripper=0.25)  # a repeated vertex
    assert plan is not None and why == "" and plan.limits_ok
    assert np.allclose(plan.q[0], vertices[0]) and np.allclose(plan.q[-1], vertices[-1], atol=1e-8)
    assert np.all(plan.gripper == 0.25) and np.allclose(plan.t, np.arange(len(plan.q)) * executor.config.control_dt)
    # the samples lie on the polyline: on segment 0 or segment 1, within Ruckig's numerics
    a, b = vertices[:-1], vertices[1:]
    s = np.clip(np.einsum("kpj,pj->kp", plan.q[:, None] - a, b - a) / ((b - a) ** 2).sum(1), 0, 1)
    off = np.linalg.norm(plan.q[:, None] - (a + s[..., None] * (b - a)), axis=-1).min(axis=1)
    assert off.max() < 1e-7
    k = np.argmin(np.linalg.norm(plan.q - vertices[1], axis=1))  # the middle vertex is crossed at rest
    assert np.linalg.norm(plan.q[k] - vertices[1]) < 1e-3 and np.abs(plan.qd[k]).max() < 0.05
    still, _ = executor.plan_joint_path(np.stack([home, home]), gripper=0.0)
    assert len(still.q) == 1 and still.duration == 0.0
    # ten short steps along one line (a lift's waypoints), which a blended timing crosses at speed in 0.73 s: stopped
    # at every vertex, 1.29 s
    line = home + np.outer(np.arange(11) * 0.03, np.eye(7)[0])
    plan, _ = executor.plan_joint_path(line, gripper=0.0)
    k = np.argmin(np.linalg.norm(plan.q - line[5], axis=1))
    assert np.linalg.norm(plan.q[k] - line[5]) < 1e-3 and np.abs(plan.qd[k]).max() < 0.05
    assert plan.duration > 1.2


@pytest.mark.parametrize("path, gripper, match", [
    (np.zeros((1, 7)), 0.0, "K >= 2"),
    (np.zeros((3, 6)), 0.0, "K >= 2, 7"),
    (np.full((2, 7), np.nan), 0.0, "finite"),
    (np.zeros((2, 7)), 1.5, "gripper"),
])
def test_a_bad_joint_path_is_refused_with_what_was_wrong(executor, path, gripper, match):
    with pytest.raises(InvalidInputError, match=match):
        executor.plan_joint_path(path, gripper=gripper)


def test_a_joint_path_timed_past_the_configured_limits_is_refused():
    """``plan_joint_path`` checks the samples against the limits of the robot and the config's scales, not
    against the limits it timed with: an executor whose limits were raised after it was built is refused."""
    from reranker.timing import JointLimits

    executor = Executor()
    lim = executor.limits
    executor.limits = JointLimits(2 * lim.v_max, 4 * lim.a_max, 4 * lim.j_max)
    home = executor.robot.q_start
    plan, why = executor.plan_joint_path(np.stack([home, home + np.r_[0, 0, 0, 0, 0, 0.8, 0]]), gripper=0.0)
    assert plan is None and "limit of joint 5" in why
