"""An independent, slow, obviously-correct feasibility check of one candidate: the batched checker's oracle.

Written from scratch: it shares nothing with ``FeasibilityChecker`` (no capsule bounds, no motion bounds, no
bisection, no batched kinematics, no duration bounds) but the robot model (``Robot``: the Pinocchio model, its
collision geometry and SRDF-kept pairs, its limits), the scene's obstacles and the report vocabulary
(``Reason``, ``FeasibilityReport``). Every rule is a plain loop over configurations with Pinocchio and coal:

1. **IK** (``Reason.IK_FAILED``): the joint path is the reference IK's (``ik.solve_path_ik_reference``: one
   waypoint at a time, Pinocchio's own ``log6``/``integrate``), or a path given to it (the checker's
   ``q_path``, to compare every other rule on the same configurations). Waypoint t fails when FK of ``q[t]``
   misses the pose by more than ``pos_tol_m`` or ``rot_tol_rad``.
2. **branch flip** (``IK_JUMP``): ``max_j |q[t] - q[t-1]| > max_joint_jump_rad`` with ``q[-1] = q_start``.
3. **joint limits** (``JOINT_LIMIT``): ``min_j min(q_j - lower_j, upper_j - q_j) < joint_limit_margin_rad``.
4. **singularity** (``NEAR_SINGULAR``): ``sqrt(det(J J^T)) < min_manipulability``, J the world-aligned frame
   Jacobian of the end effector.
5. **collisions** (``SELF_COLLISION``, ``SCENE_COLLISION``): coal's distance of every checked pair (the robot's
   SRDF-kept pairs; every moving robot geometry against every obstacle), each mesh replaced by its convex hull
   as the checker and MuJoCo collide it, below ``collision_margin_m`` at q_start, at every waypoint, and at
   every configuration of a dense sampling of each joint-linear segment: ``n = ceil(max_j |dq_j| / step)``
   pieces, ``step = DENSE_STEP_RAD``. A contact inside segment ``path[s] -> path[s+1]`` counts at waypoint s.
6. **timing** (``TOO_FAST``, ``TIMING_FAILED``): the executor's own timing, ``timing.time_parameterize``, on the
   path from q_start (always run; no bounds): a Ruckig error or a sample past a v/a/j limit fails; a duration
   over ``max_duration_s`` is too fast.

``check_joint_path`` applies rule 5 (and the URDF position limits) to a joint path commanded as it stands,
a timed plan's samples, as ``FeasibilityChecker.check_joint_path`` does.

Margins are the minima over the waypoints of the closest pair distance (saturated at the collision horizon),
the joint-limit distance and the manipulability; ``reason_waypoints`` holds the first waypoint of each reason.
A path that fails IK is not timed.

``compare_reports`` compares a checker report with the reference's. The one allowed difference is the checker's
resolution: it decides a segment on configurations 1 cm of robot motion apart, so a contact between two of
them that is shallower than ``SWEPT_SLACK_M`` below the margin may pass (the reference reports each one).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from reranker.feasibility.config import FeasibilityConfig
from reranker.feasibility.report import FeasibilityReport, Margins, PathReport, Reason
from reranker.feasibility.scene import StaticScene
from reranker.ik import solve_path_ik_reference
from reranker.robots import Q_LIMIT_TOL_RAD, Robot
from reranker.timing import JointLimits, TimingResult, time_parameterize

DENSE_STEP_RAD = 1e-3  # largest joint step [rad] between two checked configurations of a segment
# The checker decides a segment on configurations at most swept_resolution_m (1 cm) of robot motion apart; a
# contact between two of them can be missed when it is this shallow below the margin [m]. On 400 adversarial
# segments (benchmarks/results/reference.md) the deepest miss was under 0.001 mm (1.3 mm before the checker
# certified a stretch only when both its self and its scene pairs were clear).
SWEPT_SLACK_M = 5e-4
_COLLISIONS = (Reason.SELF_COLLISION, Reason.SCENE_COLLISION)


@dataclass(frozen=True)
class ReferenceReport(FeasibilityReport):
    """A ``FeasibilityReport`` with, per collision reason, the closest distance [m] at each waypoint (``at_end``,
    q_start counted with waypoint 0) and inside each segment ending there (``inside``), ``(T,)`` each."""

    at_end: dict = field(repr=False, default_factory=dict)
    inside: dict = field(repr=False, default_factory=dict)


@dataclass(frozen=True)
class ReferencePathReport(PathReport):
    """A ``PathReport`` with ``at_end`` / ``inside`` as in ``ReferenceReport``, per sample and segment ``(K,)``."""

    at_end: dict = field(repr=False, default_factory=dict)
    inside: dict = field(repr=False, default_factory=dict)


def collision_bounds(ref, reason: Reason, margin: float, slack: float = SWEPT_SLACK_M) -> tuple[float, float]:
    """``(first, last)``: the range the checker's first waypoint (or sample) of collision ``reason`` may take
    given the reference's distances, ``inf`` for none. ``first`` counts every contact (the reference's own
    verdict); ``last`` only those at a waypoint or deeper than ``slack`` inside a segment (a resolution
    checker cannot miss those)."""
    end, mid = ref.at_end[reason], ref.inside[reason]
    hit, deep = (end < margin) | (mid < margin), (end < margin) | (mid < margin - slack)
    first = float(np.argmax(hit)) if hit.any() else np.inf
    return first, float(np.argmax(deep)) if deep.any() else np.inf


class ReferenceChecker:
    """``ReferenceChecker(robot, scene, config).check(trajectory, q_start, q_path=None) -> FeasibilityReport``."""

    def __init__(self, robot: Robot, scene: StaticScene | None = None, config: FeasibilityConfig | None = None,
                 *, step_rad: float = DENSE_STEP_RAD) -> None:
        self.robot = robot
        self.scene = StaticScene.table() if scene is None else scene
        self.config = FeasibilityConfig() if config is None else config
        self.step_rad = step_rad
        self.geom_model, self.n_self = self._geometry()
        self.geom_data = pin.GeometryData(self.geom_model)
        self.data = robot.model.createData()

    def _geometry(self) -> tuple[pin.GeometryModel, int]:
        """The robot's geometry (meshes as convex hulls) and the obstacles; the self pairs first."""
        gm = pin.GeometryModel()
        for go in self.robot.geom_model.geometryObjects:
            shape = go.geometry.clone()
            if isinstance(shape, coal.BVHModelBase):
                shape.buildConvexHull(True, "Qt")
                shape = shape.convex
            gm.addGeometryObject(pin.GeometryObject(go.name, go.parentJoint, go.parentFrame, go.placement, shape))
        n_robot = gm.ngeoms
        for o in self.scene.obstacles:
            gm.addGeometryObject(pin.GeometryObject(f"scene/{o.name}", 0, 0, o.T_base_obstacle, o.geometry))
        for cp in self.robot.geom_model.collisionPairs:
            gm.addCollisionPair(pin.CollisionPair(cp.first, cp.second))
        n_self = len(gm.collisionPairs)
        for g, go in enumerate(self.robot.geom_model.geometryObjects):
            if go.parentJoint > 0:  # geometry fixed to the base stands on the table
                for k in range(len(self.scene.obstacles)):
                    gm.addCollisionPair(pin.CollisionPair(g, n_robot + k))
        return gm, n_self

    def distances(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """coal distances [m] of every checked pair at ``q (nq,)``: self ``(P,)``, scene ``(S,)``."""
        pin.updateGeometryPlacements(self.robot.model, self.data, self.geom_model, self.geom_data, q)
        pin.computeDistances(self.geom_model, self.geom_data)
        d = np.array([r.min_distance for r in self.geom_data.distanceResults])
        return d[: self.n_self], d[self.n_self:]

    def segment(self, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
        """The configurations strictly inside ``q_a -> q_b``, at most ``step_rad`` apart in every joint."""
        n = int(np.ceil(np.abs(q_b - q_a).max() / self.step_rad))
        return q_a + (np.arange(1, n) / max(n, 1))[:, None] * (q_b - q_a)

    def check_joint_path(self, q_path: np.ndarray) -> ReferencePathReport:
        """``FeasibilityChecker.check_joint_path``'s rules, densely: every configuration of ``q_path (K, nq)``
        and of each segment between consecutive ones (``segment``) against the margin, and every configuration
        within the URDF limits up to ``Q_LIMIT_TOL_RAD``; a contact inside a segment counts at its end sample."""
        cfg, robot = self.config, self.robot
        Q = np.asarray(q_path, dtype=np.float64)
        K = len(Q)
        found: dict[Reason, int] = {}
        at_end = {r: np.full(K, np.inf) for r in _COLLISIONS}
        inside = {r: np.full(K, np.inf) for r in _COLLISIONS}  # segment Q[k-1] -> Q[k] (none for k = 0)

        def note(reason: Reason, k: int) -> None:
            if reason not in found or k < found[reason]:
                found[reason] = k

        for k in range(K):
            if np.any(Q[k] < robot.q_lower - Q_LIMIT_TOL_RAD) or np.any(Q[k] > robot.q_upper + Q_LIMIT_TOL_RAD):
                note(Reason.JOINT_LIMIT, k)
            for qc, store in [*((qc, inside) for qc in (self.segment(Q[k - 1], Q[k]) if k else ())), (Q[k], at_end)]:
                for r, d in zip(_COLLISIONS, self.distances(qc), strict=True):
                    if (d < cfg.collision_margin_m).any():
                        note(r, k)
                    store[r][k] = min(store[r][k], d.min(initial=np.inf))
        reasons = tuple(r for r in Reason if r in found)
        closest = min(cfg.collision_horizon_m, *(float(at_end[r].min()) for r in _COLLISIONS))
        return ReferencePathReport(not reasons, reasons, {r: found[r] for r in reasons}, closest, at_end, inside)

    def check(self, trajectory: np.ndarray, q_start: np.ndarray, *, q_path: np.ndarray | None = None
              ) -> FeasibilityReport:
        """Check one ``(T, 8)`` trajectory from ``q_start (nq,)``; on ``q_path (T, nq)`` if given, else on the
        reference IK's path."""
        robot, cfg, model, data = self.robot, self.config, self.robot.model, self.data
        x = np.asarray(trajectory, dtype=np.float64)
        q0 = np.asarray(q_start, dtype=np.float64)
        q = solve_path_ik_reference(robot, x, q0, cfg.ik).q if q_path is None else np.asarray(q_path, dtype=np.float64)
        T = len(x)
        found: dict[Reason, int] = {}

        def note(reason: Reason, t: int) -> None:
            if reason not in found or t < found[reason]:
                found[reason] = t

        pos_err, rot_err = np.empty(T), np.empty(T)
        limit_distance, manipulability, closest = np.empty(T), np.empty(T), np.empty(T)
        for t in range(T):
            oMdes = pin.XYZQUATToSE3(x[t, :7])
            pin.framesForwardKinematics(model, data, q[t])
            oMee = data.oMf[robot.ee_frame_id]
            pos_err[t] = np.linalg.norm(oMdes.translation - oMee.translation)
            rot_err[t] = np.linalg.norm(pin.log3(oMee.rotation.T @ oMdes.rotation))
            if pos_err[t] > cfg.ik.pos_tol_m or rot_err[t] > cfg.ik.rot_tol_rad:
                note(Reason.IK_FAILED, t)
            previous = q0 if t == 0 else q[t - 1]
            if np.abs(q[t] - previous).max() > cfg.ik.max_joint_jump_rad:
                note(Reason.IK_JUMP, t)
            limit_distance[t] = min(np.min(q[t] - robot.q_lower), np.min(robot.q_upper - q[t]))
            if limit_distance[t] < cfg.joint_limit_margin_rad:
                note(Reason.JOINT_LIMIT, t)
            J = pin.computeFrameJacobian(model, data, q[t], robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
            manipulability[t] = np.sqrt(max(np.linalg.det(J @ J.T), 0.0))
            if manipulability[t] < cfg.min_manipulability:
                note(Reason.NEAR_SINGULAR, t)

        # per collision reason, its closest distance [m] at each waypoint (q_start counts with waypoint 0) and
        # inside each segment path[s] -> path[s + 1]
        at_end = {r: np.full(T, np.inf) for r in _COLLISIONS}
        inside = {r: np.full(T, np.inf) for r in _COLLISIONS}

        def collide(qc: np.ndarray, t: int, store: dict) -> None:
            for r, d in zip(_COLLISIONS, self.distances(qc), strict=True):
                if (d < cfg.collision_margin_m).any():
                    note(r, t)
                store[r][t] = min(store[r][t], d.min(initial=np.inf))

        path = np.vstack([q0, q])  # (T + 1, nq): path[t + 1] reaches waypoint t
        for s in range(T):
            for qc in self.segment(path[s], path[s + 1]):
                collide(qc, s, inside)
            collide(path[s + 1], s, at_end)
            closest[s] = min(at_end[r][s] for r in _COLLISIONS)  # the waypoint's own distance (margin)
        collide(q0, 0, at_end)

        duration = None
        if Reason.IK_FAILED not in found:
            timed = time_parameterize(path, JointLimits.of(robot), dt=cfg.timing_dt_s, max_duration=cfg.max_duration_s)
            duration = timed.duration
            if timed.result == TimingResult.RUCKIG_ERROR or not _limits_hold(timed, JointLimits.of(robot)):
                note(Reason.TIMING_FAILED, T - 1)
            elif timed.result == TimingResult.EXCEEDS_MAX_DURATION:
                note(Reason.TOO_FAST, T - 1)
        reasons = tuple(r for r in Reason if r in found)
        margins = Margins(min(float(closest.min()), cfg.collision_horizon_m), float(limit_distance.min()),
                          float(manipulability.min()))
        return ReferenceReport(
            feasible=not reasons, reasons=reasons, first_failing_waypoint=min(found.values()) if found else None,
            reason_waypoints={r: found[r] for r in reasons}, q_path=q, margins=margins, duration_s=duration,
            duration_bounds_s=(float("nan"), float("nan")), ik_pos_err=pos_err, ik_rot_err=rot_err,
            at_end=at_end, inside=inside)


def _limits_hold(timed, lim: JointLimits, rel: float = 1e-6) -> bool:
    """Every sample's velocity and acceleration, and every jerk between samples, within ``lim`` (relative ``rel``)."""
    ok = (np.all(np.abs(timed.qd) <= lim.v_max * (1 + rel) + 1e-9)
          and np.all(np.abs(timed.qdd) <= lim.a_max * (1 + rel) + 1e-9))
    if len(timed.t) > 1:
        jerk = np.abs(np.diff(timed.qdd, axis=0)) / np.maximum(np.diff(timed.t), 1e-12)[:, None]
        ok = ok and np.all(jerk <= lim.j_max * (1 + rel) + 1e-6)
    return bool(ok)


def check_one_reference(robot: Robot, scene: StaticScene | None, trajectory: np.ndarray, q_start: np.ndarray,
                        config: FeasibilityConfig | None = None, *, q_path: np.ndarray | None = None
                        ) -> FeasibilityReport:
    """``ReferenceChecker(robot, scene, config).check(trajectory, q_start, q_path=q_path)`` (builds the geometry
    each call: keep a ``ReferenceChecker`` for many candidates)."""
    return ReferenceChecker(robot, scene, config).check(trajectory, q_start, q_path=q_path)


def compare_reports(fast, ref, *, margin: float, distance_atol: float = 1e-5, slack: float = SWEPT_SLACK_M
                    ) -> list[str]:
    """What differs between the batched checker's report ``fast`` and the reference's ``ref`` on the same joint
    path (empty when they agree). Both may be full reports (``check``) or path reports (``check_joint_path``).

    Reasons: every non-collision reason at the same first waypoint; a collision reason's first waypoint within
    ``collision_bounds`` (the checker may pass over a contact shallower than ``slack`` inside a segment, its
    resolution, and nothing else). Margins: the collision distance within ``distance_atol`` [m] (the checker
    certifies box distances in numpy, coal computes them); for full reports the joint-limit distance within
    1e-9 rad, the manipulability within 1e-6 relative, and the reference's Ruckig duration inside the checker's
    closed-form bounds (when it computed them).
    """
    full = isinstance(fast, FeasibilityReport)
    got = fast.reason_waypoints if full else fast.reason_samples
    want = ref.reason_waypoints if full else ref.reason_samples
    out = []
    for r in Reason:
        if r in _COLLISIONS:
            first, last = collision_bounds(ref, r, margin, slack)
            t = got.get(r, np.inf)
            if not first <= t <= last:
                out.append(f"{r.value} at {t} outside the reference's [{first}, {last}]")
        elif got.get(r) != want.get(r):
            out.append(f"{r.value} at {got.get(r)} != {want.get(r)}")
    a = fast.margins.collision_distance if full else fast.collision_distance
    b = ref.margins.collision_distance if full else ref.collision_distance
    if abs(a - b) > distance_atol:
        out.append(f"collision distance {a:.6f} != {b:.6f} m")
    if full:
        a, b = fast.margins, ref.margins
        if abs(a.joint_limit_distance - b.joint_limit_distance) > 1e-9:
            out.append(f"joint-limit distance {a.joint_limit_distance:.9f} != {b.joint_limit_distance:.9f} rad")
        if abs(a.manipulability - b.manipulability) > 1e-6 * max(abs(b.manipulability), 1e-3):
            out.append(f"manipulability {a.manipulability:.6g} != {b.manipulability:.6g}")
        lo, hi = fast.duration_bounds_s
        if ref.duration_s is not None and np.isfinite(lo) and not lo - 1e-9 <= ref.duration_s <= hi + 1e-9:
            out.append(f"Ruckig duration {ref.duration_s:.4f} s outside the checker's bounds [{lo:.4f}, {hi:.4f}] s")
    return out


def resolution_cases(fast, ref) -> bool:
    """The two agree up to the checker's resolution but not exactly (a shallow contact inside a segment)."""
    got = fast.reason_waypoints if isinstance(fast, FeasibilityReport) else fast.reason_samples
    want = ref.reason_waypoints if isinstance(fast, FeasibilityReport) else ref.reason_samples
    return any(got.get(r) != want.get(r) for r in _COLLISIONS)


def plan_violations(plan, q_start: np.ndarray, q_path: np.ndarray, reference: ReferenceChecker, limits: JointLimits,
                    dt: float, max_deviation_rad: float, rel: float = 1e-6) -> list[str]:
    """Everything wrong with a timed plan that should follow ``q_path (T, nq)`` from ``q_start``, checked from
    first principles (none of the executor's or the checker's code): one row per sample in each of its arrays,
    the samples ``dt`` apart; it starts at ``q_start``, ends at
    ``q_path[-1]`` (1e-6 rad), strays at most ``max_deviation_rad`` (2-norm) from the polyline
    ``q_start, q_path``; every sample lies within the URDF limits (``Q_LIMIT_TOL_RAD``) and at least the
    collision margin from the scene
    and from the robot itself (coal, every pair; 1e-5 m for the checker's numpy box distances); velocities,
    accelerations and jerks, as given and as the samples' difference quotients over ``dt``, within ``limits``
    (relative ``rel``). Empty when the plan is safe."""
    robot, cfg = reference.robot, reference.config
    q, out = plan.q, []
    lengths = {name: len(getattr(plan, name)) for name in ("t", "q", "qd", "qdd", "gripper")}
    if len(set(lengths.values())) != 1:  # one row per sample in every array, or the samples do not line up
        return [f"the plan's arrays have different lengths: {lengths}"]
    if np.abs(np.asarray(plan.t) - np.arange(len(q)) * dt).max() > 1e-9:
        out.append("the samples are not dt apart")
    if np.abs(q[0] - q_start).max() > 1e-12:
        out.append(f"starts {np.abs(q[0] - q_start).max():.3g} rad from q_start")
    if np.abs(q[-1] - q_path[-1]).max() > 1e-6:  # Ruckig ends a rest-to-rest segment within ~1e-8 rad
        out.append(f"ends {np.abs(q[-1] - q_path[-1]).max():.3g} rad from the path's last configuration")
    poly = np.vstack([q_start, q_path])
    a, ab = poly[:-1], np.diff(poly, axis=0)
    s = np.clip(np.einsum("kpj,pj->kp", q[:, None] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-18), 0.0, 1.0)
    deviation = np.linalg.norm(q[:, None] - (a[None] + s[..., None] * ab[None]), axis=-1).min(axis=1).max()
    if deviation > max_deviation_rad + 1e-6:
        out.append(f"strays {deviation:.4f} rad from the checked path (at most {max_deviation_rad})")
    if np.any(q < robot.q_lower - Q_LIMIT_TOL_RAD) or np.any(q > robot.q_upper + Q_LIMIT_TOL_RAD):
        out.append("a sample outside the position limits")
    for name, values, limit, atol in (
            ("velocity", np.abs(np.diff(q, axis=0)) / dt, limits.v_max, 1e-9),
            ("velocity", np.abs(plan.qd), limits.v_max, 1e-9),
            ("acceleration", np.abs(np.diff(plan.qd, axis=0)) / dt, limits.a_max, 1e-9),
            ("acceleration", np.abs(plan.qdd), limits.a_max, 1e-9),
            ("jerk", np.abs(np.diff(plan.qdd, axis=0)) / dt, limits.j_max, 1e-6)):
        if np.any(values > limit * (1 + rel) + atol):
            out.append(f"{name} {(values / limit).max():.4f} x its limit")
    closest = min(min(float(d.min(initial=np.inf)) for d in reference.distances(qk)) for qk in q)
    if closest < cfg.collision_margin_m - 1e-5:
        out.append(f"a sample {1e3 * closest:.2f} mm from the scene or the robot (margin "
                   f"{1e3 * cfg.collision_margin_m} mm)")
    return out
