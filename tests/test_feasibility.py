"""The feasibility filter: planted failures get the right reason; batched == reference; bad input."""

import coal
import numpy as np
import pinocchio as pin
import pytest

from reranker.errors import InvalidInputError, InvalidTrajectoryError, UnknownNameError
from reranker.feasibility import (
    FeasibilityChecker,
    FeasibilityConfig,
    Reason,
    StaticScene,
    TableConfig,
)
from reranker.robots import load_robot
from reranker.timing import TimingResult

T = 8  # waypoints per planted candidate
# a configuration in self-collision (hand folded into the upper arm), found by random search
Q_SELF = np.array([-1.816, 0.526, -0.803, -2.906, -0.25, 1.565, -2.071])
Q_SELF_FREE = np.array([-1.816, 0.526, -0.803, -2.2, -0.25, 1.565, -2.071])  # same, elbow open


def along(robot, q_a, q_b, T=T):
    """``(T, 8)`` FK of the joint-linear path q_a (excluded) -> q_b."""
    X = np.zeros((T, 8))
    for t in range(T):
        X[t, :7] = robot.fk_xyzquat(q_a + (q_b - q_a) * (t + 1) / T)
    return X


def cartesian_line(robot, q_a, p_end, T=T):
    """``(T, 8)``: the TCP moves straight from FK(q_a) to ``p_end`` [m], orientation kept."""
    X = np.tile(np.r_[robot.fk_xyzquat(q_a), 0.0], (T, 1))
    X[:, :3] += np.linspace(0, 1, T + 1)[1:, None] * (np.asarray(p_end) - X[0, :3])
    return X


def test_feasible_candidate_and_margins(checker, panda):
    rep = checker.check([along(panda, panda.q_start, panda.q_start + 0.15)], panda.q_start)[0]
    assert rep.feasible and rep.reasons == () and rep.first_failing_waypoint is None
    assert rep.q_path.shape == (T, 7)
    assert rep.margins.collision_distance == pytest.approx(FeasibilityConfig().collision_horizon_m)
    assert 0.05 < rep.margins.manipulability < 0.2 and rep.margins.joint_limit_distance > 0.3
    lo, hi = rep.duration_bounds_s
    assert 0 < lo <= hi < 2.0


def test_out_of_reach(checker, panda):
    X = along(panda, panda.q_start, panda.q_start + 0.1)
    X[4, :3] = [1.4, 0.0, 0.4]
    rep = checker.check([X], panda.q_start)[0]
    assert Reason.IK_FAILED in rep.reasons and rep.reason_waypoints[Reason.IK_FAILED] == 4
    assert rep.first_failing_waypoint == 4


def test_path_through_the_table(checker, panda):
    X = cartesian_line(panda, panda.q_start, [0.45, 0.0, -0.08], T=10)  # TCP 8 cm below the table top
    rep = checker.check([X], panda.q_start)[0]
    assert Reason.SCENE_COLLISION in rep.reasons and Reason.SELF_COLLISION not in rep.reasons
    assert rep.margins.collision_distance < 0
    # the fingertips (1.1 cm below the TCP) touch the top once the TCP is below ~ +1.3 cm; a contact
    # inside a segment is reported at the segment's end waypoint
    hit = rep.reason_waypoints[Reason.SCENE_COLLISION]
    assert X[hit - 1, 2] > 0.013 and X[hit, 2] < 0.013
    assert checker.check([X[:3]], panda.q_start)[0].feasible  # the first waypoints are high above it


def test_no_table_no_collision(panda):
    X = cartesian_line(panda, panda.q_start, [0.45, 0.0, -0.08], T=10)
    rep = FeasibilityChecker(panda, StaticScene.empty()).check([X], panda.q_start)[0]
    assert Reason.SCENE_COLLISION not in rep.reasons


def test_extra_obstacle(panda):
    shelf = StaticScene.table().with_obstacle("post", coal.Box(0.05, 0.05, 1.0),
                                              pin.SE3(np.eye(3), np.array([0.5, 0.0, 0.5])))
    X = cartesian_line(panda, panda.q_start, [0.6, 0.0, 0.45])
    rep = FeasibilityChecker(panda, shelf).check([X], panda.q_start)[0]
    assert Reason.SCENE_COLLISION in rep.reasons


def test_self_collision(checker, panda):
    rep = checker.check([along(panda, Q_SELF_FREE, Q_SELF)], Q_SELF_FREE)[0]
    assert Reason.SELF_COLLISION in rep.reasons
    assert rep.reason_waypoints[Reason.SELF_COLLISION] > 0  # the start of the motion is free


def test_joint_limit(checker, panda):
    q_b = panda.q_start.copy()
    q_b[6] = panda.q_upper[6] - 0.005  # rotate the flange towards joint 7's upper limit
    X = along(panda, panda.q_start, q_b)
    # IK spreads the rotation over the redundant joints: joint 7 ends ~0.34 rad from its limit
    assert checker.check([X], panda.q_start)[0].feasible
    wide = FeasibilityChecker(panda, config=FeasibilityConfig(joint_limit_margin_rad=0.4))
    rep = wide.check([X], panda.q_start)[0]
    assert rep.reasons == (Reason.JOINT_LIMIT,) and rep.margins.joint_limit_distance < 0.4
    # starting 10 mrad from the limit: the default 20 mrad margin fails at waypoint 0
    q0 = panda.q_start.copy()
    q0[6] = panda.q_upper[6] - 0.01
    rep = checker.check([along(panda, q0, q0 + np.r_[0.05, 0, 0, 0, 0, 0, 0.005])], q0)[0]
    assert Reason.JOINT_LIMIT in rep.reasons and rep.reason_waypoints[Reason.JOINT_LIMIT] == 0


def test_near_singular(checker, panda):
    q_b = np.array([0.0, 0.0, 0.0, -0.3, 0.0, 1.6, 0.785])  # the arm stretched up (elbow almost straight)
    rep = checker.check([along(panda, panda.q_start, q_b, T=12)], panda.q_start)[0]
    assert Reason.NEAR_SINGULAR in rep.reasons and rep.margins.manipulability < 0.01


def test_too_fast(panda):
    X = along(panda, panda.q_start, panda.q_start + 0.4)
    lo, hi = FeasibilityChecker(panda).check([X], panda.q_start)[0].duration_bounds_s
    for cap, too_fast in [(0.5 * lo, True), (2 * hi, False), (0.5 * (lo + hi), None)]:
        rep = FeasibilityChecker(panda, config=FeasibilityConfig(max_duration_s=cap)).check([X], panda.q_start)[0]
        if too_fast is None:  # the bounds cannot decide: Ruckig ran
            assert rep.duration_s is not None and (Reason.TOO_FAST in rep.reasons) == (rep.duration_s > cap)
        else:
            assert (Reason.TOO_FAST in rep.reasons) == too_fast


def test_branch_flip_bound(panda):
    from reranker.ik import IKConfig
    cfg = FeasibilityConfig(ik=IKConfig(max_joint_jump_rad=0.01))
    rep = FeasibilityChecker(panda, config=cfg).check([along(panda, panda.q_start, panda.q_start + 0.3)],
                                                      panda.q_start)[0]
    assert Reason.IK_JUMP in rep.reasons


def test_batched_equals_reference(checker, panda):
    """The planted candidates above, batched, against the independent reference on the same joint paths (the
    generated and sampler candidates: tests/test_feasibility_reference.py)."""
    from reranker.feasibility import ReferenceChecker
    from reranker.feasibility.reference import compare_reports

    far = along(panda, panda.q_start, panda.q_start + 0.1)
    far[4, :3] = [1.4, 0.0, 0.4]
    groups = [
        (panda.q_start, [
            along(panda, panda.q_start, panda.q_start + 0.15),
            along(panda, panda.q_start, panda.q_start - np.array([0.3, 0.1, 0.2, 0.2, 0.1, 0.2, 0.3])),
            cartesian_line(panda, panda.q_start, [0.45, 0.0, -0.08]),
            along(panda, panda.q_start, np.array([0.0, 0.0, 0.0, -0.3, 0.0, 1.6, 0.785]), T=12),
            far,
        ]),
        (Q_SELF_FREE, [along(panda, Q_SELF_FREE, Q_SELF), along(panda, Q_SELF_FREE, Q_SELF_FREE + 0.05)]),
    ]
    reference = ReferenceChecker(panda, checker.scene, checker.config)
    seen = set()
    for q0, batch in groups:
        for X, rep in zip(batch, checker.check(batch, q0), strict=True):
            ref = reference.check(X, q0, q_path=rep.q_path)
            assert not compare_reports(rep, ref, margin=checker.config.collision_margin_m)
            assert rep.first_failing_waypoint == ref.first_failing_waypoint
            seen.update(rep.reasons)
    assert seen >= {Reason.IK_FAILED, Reason.SCENE_COLLISION, Reason.SELF_COLLISION, Reason.NEAR_SINGULAR}


def test_ur5_through_the_same_checker():
    ur5 = load_robot("ur5")
    chk = FeasibilityChecker("ur5", StaticScene.table(TableConfig(x_range=(-0.5, 1.0))))
    ok = chk.check([along(ur5, ur5.q_start, ur5.q_start + 0.15)])[0]
    assert ok.feasible, ok.reasons
    p = ur5.fk(ur5.q_start).translation
    down = cartesian_line(ur5, ur5.q_start, [p[0], p[1], -0.1], T=10)
    assert Reason.SCENE_COLLISION in chk.check([down])[0].reasons


def test_bad_input(checker, panda):
    X = along(panda, panda.q_start, panda.q_start + 0.1)
    with pytest.raises(InvalidTrajectoryError, match="empty"):
        checker.check([], panda.q_start)
    with pytest.raises(InvalidTrajectoryError, match=r"shape \(T, 8\)"):
        checker.check([X[:, :7]], panda.q_start)
    bad = X.copy()
    bad[3, 2] = np.nan
    with pytest.raises(InvalidTrajectoryError, match=r"candidates\[1\] has non-finite value nan at waypoint 3"):
        checker.check([X, bad], panda.q_start)
    with pytest.raises(InvalidInputError, match=r"q_start must have shape \(7,\)"):
        checker.check([X], np.zeros(6))
    with pytest.raises(UnknownNameError, match="valid names"):
        FeasibilityChecker("kuka")
    with pytest.raises(InvalidInputError, match="collision_horizon_m"):
        FeasibilityConfig(collision_horizon_m=0.001)


def test_batched_scene_distances_equal_coal(panda):
    """``exact_scene_batch`` (separating box face, certified in numpy) equals coal's distance, pair by pair,
    on random configurations (over, beside and through the table) and with a rotated box obstacle; so does
    ``scene_distances_at`` (the same test compiled)."""
    from scipy.spatial.transform import Rotation

    from reranker.feasibility.collision import CollisionModel

    rot = pin.SE3(Rotation.from_euler("xyz", [0.3, -0.2, 0.7]).as_matrix(), np.array([0.45, 0.2, 0.35]))
    for scene in (StaticScene.table(), StaticScene.table().with_obstacle("box", coal.Box(0.2, 0.1, 0.3), rot)):
        cm = CollisionModel(panda, scene)
        rng = np.random.default_rng(0)
        Q = rng.uniform(panda.model.lowerPositionLimit, panda.model.upperPositionLimit, (400, panda.nq)).T
        F = cm.kin.transforms(Q, batch_last=True)
        pairs = np.repeat(np.arange(len(cm.scene_pairs)), Q.shape[1])
        cols = np.tile(np.arange(Q.shape[1]), len(cm.scene_pairs))
        got = cm.exact_scene_batch(pairs, cols, F)
        want = np.array([cm.exact_scene_at(int(p), F, int(b)) for p, b in zip(pairs, cols, strict=True)])
        assert (want < 0).any() and (want > 0.3).any()  # penetrating and far configurations both present
        np.testing.assert_allclose(got, want, atol=1e-5)
        # the compiled face test of the swept test's interior configurations: the same values to rounding
        np.testing.assert_allclose(cm.scene_distances_at(pairs, cols, F), got, rtol=0, atol=1e-12)


def test_first_waypoints_and_segment_end_sums():
    """The checker's bookkeeping: the first waypoint per reason and candidate, whatever the order the stages
    note them in; the distances at both ends of every segment, a candidate's first segment starting at q_start."""
    from reranker.feasibility.checker import _FirstWaypoints, _segment_end_sums

    found = _FirstWaypoints(2)
    for t in (5, 3, 4):
        found.note(0, Reason.SCENE_COLLISION, t)
    found.note_first(Reason.JOINT_LIMIT, np.array([[False, True, True], [False, False, False]]))
    assert found.of == [{Reason.SCENE_COLLISION: 3, Reason.JOINT_LIMIT: 1}, {}]
    d = np.arange(7.0)[None]  # column 0 = q_start, then N = 2 candidates of T = 3 waypoints
    np.testing.assert_array_equal(_segment_end_sums(d, 3), [[0 + 1, 1 + 2, 2 + 3, 0 + 4, 4 + 5, 5 + 6]])


def test_self_pair_motion_bounds_bound_the_distance_change(panda):
    """``rho_self``, the swept test's motion bound of a self pair, leaves out the joints that turn both of its
    geometries together: still a bound. Over random joint steps (some near self-contact), every pair's exact
    distance changes by at most ``rho_self @ |dq|``, and the bound is the sum of the two geometries' motion
    bounds with exactly the shared joints (those moving both) left out."""
    cm = FeasibilityChecker(panda).collision
    rng = np.random.default_rng(11)
    lo, hi = panda.q_lower, panda.q_upper
    Qa = np.vstack([rng.uniform(lo, hi, (150, 7)), Q_SELF + rng.normal(0.0, 0.2, (50, 7))]).clip(lo, hi)
    dQ = rng.uniform(-0.3, 0.3, Qa.shape) * rng.uniform(0.05, 1.0, (len(Qa), 1))
    Qb = (Qa + dQ).clip(lo, hi)
    F = cm.kin.transforms(np.vstack([Qa, Qb]))
    d = np.array([[cm.exact_self_at(p, F, b) for b in range(2 * len(Qa))] for p in range(len(cm.self_pairs))])
    mu = cm.rho_self @ np.abs(Qb - Qa).T  # (P, K)
    clear = (d[:, :len(Qa)] >= 0) & (d[:, len(Qa):] >= 0)
    assert clear.sum() > 5000 and (d < 0.02).sum() > 50  # near pairs are present
    assert (np.abs(d[:, len(Qa):] - d[:, :len(Qa)])[clear] <= mu[clear] + 1e-9).all()
    joints = np.asarray(cm.joints)[cm.self_pairs]  # (P, 2)
    for p, (j1, j2) in enumerate(joints):
        shared = cm.kin.support[j1] & cm.kin.support[j2]
        full = cm.rho_eff[cm.self_pairs[p, 0]] + cm.rho_eff[cm.self_pairs[p, 1]]
        np.testing.assert_array_equal(cm.rho_self[p], np.where(shared, 0.0, full))
    assert (cm.rho_self[joints[:, 0] == 0] > 0).any()  # the base's pairs keep every joint


def test_compiled_capsule_bounds_equal_the_numpy_formulas(panda):
    """``bounds_kernel`` (the checker's capsule bounds) against ``segment_distance`` and the box face planes in
    numpy: the coarse (body) and fine (geometry) bounds of every pair at random configurations, the grids of
    ``body_bounds`` and the entries of ``lower_bounds_at``, to 1e-12 m."""
    from reranker.feasibility.collision import segment_distance

    cm = FeasibilityChecker(panda).collision
    rng = np.random.default_rng(12)
    Q = rng.uniform(panda.q_lower, panda.q_upper, (64, 7))
    F = cm.kin.transforms(Q)
    joint, a, d, r, _ = cm._table

    def place(c):  # (3, B) end and axis of table capsule c
        M = F[joint[c]]
        return np.einsum("kib,i->kb", M[:, :3], a[c]) + M[:, 3], np.einsum("kib,i->kb", M[:, :3], d[c])

    def capsules(i, j):
        (A1, D1), (A2, D2) = place(i), place(j)
        return segment_distance(A1, A1 + D1, A2, A2 + D2) - r[i] - r[j]

    def box(g, o):
        A, D = place(g)
        sd_a = cm.box_n[o] @ A - cm.box_c[o][:, None]
        return np.minimum(sd_a, sd_a + cm.box_n[o] @ D).max(axis=0) - r[g]

    body_self, body_scene = cm.body_bounds(F)
    cols = np.arange(len(Q))
    for p in range(len(cm.self_pairs)):
        coarse, fine = capsules(*cm._self_body[p]), capsules(*cm._self_fine[p])
        np.testing.assert_allclose(body_self[cm._inv_p[p]], coarse, atol=1e-12)
        got = cm.lower_bounds_at(F, False, np.full(len(Q), p), cols, 0.1)
        np.testing.assert_allclose(got, np.where(coarse < 0.1, np.maximum(coarse, fine), coarse), atol=1e-12)
    for p in range(len(cm.scene_pairs)):
        (g, o), f = cm._scene_body[p], cm._scene_fine[p]
        coarse, fine = box(g, o), box(f, o)
        np.testing.assert_allclose(body_scene[cm._inv_s[p]], coarse, atol=1e-12)
        got = cm.lower_bounds_at(F, True, np.full(len(Q), p), cols, 0.1)
        np.testing.assert_allclose(got, np.where(coarse < 0.1, np.maximum(coarse, fine), coarse), atol=1e-12)


def test_compiled_manipulability_equals_the_numpy_form(panda):
    """``manipulability_kernel`` (the checker's) against ``checker._manipulability`` on the numpy Jacobian, at
    random configurations and at singular ones (wrist aligned, the zero configuration: the LU fallback)."""
    from reranker.feasibility.checker import _manipulability
    from reranker.feasibility.manipulability_kernel import manipulability

    kin = FeasibilityChecker(panda).collision.kin
    rng = np.random.default_rng(13)
    Q = rng.uniform(panda.q_lower, panda.q_upper, (300, 7))
    Q[:40, 4:6] = 0.0  # wrist singular
    Q[40:50] = 0.0
    F = kin.transforms(Q.T, batch_last=True)
    want = _manipulability(kin.ee_jacobian_world(F[:, :, :3, 1:], F[:, :, 3, 1:], kin.ee_transform(F[..., 1:])[:, 3]))
    got = np.empty(len(Q) - 1)
    manipulability(F, 1, kin.ee_joint, np.ascontiguousarray(kin.ee_p), np.asarray(kin.prismatic, dtype=np.bool_),
                   np.ascontiguousarray(kin.support[kin.ee_joint]), got)
    assert want.min() < 1e-6 < want.max()
    ok = ~np.isnan(got)  # NaN: not positive definite, left to the numpy form
    assert ok.sum() > 200
    np.testing.assert_allclose(got[ok], want[ok], rtol=1e-12, atol=1e-15)
    checker_w = FeasibilityChecker(panda)._frames(Q[0], Q[None, 1:])[1][0]
    # the checker's, the numpy fallback included, on its own (compiled) joint frames, which equal the numpy
    # frames to float rounding: bit for bit the numpy form on those frames, and the numpy form's to 1e-12
    Fc = kin.transforms_compiled(Q.T, batch_last=True)
    want_c = _manipulability(kin.ee_jacobian_world(Fc[:, :, :3, 1:], Fc[:, :, 3, 1:],
                                                   kin.ee_transform(Fc[..., 1:])[:, 3]))
    np.testing.assert_array_equal(checker_w, want_c)
    np.testing.assert_allclose(checker_w, want, rtol=1e-10, atol=1e-15)


def test_waypoint_distances_keep_every_candidates_closest_distance_and_first_contact(panda):
    """``_waypoint_distances`` skips the exact distances no report depends on: per candidate the closest distance
    and the first waypoint closer than the margin (per kind) equal those of every distance computed
    (``_distances``), and every value it keeps is a lower bound of the exact one."""
    from policies.adversarial import generate

    checker = FeasibilityChecker(panda)
    rng = np.random.default_rng(14)
    X = np.stack([np.pad(x, ((0, 16 - len(x)), (0, 0)), mode="edge")
                  for _, x in generate(panda, panda.q_start, 42, rng, kinds=("graze", "skim", "joint_walk"))])
    N, T = X.shape[:2]
    ik, paths = checker._joint_paths(X, panda.q_start)
    F, _ = checker._frames(panda.q_start, ik.q)
    body = checker.collision.body_bounds(F)
    cfg = checker.config
    full = checker._distances(F, cfg.collision_horizon_m, body)
    fast = checker._waypoint_distances(F, body, N, T)
    for got, want in zip(fast, full, strict=True):
        assert (got <= want).all()  # lower bounds (or the same exact values)
        np.testing.assert_array_equal(got[:, 0], want[:, 0])  # q_start in full
        hit_got, hit_want = (np.asarray((d[:, 1:] < cfg.collision_margin_m).any(axis=0)).reshape(N, T)
                             for d in (got, want))
        first = [np.where(h.any(axis=1), h.argmax(axis=1), T) for h in (hit_got, hit_want)]
        np.testing.assert_array_equal(first[0], first[1])
    closest = [np.minimum(np.minimum(s.min(axis=0), c.min(axis=0)), cfg.collision_horizon_m)[1:].reshape(N, T).min(1)
               for s, c in (fast, full)]
    np.testing.assert_array_equal(closest[0], closest[1])
    assert (closest[1] < 0).sum() >= 3 and (closest[1] < cfg.collision_horizon_m).sum() >= 10
    assert (fast[1] < full[1]).any()  # some were skipped


def test_fitted_capsules_contain_their_points_and_are_tight():
    """``fit_capsule`` bounds every distance the checker certifies with: every point inside (within 1e-9 m),
    on elongated random clouds away from the origin (a centroid sign error shifts the capsule off its
    points); no looser than the cloud's radius about its centroid."""
    from reranker.feasibility.collision import fit_capsule

    def seg_dist(V, a, b):
        ab = b - a
        t = np.clip((V - a) @ ab / max(ab @ ab, 1e-300), 0.0, 1.0)
        return np.linalg.norm(V - (a + t[:, None] * ab), axis=1)

    rng = np.random.default_rng(0)
    for _ in range(50):
        V = rng.normal(size=(200, 3)) * rng.uniform(0.01, 0.2, 3) @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
        V += rng.uniform(-1.0, 1.0, 3)
        a, b, r = fit_capsule(V)
        assert (seg_dist(V, a, b) <= r + 1e-9).all()
        assert r <= np.linalg.norm(V - V.mean(axis=0), axis=1).max() + 1e-12


@pytest.mark.parametrize("kw", [{"x_range": (0.5, 0.5)}, {"y_range": (0.2, 0.2)}, {"thickness": 0.0},
                                {"x_range": (0.5, 0.4)}, {"thickness": -0.01}])
def test_a_degenerate_table_is_refused(kw):
    with pytest.raises(InvalidInputError, match="TableConfig needs"):
        TableConfig(**kw)
    TableConfig(**{k: (v[0], v[0] + 1e-6) if isinstance(v, tuple) else 1e-6 for k, v in kw.items()})  # just valid


def test_the_default_table_is_the_simulated_table():
    """``TableConfig()`` (the checker's default scene) is the MuJoCo env's table box: the same top, extents and
    thickness in the base frame, so a plan the checker clears does not touch the table the robot stands at."""
    import gymnasium as gym

    import envs  # noqa: F401

    env = gym.make("TabletopPanda-v0")
    env.reset(seed=0)
    m, d = env.unwrapped.model, env.unwrapped.data
    g = m.geom("table")
    centre, half = d.geom_xpos[g.id], m.geom_size[g.id]
    env.close()
    t = TableConfig()
    np.testing.assert_allclose(t.x_range, (centre[0] - half[0], centre[0] + half[0]), atol=1e-9)
    np.testing.assert_allclose(t.y_range, (centre[1] - half[1], centre[1] + half[1]), atol=1e-9)
    assert t.top_z == pytest.approx(centre[2] + half[2], abs=1e-9)
    assert t.thickness == pytest.approx(2 * half[2], abs=1e-9)


def test_the_checker_runs_blas_on_one_thread():
    """Inside the checker BLAS runs single-threaded (its worker threads would take the core the scorer's
    thread uses), and the limit is lifted afterwards."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from reranker.feasibility import checker as checker_module

    def blas_threads():
        return [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]

    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):  # two threads outside, whatever OMP says
        before = blas_threads()
        if not before or max(before) == 1:
            pytest.skip("this BLAS runs on one thread only")
        for _ in range(2):  # the first call sets the controller up, the second reuses it
            with checker_module._single_threaded_blas():
                assert blas_threads() == [1] * len(before)
            assert blas_threads() == before


def test_a_timed_path_that_breaks_a_sampled_limit_is_a_timing_failure(panda, monkeypatch):
    """``timing_reasons`` trusts Ruckig only with every sampled limit kept: a path it finished whose samples
    break one (``limits_ok`` False) is TIMING_FAILED at the last waypoint, as is a Ruckig error."""
    import dataclasses

    from reranker.feasibility import common

    X = along(panda, panda.q_start, panda.q_start + 0.4)
    path = np.vstack([panda.q_start, FeasibilityChecker(panda).check([X], panda.q_start)[0].q_path])
    cfg = FeasibilityConfig(exact_timing=True)
    reasons, duration, _ = common.timing_reasons(panda, path, cfg, exact=True)
    assert reasons == {} and duration > 0
    real = common.time_parameterize
    for broken in ({"limits_ok": False}, {"result": TimingResult.RUCKIG_ERROR}):
        monkeypatch.setattr(common, "time_parameterize",
                            lambda *a, broken=broken, **k: dataclasses.replace(real(*a, **k), **broken))
        reasons, _, _ = common.timing_reasons(panda, path, cfg, exact=True)
        assert reasons == {Reason.TIMING_FAILED: len(path) - 2}, broken


def test_the_timed_plans_position_check_allows_exactly_its_stated_tolerance(checker, panda):
    """``check_joint_path``: a sample on a joint's limit, or up to ``Q_LIMIT_TOL_RAD`` past it (Ruckig's
    rounding), is within the limits; past that tolerance it is a JOINT_LIMIT at that sample, on either side."""
    from reranker.robots import Q_LIMIT_TOL_RAD

    j = 6  # the wrist's rotation: nothing collides along it
    for bound, sign in ((panda.q_upper[j], 1.0), (panda.q_lower[j], -1.0)):
        Q = np.tile(panda.q_start, (5, 1))
        Q[2, j] = bound + sign * 0.5 * Q_LIMIT_TOL_RAD
        Q[3, j] = bound
        assert Reason.JOINT_LIMIT not in checker.check_joint_path(Q).reasons
        Q[3, j] = bound + sign * 2 * Q_LIMIT_TOL_RAD
        verdict = checker.check_joint_path(Q)
        assert Reason.JOINT_LIMIT in verdict.reasons and verdict.reason_samples[Reason.JOINT_LIMIT] == 3


def test_timing_reasons_decide_by_the_bounds_when_they_can_and_by_ruckig_otherwise(panda):
    """``timing_reasons``' table: without ``exact``, upper bound <= cap (or no cap) is fine and lower bound >
    cap too fast, both without Ruckig (duration None); in between, or with ``exact``, Ruckig decides."""
    from reranker.feasibility import common

    X = along(panda, panda.q_start, panda.q_start + 0.4)
    path = np.vstack([panda.q_start, FeasibilityChecker(panda).check([X], panda.q_start)[0].q_path])
    lo, hi = common.duration_bounds(path, common.JointLimits.of(panda))
    last = len(path) - 2

    def verdict(cap, exact):
        reasons, duration, bounds = common.timing_reasons(panda, path, FeasibilityConfig(max_duration_s=cap), exact)
        assert bounds == pytest.approx((lo, hi))
        return reasons, duration

    assert verdict(None, False) == ({}, None) and verdict(2 * hi, False) == ({}, None)
    assert verdict(0.5 * lo, False) == ({Reason.TOO_FAST: last}, None)
    reasons, duration = verdict(0.5 * lo, True)  # exact: Ruckig runs even where the bound decides
    assert reasons == {Reason.TOO_FAST: last} and lo <= duration <= hi
    reasons, duration = verdict(2 * hi, True)
    assert reasons == {} and lo <= duration <= hi
    reasons, duration = verdict(None, True)
    assert reasons == {} and lo <= duration <= hi
