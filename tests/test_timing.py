"""Ruckig time parameterisation: limits hold on random inputs, bounds are bounds, closed form = Ruckig."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import InputParameter, Ruckig, Trajectory

from reranker.errors import InvalidInputError
from reranker.robots import load_robot
from reranker.timing import (
    JointLimits,
    TimingResult,
    duration_bounds,
    rest_to_rest_duration,
    time_parameterize,
)

DT = 0.02  # [s] the env's 50 Hz control period


@pytest.mark.parametrize("d", [1e-5, 1e-3, 0.02, 0.3, 3.0])
def test_rest_to_rest_closed_form_equals_ruckig(d):
    otg, inp, traj = Ruckig(1), InputParameter(1), Trajectory(1)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [2.175], [7.5], [3750.0]
    inp.current_position, inp.target_position = [0.0], [d]
    otg.calculate(inp, traj)
    assert rest_to_rest_duration(np.array([d]), [2.175], [7.5], [3750.0])[0] == pytest.approx(traj.duration, rel=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), T=st.integers(2, 6), scale=st.floats(1e-3, 1.0))
def test_random_paths_respect_every_limit(seed, T, scale):
    robot = load_robot("panda")
    rng = np.random.default_rng(seed)
    q = robot.q_start + np.cumsum(rng.uniform(-scale, scale, (T, robot.nq)), axis=0)
    timed = time_parameterize(q, robot, dt=DT)
    lim = JointLimits.of(robot)
    lo, hi = duration_bounds(q, lim)
    assert timed.result == TimingResult.OK and timed.limits_ok
    assert timed.duration > 0 and lo - 1e-9 <= timed.duration <= hi + 1e-9
    for arr in (timed.q, timed.qd, timed.qdd):
        assert np.all(np.isfinite(arr))
    assert np.all(np.abs(timed.qd) <= lim.v_max * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(timed.qdd) <= lim.a_max * (1 + 1e-6) + 1e-9)
    jerk = np.abs(np.diff(timed.qdd, axis=0)) / np.diff(timed.t)[:, None]
    assert np.all(jerk <= lim.j_max * (1 + 1e-6) + 1e-6)
    np.testing.assert_allclose(timed.q[0], q[0], atol=1e-9)
    np.testing.assert_allclose(timed.q[-1], q[-1], atol=1e-9)
    np.testing.assert_allclose(timed.qd[[0, -1]], 0.0, atol=1e-9)
    assert np.all(np.diff(timed.t) <= DT + 1e-12) and timed.t[-1] == pytest.approx(timed.duration)
    assert timed.max_path_deviation <= 0.02 + 1e-9


def test_smooth_path_blends_and_stays_close():
    robot = load_robot("panda")
    s = np.linspace(0, 1, 30)[:, None]
    q = robot.q_start + s * np.array([0.5, -0.3, 0.2, 0.4, -0.2, 0.3, 0.5])  # (30, 7) a straight line
    timed = time_parameterize(q, robot, dt=DT)
    lo, hi = duration_bounds(q, JointLimits.of(robot))
    assert timed.kappa > 0 and lo < timed.duration < 0.75 * hi  # does not stop at every waypoint
    assert timed.max_path_deviation < 5e-3  # collinear waypoints: stays near the line [rad]


def test_max_duration_and_bad_input():
    robot = load_robot("panda")
    q = np.stack([robot.q_start, robot.q_start + 1.0])
    assert time_parameterize(q, robot, dt=DT, max_duration=0.1).result == TimingResult.EXCEEDS_MAX_DURATION
    with pytest.raises(InvalidInputError, match="shape"):
        time_parameterize(q[:, :6], robot, dt=DT)
    with pytest.raises(InvalidInputError, match="dt must be positive"):
        time_parameterize(q, robot, dt=0.0)


def test_a_blend_that_ruckig_refuses_falls_back_to_the_next_and_then_to_rest_to_rest(monkeypatch):
    """``time_parameterize`` tries the blending factors of KAPPA_TRIES in turn: a factor whose chain Ruckig
    refuses is skipped (not returned), and only a refused rest-to-rest chain is a RUCKIG_ERROR."""
    import reranker.timing as timing

    robot = load_robot("panda")
    q = robot.q_start + np.linspace(0, 1, 6)[:, None] * np.r_[0.6, -0.4, 0.3, -0.5, 0.2, 0.4, -0.3]
    real_chain, tried = timing._chain, []

    def refuse_blends(q, v, lim):  # Ruckig refuses every chain with non-zero waypoint velocities
        tried.append(bool(np.abs(v).max() > 0))
        return ([], timing.Result.ErrorInvalidInput) if np.abs(v).max() > 0 else real_chain(q, v, lim)

    monkeypatch.setattr(timing, "_chain", refuse_blends)
    r = time_parameterize(q, robot, dt=DT, max_deviation_rad=0.05)
    assert r.result == TimingResult.OK and r.kappa == 0.0 and r.limits_ok
    assert tried == [True] * (len(timing.KAPPA_TRIES) - 1) + [False]
    monkeypatch.setattr(timing, "_chain", lambda q, v, lim: ([], timing.Result.ErrorInvalidInput))
    r = time_parameterize(q, robot, dt=DT, max_deviation_rad=0.05)
    assert r.result == TimingResult.RUCKIG_ERROR and len(r.q) == 0 and not r.limits_ok


def test_a_path_with_nothing_to_blend_is_timed_once_from_rest_to_rest(monkeypatch):
    """Two waypoints (a gripper interval of the executor) have no interior tangent: every blending factor gives
    the rest-to-rest chain, so it is computed once, and the result is the max_deviation_rad=0 timing exactly."""
    import reranker.timing as timing

    robot = load_robot("panda")
    q = np.stack([robot.q_start, robot.q_start + np.r_[0.3, -0.2, 0.1, 0.2, 0.0, -0.1, 0.4]])
    real_chain, calls = timing._chain, []
    monkeypatch.setattr(timing, "_chain", lambda q, v, lim: calls.append(np.abs(v).max()) or real_chain(q, v, lim))
    blended = time_parameterize(q, robot, dt=DT, max_deviation_rad=0.05)
    assert calls == [0.0] and blended.kappa == 0.0 and blended.limits_ok
    exact = time_parameterize(q, robot, dt=DT, max_deviation_rad=0.0)
    for name in ("t", "q", "qd", "qdd", "waypoint_times"):
        np.testing.assert_array_equal(getattr(blended, name), getattr(exact, name))
    assert blended.duration == exact.duration


@pytest.mark.parametrize("which", ["qd", "qdd", "jerk"])
def test_limits_ok_refuses_a_sample_just_past_its_tolerance(which):
    """``limits_ok`` (what a timed plan is trusted on) allows LIMIT_TOL of each limit and float noise, not a
    small excess: 1e-3 rad/s (rad/s^2; rad/s^3 beyond jerk's 1e-6 float slack) over the tolerance is refused."""
    import reranker.timing as timing

    lim = JointLimits.of(load_robot("panda"))
    t = np.arange(4) * DT
    qd, qdd = np.zeros((4, 7)), np.zeros((4, 7))
    tol = 1.0 + timing.LIMIT_TOL
    assert timing._limits_ok(t, qd, qdd, lim)
    if which == "qd":
        qd[2, 3] = lim.v_max[3] * tol
        assert timing._limits_ok(t, qd, qdd, lim)
        qd[2, 3] += 1e-3
    elif which == "qdd":
        qdd[1:, 3] = lim.a_max[3] * tol  # constant: no jerk
        assert timing._limits_ok(t, qd, qdd, lim)
        qdd[1:, 3] += 1e-3
    else:
        t = np.arange(4) * 1e-3  # 1 ms samples: one jerk step from 0 stays well inside a_max
        qdd[2:, 3] = lim.j_max[3] * tol * 1e-3
        assert timing._limits_ok(t, qd, qdd, lim)
        qdd[2:, 3] += 1e-3 * 1e-3 + 1e-6 * 1e-3
    assert not timing._limits_ok(t, qd, qdd, lim)


@pytest.mark.parametrize("kind", ["straight", "ruckig"])
def test_one_segment_sampling_equals_the_chain_sampler(kind):
    """``_sample_one`` (a two-waypoint path's shortcut) gives the chain sampler's numbers exactly, for a straight
    rest-to-rest segment and for an n-DoF Ruckig segment, on sample grids that do and do not end on ``dt``."""
    import reranker.timing as timing

    robot = load_robot("panda")
    lim = JointLimits.of(robot)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = np.stack([robot.q_start, robot.q_start + rng.uniform(-0.5, 0.5, robot.nq) * rng.choice([1e-4, 1.0])])
        if kind == "straight":
            seg = timing._StraightSegment(q[0], q[1] - q[0], lim)
        else:
            otg, inp, seg = Ruckig(robot.nq), InputParameter(robot.nq), Trajectory(robot.nq)
            inp.max_velocity, inp.max_acceleration, inp.max_jerk = lim.v_max, lim.a_max, lim.j_max
            inp.current_position, inp.target_position = q[0], q[1]
            assert otg.calculate(inp, seg) is not None
        for dt in (DT, seg.duration / 7, 0.013):
            fast, ref = timing._sample_one(q, seg, dt), timing._sample_chain(q, [seg], dt)
            for a, b in zip(fast, ref, strict=True):
                np.testing.assert_array_equal(a, b)
