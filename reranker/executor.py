"""Execute a planned end-effector trajectory: Pinocchio IK, Ruckig timing, joint targets to the env.

``plan`` turns a (T, 8) trajectory into a timed joint trajectory sampled at the control period:

1. IK along the waypoints, warm-started from the start configuration (``reranker.ik``);
2. the waypoints are cut into *runs* of constant gripper command; each run's joint path is
   time-parameterised by Ruckig from rest to rest within the robot's velocity, acceleration and
   jerk limits (``reranker.timing``, state-to-state calls only);
3. between runs the gripper moves at rest: the arm holds while the command ramps linearly, for
   ``gripper_time`` seconds per full stroke (each Panda finger travels 0.04 m at up to 0.1 m/s, 0.4 s:
   ``GRIPPER_TIME`` = 0.5 s).

A plan is only returned when every sample keeps the limits it was timed for (``check_plan_limits``:
positions within the URDF limits, velocities, accelerations and jerks within the scaled limits, both as
Ruckig reports them and as the samples' finite differences show them); otherwise ``plan`` refuses it
(``TIMING_FAILED``), as it refuses a failed Ruckig call.

``execute`` feeds the samples to a ``TabletopEnv`` (one ``mujoco.rollout`` call), lets the scene
settle, and returns an ``ExecutionReport`` with the joint trajectory, its duration [s], the maximum
tracking error, the IK residuals, whether every sample respects the limits, and the task outcome.
A trajectory whose IK or timing fails is never sent to the environment; one the arm cannot follow
(the TCP more than ``max_tracking_error_m`` from its command: it is pushing against something) is
stopped where it is, as a real arm's protective stop would, and fails with ``"blocked"``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum, IntEnum

import numpy as np

from reranker.errors import InvalidInputError
from reranker.ik import IKConfig, solve_path_ik
from reranker.robots import Q_LIMIT_TOL_RAD, Robot, load_robot
from reranker.timing import LIMIT_TOL, JointLimits, TimingResult, time_parameterize
from reranker.trajectory import GRIPPER, validate_trajectory

GRIPPER_TIME = 0.5  # [s] for a full open-close stroke
SETTLE_TIME = 0.5  # [s] held after the last sample, so released objects come to rest
GRIPPER_EVENT = 1e-3  # a gripper change larger than this between waypoints starts a gripper interval
PLAN_START_TOL_RAD = 1e-6  # a given plan must start this close to the robot's joint positions [rad]


class ExecStatus(str, Enum):
    EXECUTED = "executed"
    IK_FAILED = "ik_failed"
    TIMING_FAILED = "timing_failed"


@dataclass(frozen=True)
class ExecutorConfig:
    control_dt: float = 0.02  # [s] must equal the env's control period
    gripper_time: float = GRIPPER_TIME
    settle_time: float = SETTLE_TIME
    max_duration: float = 30.0  # [s] a plan longer than this is refused
    # Fractions of the robot's velocity / acceleration / jerk limits used for timing (MoveIt's
    # "scaling factors"): full acceleration makes the PD servos dip ~1 cm at the end of fast descents, and
    # the servos overshoot a commanded cruise velocity by up to 13% (joint 7, measured in MuJoCo after every
    # control step: benchmarks/results/plan_safety.md), so a plan at the full velocity limit drove joint 7 10%
    # past it; at 0.85 the measured velocities stay below 96% of the limits in free motion.
    velocity_scale: float = 0.85
    acceleration_scale: float = 0.5
    jerk_scale: float = 0.5
    # Largest distance [rad] (2-norm) of a timed sample from the joint-linear path it times (Ruckig blends
    # the corners); 0: rest at every waypoint, exactly on the path. ``Reranker.select`` checks the timed
    # samples for collisions and retimes with 0 where the blended corners fail.
    max_deviation_rad: float = 0.02
    # Solve every waypoint sequentially from the previous one (stride 1): the executor runs one path and
    # wants the most continuous joint path; the batched checker may use larger strides for speed. A path
    # is refused at its first unreachable waypoint, so the IK stops there (early_exit).
    ik: IKConfig = field(default_factory=lambda: IKConfig(keyframe_stride=1, early_exit=True))
    # Protective stop, like the Franka controller's reflexes: when the measured TCP lags the commanded one
    # by more than this, the arm is pushing against something (a plan driving the hand into the table
    # with a grasped object under it, for instance); the motion stops there and the execution fails
    # with "blocked". Free-space tracking error stays below 5 mm (benchmarks/results/expert.md). None: off.
    max_tracking_error_m: float | None = 0.03

    def __post_init__(self):
        for name in ("control_dt", "gripper_time", "max_duration"):
            if not getattr(self, name) > 0:
                raise InvalidInputError(f"ExecutorConfig.{name} must be > 0; got {getattr(self, name)}")
        for name in ("velocity_scale", "acceleration_scale", "jerk_scale"):
            if not 0 < getattr(self, name) <= 1:
                raise InvalidInputError(f"ExecutorConfig.{name} must be in (0, 1]; got {getattr(self, name)}")
        if self.settle_time < 0 or self.max_deviation_rad < 0:
            raise InvalidInputError(f"ExecutorConfig.settle_time and max_deviation_rad must be >= 0; got "
                                    f"{self.settle_time}, {self.max_deviation_rad}")
        if self.max_tracking_error_m is not None and not self.max_tracking_error_m > 0:
            raise InvalidInputError("ExecutorConfig.max_tracking_error_m must be > 0 or None; got "
                                    f"{self.max_tracking_error_m}")


@dataclass
class JointPlan:
    """A timed joint trajectory sampled every ``dt``: ``t`` (K,) [s], ``q`` (K, nq) [rad], ``qd`` [rad/s] and
    ``qdd`` [rad/s^2] (K, nq) as Ruckig gives them, ``gripper`` (K,) in [0, 1]; ``limits_ok``: it passed
    ``check_plan_limits`` (always, for a plan ``Executor.plan`` returns)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    gripper: np.ndarray
    duration: float
    limits_ok: bool


class PlanLimit(IntEnum):
    """The first limit a timed plan breaks (``check_plan_limits``)."""

    OK = 0
    POSITION = 1  # a sample outside the URDF position limits (+- Q_LIMIT_TOL_RAD)
    VELOCITY = 2
    ACCELERATION = 3
    JERK = 4


@dataclass(frozen=True)
class LimitCheck:
    """``check_plan_limits``' verdict: the broken limit, where (sample, joint), the value and the limit
    [rad, rad/s, rad/s^2 or rad/s^3]."""

    status: PlanLimit
    sample: int | None = None
    joint: int | None = None
    value: float = float("nan")
    limit: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == PlanLimit.OK

    def message(self) -> str:
        unit = {PlanLimit.POSITION: "rad", PlanLimit.VELOCITY: "rad/s", PlanLimit.ACCELERATION: "rad/s^2",
                PlanLimit.JERK: "rad/s^3"}.get(self.status, "")
        return (f"timed plan breaks the {self.status.name.lower()} limit of joint {self.joint} at sample "
                f"{self.sample}: {self.value:.6g} {unit} (limit {self.limit:.6g} {unit})") if not self.ok else "ok"


def check_plan_limits(plan: JointPlan, robot: Robot, limits: JointLimits, dt: float) -> LimitCheck:
    """Does every sample of ``plan`` keep the limits? The first break, in the order position, velocity,
    acceleration, jerk.

    position: ``q_lower - tol <= q <= q_upper + tol`` (``tol = Q_LIMIT_TOL_RAD``: the start may lie that far out);
    velocity: ``|qd| <= v`` and ``|q[k+1] - q[k]| / dt <= v``; acceleration: ``|qdd| <= a`` and
    ``|qd[k+1] - qd[k]| / dt <= a``; jerk: ``|qdd[k+1] - qdd[k]| / dt <= j``, with ``v, a, j`` from ``limits``
    (relative tolerance ``LIMIT_TOL``). A difference quotient over a sample interval is at most the largest
    derivative inside it (mean-value theorem), so the quotients check the motion between the samples too,
    independently of what Ruckig reports.
    """
    q, qd, qdd = plan.q, plan.qd, plan.qdd
    lo, hi = robot.q_lower - Q_LIMIT_TOL_RAD, robot.q_upper + Q_LIMIT_TOL_RAD
    out = (q < lo) | (q > hi)
    if out.any():
        k, j = (int(x) for x in np.argwhere(out)[0])
        return LimitCheck(PlanLimit.POSITION, k, j, float(q[k, j]), float(lo[j] if q[k, j] < lo[j] else hi[j]))
    tol = 1.0 + LIMIT_TOL
    checks = ((PlanLimit.VELOCITY, limits.v_max, (np.abs(qd), np.abs(np.diff(q, axis=0)) / dt), 1e-9),
              (PlanLimit.ACCELERATION, limits.a_max, (np.abs(qdd), np.abs(np.diff(qd, axis=0)) / dt), 1e-9),
              (PlanLimit.JERK, limits.j_max, (np.abs(np.diff(qdd, axis=0)) / dt,), 1e-6))
    for status, lim, values, atol in checks:
        for v in values:
            bad = v > lim * tol + atol
            if bad.any():
                k, j = (int(x) for x in np.argwhere(bad)[0])
                return LimitCheck(status, k, j, float(v[k, j]), float(lim[j]))
    return LimitCheck(PlanLimit.OK)


@dataclass
class ExecutionReport:
    status: ExecStatus
    ik_pos_residual: np.ndarray  # (T,) [m]
    ik_rot_residual: np.ndarray  # (T,) [rad]
    plan: JointPlan | None = None
    duration: float = 0.0  # [s] of the timed trajectory, settle time excluded
    max_tracking_error: float = float("nan")  # [rad] max over samples and joints of |q_cmd - q|
    max_tracking_error_ee: float = float("nan")  # [m] TCP position error at the same samples
    limits_ok: bool = False
    success: bool = False
    failure_reason: str = ""
    message: str = ""
    timings: dict[str, float] = field(default_factory=dict)  # [s] per stage
    frames: list[np.ndarray] = field(default_factory=list)  # (H, W, 3) uint8 renders, when recording


class Executor:
    """Plans and executes (T, 8) end-effector trajectories on a robot (the Panda by default)."""

    def __init__(self, robot: Robot | str = "panda", config: ExecutorConfig = ExecutorConfig()):
        self.robot = load_robot(robot)
        self.config = config
        self.limits = JointLimits(self.robot.v_max * config.velocity_scale,
                                  self.robot.a_max * config.acceleration_scale,
                                  self.robot.j_max * config.jerk_scale)

    def plan(self, trajectory: np.ndarray, q_start: np.ndarray, *, q_path: np.ndarray | None = None,
             max_deviation_rad: float | None = None) -> tuple[JointPlan | None, ExecutionReport]:
        """IK + timing of ``trajectory`` from ``q_start``; the plan is ``None`` when either fails or the timed
        samples break a limit (``check_plan_limits``; the report says which).

        ``q_path`` (T, nq): a joint path already solved and verified for this trajectory (the
        feasibility checker's ``FeasibilityReport.q_path``); it is timed as is, so the robot crosses
        exactly the configurations that were checked, and strays at most ``max_deviation_rad`` [rad] from
        the straight segments between them (default ``ExecutorConfig.max_deviation_rad``; 0: not at all).

        Raises:
            InvalidTrajectoryError: a bad trajectory; InvalidInputError: ``q_start`` not a finite (nq,) vector
            within the position limits (``Robot.validate_q_start``), a bad ``q_path``.
        """
        x = validate_trajectory(trajectory)
        cfg = self.config
        q0 = self.robot.validate_q_start(q_start)
        max_dev = cfg.max_deviation_rad if max_deviation_rad is None else float(max_deviation_rad)
        t0 = time.perf_counter()
        if q_path is None:
            ik = solve_path_ik(self.robot, x, q0, config=cfg.ik)
            report = ExecutionReport(ExecStatus.EXECUTED, ik.pos_err, ik.rot_err)
            if not (ik.converged and ik.jump_ok):
                report.status = ExecStatus.IK_FAILED
                t_bad = ik.first_failure
                report.message = (f"IK did not converge at waypoint {t_bad} (error {ik.pos_err[t_bad]:.4f} m, "
                                  f"{ik.rot_err[t_bad]:.4f} rad)" if t_bad is not None else
                                  f"IK branch flip: joint jump {ik.max_joint_jump:.3f} rad at waypoint {ik.jump_index}")
                report.timings["ik"] = time.perf_counter() - t0
                return None, report
            q_ik = ik.q
        else:
            q_ik = np.asarray(q_path, dtype=np.float64)
            if q_ik.shape != (len(x), self.robot.nq) or not np.isfinite(q_ik).all():
                raise InvalidInputError(f"q_path must be finite with shape (T, nq) = {(len(x), self.robot.nq)}; "
                                 f"got {q_ik.shape}")
            unknown = np.full(len(x), np.nan)  # residuals are the checker's (FeasibilityReport.ik_pos_err)
            report = ExecutionReport(ExecStatus.EXECUTED, unknown, unknown.copy())
        t1 = time.perf_counter()
        report.timings["ik"] = t1 - t0
        # The timed path starts at q_start (where the robot is), then crosses every IK solution.
        q_path = np.vstack([q0, q_ik])  # (T + 1, nq)
        g = np.concatenate([x[:1, GRIPPER], x[:, GRIPPER]])  # (T + 1,)
        dt = cfg.control_dt
        nq = q_path.shape[1]
        # the timed pieces, (K_i, nq) [rad, rad/s, rad/s^2] and (K_i,) gripper, concatenated at the end
        qs: list[np.ndarray] = [q_path[:1]]
        qds: list[np.ndarray] = [np.zeros((1, nq))]
        qdds: list[np.ndarray] = [np.zeros((1, nq))]
        gs: list[np.ndarray] = [g[:1]]
        i = 0
        T = len(q_path)
        while i < T - 1:
            if abs(g[i + 1] - g[i]) > GRIPPER_EVENT:  # gripper interval: move (if at all), then hold
                seg = time_parameterize(q_path[i: i + 2], self.limits, dt=dt, max_deviation_rad=max_dev)
                if seg.result != TimingResult.OK:
                    report.status, report.message = ExecStatus.TIMING_FAILED, f"Ruckig: {seg.result.name}"
                    return None, report
                n_hold = int(np.ceil(abs(g[i + 1] - g[i]) * cfg.gripper_time / dt))
                still = np.zeros((n_hold, nq))
                qs.append(np.concatenate([seg.q[1:], np.repeat(seg.q[-1:], n_hold, axis=0)]))
                qds.append(np.concatenate([seg.qd[1:], still]))
                qdds.append(np.concatenate([seg.qdd[1:], still]))
                gs.append(np.linspace(g[i], g[i + 1], len(qs[-1]) + 1)[1:])
                i += 1
                continue
            j = i + 1
            while j < T - 1 and abs(g[j + 1] - g[j]) <= GRIPPER_EVENT:
                j += 1
            seg = time_parameterize(q_path[i: j + 1], self.limits, dt=dt, max_deviation_rad=max_dev)
            if seg.result != TimingResult.OK:
                report.status, report.message = ExecStatus.TIMING_FAILED, f"Ruckig: {seg.result.name}"
                return None, report
            qs.append(seg.q[1:])
            qds.append(seg.qd[1:])
            qdds.append(seg.qdd[1:])
            gs.append(np.full(len(seg.q) - 1, g[j]))
            i = j
        q = np.concatenate(qs)
        plan = JointPlan(t=np.arange(len(q)) * dt, q=q, qd=np.concatenate(qds), qdd=np.concatenate(qdds),
                         gripper=np.concatenate(gs), duration=(len(q) - 1) * dt, limits_ok=False)
        report.timings["timing"] = time.perf_counter() - t1
        if plan.duration > cfg.max_duration:
            report.status = ExecStatus.TIMING_FAILED
            report.message = f"timed trajectory lasts {plan.duration:.2f} s > max_duration {cfg.max_duration} s"
            return None, report
        # the limits it was timed for, from the robot and the scales (not from self.limits)
        scaled = JointLimits(self.robot.v_max * cfg.velocity_scale, self.robot.a_max * cfg.acceleration_scale,
                             self.robot.j_max * cfg.jerk_scale)
        verdict = check_plan_limits(plan, self.robot, scaled, dt)
        if not verdict.ok:
            report.status, report.message = ExecStatus.TIMING_FAILED, verdict.message()
            return None, report
        plan.limits_ok = True
        report.plan, report.duration, report.limits_ok = plan, plan.duration, plan.limits_ok
        return plan, report

    def configured_limits(self) -> JointLimits:
        """The limits a plan is checked against: the robot's, times the config's scales (recomputed, so a changed
        ``self.limits`` is caught, not trusted)."""
        cfg = self.config
        return JointLimits(self.robot.v_max * cfg.velocity_scale, self.robot.a_max * cfg.acceleration_scale,
                           self.robot.j_max * cfg.jerk_scale)

    def plan_joint_path(self, q_path: np.ndarray, gripper: float) -> tuple[JointPlan | None, str]:
        """A joint path ``(K >= 2, nq)`` [rad] timed from rest to rest at every vertex, exactly on the straight
        joint-space segments between them (``time_parameterize(..., max_deviation_rad=0)``), with the gripper
        held at ``gripper`` throughout: (the plan, "") or (None, why). The plan keeps every limit
        (``check_plan_limits``) or is refused; it is not checked for collisions (``Reranker.plan_retreat`` does).

        Raises:
            InvalidInputError: ``q_path`` not a finite (K >= 2, nq) array, ``gripper`` not in [0, 1].
        """
        Q = np.asarray(q_path, dtype=np.float64)
        if Q.ndim != 2 or len(Q) < 2 or Q.shape[1] != self.robot.nq or not np.isfinite(Q).all():
            raise InvalidInputError(f"q_path must be a finite (K >= 2, {self.robot.nq}) array [rad]; got shape "
                                    f"{Q.shape}")
        if not 0.0 <= gripper <= 1.0:
            raise InvalidInputError(f"gripper must be a command in [0, 1] (0 open, 1 closed); got {gripper!r}")
        keep = np.r_[True, np.abs(np.diff(Q, axis=0)).max(axis=1) > 1e-9]  # repeated vertices add nothing
        Q = Q[keep]
        dt = self.config.control_dt
        if len(Q) < 2:  # already there: one sample, at rest
            zero = np.zeros((1, self.robot.nq))
            plan = JointPlan(np.zeros(1), Q[:1].copy(), zero, zero.copy(), np.full(1, float(gripper)), 0.0, True)
            return plan, ""
        seg = time_parameterize(Q, self.limits, dt=dt, max_deviation_rad=0.0)
        if seg.result != TimingResult.OK:
            return None, f"Ruckig: {seg.result.name}"
        plan = JointPlan(t=np.arange(len(seg.q)) * dt, q=seg.q, qd=seg.qd, qdd=seg.qdd,
                         gripper=np.full(len(seg.q), float(gripper)), duration=(len(seg.q) - 1) * dt,
                         limits_ok=False)
        if plan.duration > self.config.max_duration:
            return None, f"timed path lasts {plan.duration:.2f} s > max_duration {self.config.max_duration} s"
        verdict = check_plan_limits(plan, self.robot, self.configured_limits(), dt)
        if not verdict.ok:
            return None, verdict.message()
        plan.limits_ok = True
        return plan, ""

    def execute(self, env, trajectory: np.ndarray, *, record_every: int = 0, q_path: np.ndarray | None = None,
                plan: JointPlan | None = None) -> ExecutionReport:
        """Plan ``trajectory`` from the env's current joint positions and run it.

        ``q_path``: see ``plan``. ``plan``: run this timed plan instead of planning (``SelectionResult.plan``: the
        plan ``Reranker.select`` checked); it must start where the robot is (within ``PLAN_START_TOL_RAD``), and
        its limits are checked again. ``record_every`` > 0 renders ``env.render()`` every that many control
        steps into ``report.frames`` (for videos); 0 renders nothing, which is several times faster.
        """
        env = env.unwrapped
        if abs(env.control_dt - self.config.control_dt) > 1e-12:
            raise InvalidInputError(f"executor control_dt {self.config.control_dt} s != env control_dt "
                                    f"{env.control_dt} s")
        if plan is None:
            plan, report = self.plan(trajectory, env.joint_positions(), q_path=q_path)
        else:
            report = self._given_plan(plan, trajectory, env.joint_positions())
        if plan is None:  # never sent to the robot
            report.success, report.failure_reason = False, "infeasible"
            return report
        t0 = time.perf_counter()
        n_settle = int(round(self.config.settle_time / self.config.control_dt))
        steps = len(plan.q) - 1
        limit = self.config.max_tracking_error_m
        # The plan's samples, then its last sample held while the scene settles.
        actions = np.column_stack([plan.q, plan.gripper])[np.minimum(np.arange(1, steps + 1 + n_settle), steps)]
        kin = self.robot.kinematics
        errors = []  # (joint [rad], TCP [m]) tracking errors of the plan samples run so far

        def protective_stop(q_meas: np.ndarray, start: int) -> int | None:
            """Tracking errors of the plan samples among ``q_meas`` (control steps ``start`` on; the settle
            phase is not checked); the index of the first sample over the limit, where the arm stops."""
            n = min(len(q_meas), steps - start)
            if n <= 0:
                return None
            q_cmd = plan.q[1 + start: 1 + start + n]
            err_joint = np.abs(q_meas[:n] - q_cmd).max(axis=1)
            # TCPs by batched forward kinematics (equal to Pinocchio's and MuJoCo's to 1e-6 m)
            tcp = kin.ee_transform(kin.transforms(np.vstack([q_meas[:n], q_cmd])))[:, 3]  # (3, 2 n)
            err_tcp = np.linalg.norm(tcp[:, :n] - tcp[:, n:], axis=0)
            over = np.flatnonzero(err_tcp > limit) if limit is not None else np.zeros(0, dtype=np.intp)
            k = int(over[0]) if len(over) else None
            errors.append((err_joint[: None if k is None else k + 1], err_tcp[: None if k is None else k + 1]))
            return k

        # The motion stops at the first sample over the limit (the env keeps the state reached there, without
        # simulating the plan twice) and the arm holds where it is while the scene settles.
        q_meas, k = self._run(env, actions, record_every, report, protective_stop)
        blocked = k is not None
        if k is not None and limit is not None:  # protective_stop stops only where a limit is set
            e = errors[-1][1][-1]
            report.message = (f"protective stop at sample {k + 1}/{steps}: TCP {1e3 * e:.0f} mm from its "
                              f"command (limit {1e3 * limit:.0f} mm)")
            hold = np.tile(np.append(q_meas[k], actions[k, 7]), (n_settle, 1))
            if len(hold):
                self._run(env, hold, record_every, report)
        err_joint = np.concatenate([e[0] for e in errors]) if errors else np.zeros(0)
        err_tcp = np.concatenate([e[1] for e in errors]) if errors else np.zeros(0)
        err_q, err_p = float(err_joint.max(initial=0.0)), float(err_tcp.max(initial=0.0))
        report.timings["execution"] = time.perf_counter() - t0
        out = env.outcome()
        report.max_tracking_error, report.max_tracking_error_ee = err_q, err_p
        report.success, report.failure_reason = out.success, out.failure_reason.value
        if blocked:
            report.success, report.failure_reason = False, "blocked"
        return report

    def _given_plan(self, plan: JointPlan, trajectory: np.ndarray, q_now: np.ndarray) -> ExecutionReport:
        """The report of executing an already timed ``plan`` from ``q_now``; refuse one that starts elsewhere or
        breaks a limit (``InvalidInputError``: the caller handed the robot something it did not plan)."""
        x = validate_trajectory(trajectory)
        cfg = self.config
        gap = float(np.abs(np.asarray(plan.q[0]) - q_now).max())
        if gap > PLAN_START_TOL_RAD:
            raise InvalidInputError(f"plan starts {gap:.3g} rad from the robot's joint positions (at most "
                                    f"{PLAN_START_TOL_RAD} rad): plan from env.joint_positions()")
        scaled = JointLimits(self.robot.v_max * cfg.velocity_scale, self.robot.a_max * cfg.acceleration_scale,
                             self.robot.j_max * cfg.jerk_scale)
        verdict = check_plan_limits(plan, self.robot, scaled, cfg.control_dt)
        if not verdict.ok:
            raise InvalidInputError(f"refusing to execute the given plan: {verdict.message()}")
        unknown = np.full(len(x), np.nan)
        report = ExecutionReport(ExecStatus.EXECUTED, unknown, unknown.copy(), plan=plan, duration=plan.duration,
                                 limits_ok=True)
        report.timings["ik"] = report.timings["timing"] = 0.0
        return report

    @staticmethod
    def _run(env, actions: np.ndarray, record_every: int, report: ExecutionReport,
             stop: Callable[[np.ndarray, int], int | None] | None = None) -> tuple[np.ndarray, int | None]:
        """Send ``actions`` (K, 8) to ``env`` (in chunks of ``record_every`` with a frame after each when
        recording). ``stop(q, start)`` sees the measured joint positions of the control steps from ``start``
        on and may end the motion at one of them (``TabletopEnv.apply_actions``). Returns the measured joint
        positions after every control step run, and the index of the step it stopped at (or None)."""
        chunk = record_every or len(actions)
        q = []
        for i in range(0, len(actions), chunk):
            part = actions[i: i + chunk]
            stopped: list[int] = []  # where ``stop`` ended this chunk (its last step included: not row counts)

            def chunk_stop(qm: np.ndarray, i: int = i, stopped: list[int] = stopped) -> int | None:
                k = stop(qm, i) if stop is not None else None
                if k is not None:
                    stopped.append(k)
                return k

            q.append(env.apply_actions(part, stop=None if stop is None else chunk_stop))
            if record_every and (len(part) == record_every or stopped):
                report.frames.append(env.render())
            if stopped:
                return np.concatenate(q), i + stopped[0]
        return np.concatenate(q), None
