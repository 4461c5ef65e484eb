"""Batched kinematics against Pinocchio; IK round trips; the batched IK against the reference."""

import numpy as np
import pinocchio as pin
import pytest

from reranker.errors import InvalidInputError, InvalidTrajectoryError
from reranker.ik import IKConfig, IKStatus, solve_batch_ik, solve_path_ik, solve_path_ik_reference
from reranker.kinematics import BatchKinematics, log6
from reranker.robots import load_robot


def joint_path_trajectory(robot, q_a, q_b, T):
    """``(T, 8)``: FK of the joint-linear path from q_a (excluded) to q_b."""
    X = np.zeros((T, 8))
    for t in range(T):
        X[t, :7] = robot.fk_xyzquat(q_a + (q_b - q_a) * (t + 1) / T)
    return X


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_batch_kinematics_matches_pinocchio(name):
    robot = load_robot(name)
    kin = BatchKinematics(robot.model, robot.ee_frame_id)
    Q = np.random.default_rng(1).uniform(robot.q_lower, robot.q_upper, (20, robot.nq))
    R, p, J = kin.ee_pose_and_jacobian(Q)
    for b, q in enumerate(Q):
        oMf = robot.fk(q)
        J_pin = pin.computeFrameJacobian(robot.model, robot.data, q, robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(R[b], oMf.rotation, atol=1e-12)
        np.testing.assert_allclose(p[b], oMf.translation, atol=1e-12)
        np.testing.assert_allclose(J[b], J_pin, atol=1e-11)
        np.testing.assert_allclose(log6(R[b:b + 1], p[b:b + 1])[0], pin.log6(oMf).vector, atol=1e-9)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_compiled_joint_frames_are_the_numpy_frames(name):
    """``transforms_compiled`` (the checker's) against ``transforms`` (numpy) and Pinocchio's ee placement, both
    batch layouts, one column and many."""
    robot = load_robot(name)
    kin = BatchKinematics(robot.model, robot.ee_frame_id)
    Q = np.random.default_rng(2).uniform(robot.q_lower, robot.q_upper, (37, robot.nq))
    for q in (Q, Q[:1]):
        F = kin.transforms_compiled(q)
        assert F.shape == (kin.nj + 1, 3, 4, len(q))
        np.testing.assert_allclose(F, kin.transforms(q), atol=1e-14, rtol=0)
        np.testing.assert_array_equal(F, kin.transforms_compiled(q.T.copy(), batch_last=True))
    T_ee = kin.ee_transform(kin.transforms_compiled(Q))  # (3, 4, B)
    for b, q in enumerate(Q):
        oMf = robot.fk(q)
        np.testing.assert_allclose(T_ee[:, :3, b], oMf.rotation, atol=1e-12)
        np.testing.assert_allclose(T_ee[:, 3, b], oMf.translation, atol=1e-12)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_compiled_kernel_kinematics_and_pose_error_match_pinocchio(name):
    from reranker.ik_kernel import _fk_jacobian, _pose_error

    robot = load_robot(name)
    kin = BatchKinematics(robot.model, robot.ee_frame_id)
    arrays = kin.kernel_arrays
    rng = np.random.default_rng(3)
    F = np.zeros((kin.nj + 1, 3, 4))
    F[0, :, :3] = np.eye(3)
    R, p, J, e = np.empty((3, 3)), np.empty(3), np.empty((6, robot.nq)), np.empty(6)
    for k, q in enumerate(rng.uniform(robot.q_lower, robot.q_upper, (10, robot.nq))):
        _fk_jacobian(q, *arrays, F, R, p, J)
        oMf = robot.fk(q)
        np.testing.assert_allclose(R, oMf.rotation, atol=1e-12)
        np.testing.assert_allclose(p, oMf.translation, atol=1e-12)
        J_pin = pin.computeFrameJacobian(robot.model, robot.data, q, robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(J, J_pin, atol=1e-11)
        # the error is log6(oMf^-1 oMdes) in world axes, also for rotations near pi
        angle = np.pi - 1e-6 if k % 2 else rng.uniform(0.0, 3.0)
        axis = rng.normal(size=3)
        oMdes = pin.SE3(oMf.rotation @ pin.exp3(angle * axis / np.linalg.norm(axis)),
                        oMf.translation + rng.normal(0, 0.1, 3))
        pos, rot = _pose_error(R, p, oMdes.rotation, oMdes.translation, e, np.empty((3, 3)))
        body = pin.log6(oMf.actInv(oMdes)).vector
        np.testing.assert_allclose(e, np.r_[oMf.rotation @ body[:3], oMf.rotation @ body[3:]],
                                   atol=1e-5 if k % 2 else 1e-9)
        assert pos == pytest.approx(np.linalg.norm(oMdes.translation - oMf.translation), abs=1e-12)
        assert rot == pytest.approx(np.linalg.norm(body[3:]), abs=1e-9)


def test_log6_near_pi():
    R = pin.exp3(np.array([0.0, np.pi - 1e-6, 0.0]))[None]
    np.testing.assert_allclose(log6(R, np.array([[0.1, 0.2, 0.3]])),
                               pin.log6(pin.SE3(R[0], np.array([0.1, 0.2, 0.3]))).vector[None], atol=1e-5)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_fk_round_trip_on_random_reachable_paths(name):
    robot, rng, cfg = load_robot(name), np.random.default_rng(2), IKConfig()
    for _ in range(3):
        q_b = np.clip(robot.q_start + rng.uniform(-0.5, 0.5, robot.nq), robot.q_lower + 0.1, robot.q_upper - 0.1)
        X = joint_path_trajectory(robot, robot.q_start, q_b, 12)
        res = solve_path_ik(robot, X, robot.q_start)
        assert res.converged and res.jump_ok
        for t in range(len(X)):
            oMf, oMdes = robot.fk(res.q[t]), pin.XYZQUATToSE3(X[t, :7])
            assert np.linalg.norm(oMf.translation - oMdes.translation) <= cfg.pos_tol_m
            assert np.linalg.norm(pin.log3(oMf.rotation.T @ oMdes.rotation)) <= cfg.rot_tol_rad
            assert res.pos_err[t] == pytest.approx(np.linalg.norm(oMf.translation - oMdes.translation), abs=1e-12)
        assert np.all(res.q >= robot.q_lower) and np.all(res.q <= robot.q_upper)


def test_unreachable_waypoint_is_reported_where_it_is():
    robot = load_robot("panda")
    X = joint_path_trajectory(robot, robot.q_start, robot.q_start + 0.2, 8)
    X[5, :3] = [1.5, 0.0, 0.5]  # 1.5 m away: beyond the Panda's 0.855 m reach
    res = solve_path_ik(robot, X, robot.q_start)
    assert res.status[5] == IKStatus.NOT_CONVERGED and res.first_failure == 5
    assert res.pos_err[5] > 0.3
    assert np.all(res.status[:5] == IKStatus.CONVERGED)


@pytest.mark.parametrize("stride", [1, 4])
def test_early_exit_on_the_last_waypoint_keeps_every_waypoint_before_it(stride):
    """A path failing only at its last waypoint (the last keyframe): early_exit solves every waypoint before it,
    keyframes and the filled ones between them, exactly as the full solve does."""
    robot, rng = load_robot("panda"), np.random.default_rng(5)
    X = joint_path_trajectory(robot, robot.q_start, robot.q_start + rng.uniform(-0.4, 0.4, 7), 23)
    X[-1, :3] = [1.5, 0.0, 0.5]  # beyond the reach
    full = solve_path_ik(robot, X, robot.q_start, config=IKConfig(keyframe_stride=stride))
    early = solve_path_ik(robot, X, robot.q_start, config=IKConfig(keyframe_stride=stride, early_exit=True))
    assert full.first_failure == early.first_failure == 22
    assert (early.status[:22] == IKStatus.CONVERGED).all() and (full.status[:22] == IKStatus.CONVERGED).all()
    np.testing.assert_array_equal(full.q[:22 - stride], early.q[:22 - stride])  # up to the keyframe before it


@pytest.mark.parametrize("stride", [1, 4])
def test_early_exit_stops_at_the_first_failure_and_changes_no_verdict(stride):
    """``early_exit``: a reachable path is solved exactly as without it; an unreachable one stops at its first
    failing keyframe (same waypoint), the rest reported unsolved; in a batch only once every path failed."""
    robot, rng = load_robot("panda"), np.random.default_rng(4)
    full, early = IKConfig(keyframe_stride=stride), IKConfig(keyframe_stride=stride, early_exit=True)
    X = joint_path_trajectory(robot, robot.q_start, robot.q_start + rng.uniform(-0.4, 0.4, 7), 24)
    a, b = solve_path_ik(robot, X, robot.q_start, config=full), solve_path_ik(robot, X, robot.q_start, config=early)
    assert a.converged and b.converged
    np.testing.assert_array_equal(a.q, b.q)
    bad = X.copy()
    bad[8, :3] = [1.5, 0.0, 0.5]  # beyond the reach, at a keyframe of both strides
    a, b = solve_path_ik(robot, bad, robot.q_start, config=full), solve_path_ik(robot, bad, robot.q_start, config=early)
    assert a.first_failure == b.first_failure == 8
    # up to the last keyframe before it the same solution; the waypoints after that keyframe are filled
    # from the failing keyframe's (unreachable, so stopped earlier) solution, and converge just the same
    np.testing.assert_array_equal(a.q[:9 - stride], b.q[:9 - stride])
    np.testing.assert_array_equal(a.status[:8], b.status[:8])
    assert (a.status[9:] == IKStatus.CONVERGED).all() and np.isinf(b.pos_err[9:]).all()
    assert (b.status[9:] == IKStatus.NOT_CONVERGED).all()
    both = solve_batch_ik(robot, np.stack([bad, X]), robot.q_start, config=early)  # one path still fine
    assert both[1].converged
    np.testing.assert_allclose(both[1].q, solve_path_ik(robot, X, robot.q_start, config=full).q, atol=1e-12)
    assert both[0].first_failure == 8


def test_batch_equals_reference_and_single():
    robot, rng = load_robot("panda"), np.random.default_rng(3)
    X = np.stack([joint_path_trajectory(robot, robot.q_start, robot.q_start + rng.uniform(-0.4, 0.4, 7), 10)
                  for _ in range(3)])
    batch = solve_batch_ik(robot, X, robot.q_start)
    for n in range(3):
        ref = solve_path_ik_reference(robot, X[n], robot.q_start)
        single = solve_path_ik(robot, X[n], robot.q_start)
        assert ref.converged and batch[n].converged
        np.testing.assert_allclose(batch[n].q, ref.q, atol=0.05)  # the same branch; null-space drift differs
        np.testing.assert_allclose(batch[n].q, single.q, atol=1e-12)


def test_the_reference_iterates_to_the_refine_fraction_of_the_tolerances():
    """With heavy damping (slow, linear convergence) the reference stops only once both errors are below
    ``refine_fraction`` of the tolerances, not at the tolerances themselves."""
    robot, rng = load_robot("panda"), np.random.default_rng(3)
    cfg = IKConfig(damping=0.05, max_iters=200, max_iters_first=200)
    for _ in range(6):
        X = joint_path_trajectory(robot, robot.q_start, robot.q_start + rng.uniform(-0.6, 0.6, 7), 3)
        ref = solve_path_ik_reference(robot, X, robot.q_start, cfg)
        assert ref.converged
        assert (ref.pos_err <= cfg.pos_tol_m * cfg.refine_fraction).all()
        assert (ref.rot_err <= cfg.rot_tol_rad * cfg.refine_fraction).all()


def test_branch_flip_bound():
    robot = load_robot("panda")
    X = joint_path_trajectory(robot, robot.q_start, robot.q_start + 0.3, 4)
    res = solve_path_ik(robot, X, robot.q_start, config=IKConfig(max_joint_jump_rad=0.01))
    assert not res.jump_ok and res.max_joint_jump > 0.01


def test_bad_input():
    robot = load_robot("panda")
    X = joint_path_trajectory(robot, robot.q_start, robot.q_start + 0.1, 4)
    with pytest.raises(InvalidInputError, match="q_start must have shape"):
        solve_path_ik(robot, X, np.zeros(6))
    X[2, 1] = np.nan
    with pytest.raises(InvalidTrajectoryError, match="non-finite"):
        solve_path_ik(robot, X, robot.q_start)
    with pytest.raises(InvalidInputError, match="max_iters"):
        IKConfig(max_iters=0)


@pytest.mark.parametrize("stride", [1, 8])
def test_dwell_keeps_the_joints_still(stride):
    """10 identical waypoints (a gripper dwell): the joints must not drift along the null space.

    (A warm start extrapolated from the last two keyframes carried joint 2 by 0.7 rad over a dwell.)
    """
    robot = load_robot("panda")
    cfg = IKConfig(keyframe_stride=stride)
    q_b = robot.q_start + np.array([0.3, -0.2, 0.2, 0.3, -0.2, 0.3, 0.2])
    approach = joint_path_trajectory(robot, robot.q_start, q_b, 6)
    dwell = np.repeat(approach[-1:], 10, axis=0)
    dwell[:, 7] = np.linspace(0.0, 1.0, 10)  # the gripper closes meanwhile
    cases = [(dwell, 0)]
    if stride == 1:  # the executor's setting; with stride 8 the interpolated fill waypoints of an approach
        cases.append((np.vstack([approach, dwell]), 5))  # stop anywhere within the solver tolerance (~2 mrad)
    for X, first in cases:
        res = solve_path_ik(robot, X, robot.q_start, config=cfg)
        assert res.converged and res.jump_ok
        held = res.q[first:]
        assert np.abs(held - held[0]).max() <= 1e-3, np.abs(held - held[0]).max(axis=0)
    batch = solve_batch_ik(robot, np.stack([dwell, dwell]), robot.q_start, cfg)
    for r in batch:
        assert np.abs(r.q - r.q[0]).max() <= 1e-3
