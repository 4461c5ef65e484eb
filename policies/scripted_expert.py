"""A scripted expert with privileged simulator state: a full planned trajectory for every task family.

The plan is a list of keyframes (TCP position [m] in the base frame, yaw [rad] of a top-down
grasp, gripper command) joined by straight Cartesian segments, sampled densely enough
(``spacing``) that the joint-space path between waypoints stays on the line. Gripper changes
happen at rest, over ``GRIPPER_WAYPOINTS`` waypoints (the executor gives them time).

Phases: approach above the object, descend, close, lift, transport, descend, release,
retreat (``pick_place``, ``move_near``); approach, descend, close, lift and hold (``pick_up``);
close, approach behind the object, descend to table level, push through, retreat (``push``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.tabletop import tasks
from envs.tabletop.catalogue import Category, Shape
from envs.tabletop.env import WORKSPACE_X, WORKSPACE_Y, TabletopEnv
from reranker.ik import IKConfig, solve_path_ik
from reranker.robots import load_robot
from reranker.trajectory import EETrajectory

APPROACH_HEIGHT = 0.12  # [m] above the grasp point
CARRY_HEIGHT = 0.20  # [m] TCP height while transporting
MIN_GRASP_Z = 0.018  # [m] lowest TCP height: the fingertip pads end 9.5 mm below the TCP
RELEASE_CLEARANCE = 0.015  # [m] drop height above the resting height
PUSH_Z = 0.025  # [m] TCP height while pushing: the pads end 15 mm above the table
PUSH_BACKOFF = 0.045  # [m] gap between the closed fingers and the object before pushing
PUSH_TRAVEL = 0.11  # [m] object displacement the push aims at
NEAR_GAP = 0.035  # [m] footprint gap the expert aims at for move_near (the predicate allows 0.06)
GRIPPER_WAYPOINTS = 4  # waypoints over which the gripper opens or closes, at rest
SPACING = 0.03  # [m] maximum Cartesian distance between consecutive waypoints
TALL = 0.04  # [m] objects with a larger half-height reach the hand when it releases next to them
YAW_SPACING = 0.15  # [rad] maximum hand rotation between consecutive waypoints
FINGER_DEPTH = 0.03  # [m] the pads' centre sits at most this far below an object's top


@dataclass(frozen=True)
class Keyframe:
    p: np.ndarray  # (3,) [m]
    yaw: float  # [rad] rotation about the base z axis of the top-down hand frame
    gripper: float  # 0 open, 1 closed


def topdown_quat(yaw: float) -> np.ndarray:
    """Quaternion (qx, qy, qz, qw) of R = Rz(yaw) Rx(pi): the hand's z axis points down."""
    # Rz(yaw) = (0, 0, sin(yaw/2), cos(yaw/2)); Rx(pi) = (1, 0, 0, 0); product (x, y, z, w):
    c, s = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array([c, s, 0.0, 0.0])


def yaw_of_topdown(R_base_ee: np.ndarray) -> float:
    """Inverse of ``topdown_quat`` for a rotation matrix whose z axis points (roughly) down."""
    return float(np.arctan2(R_base_ee[1, 0], R_base_ee[0, 0]))


def _wrap_near(angle: float, ref: float, period: float) -> float:
    """The angle ``angle + k * period`` closest to ``ref``."""
    return float(angle + period * np.round((ref - angle) / period))


def densify(keyframes: list[Keyframe], spacing: float = SPACING) -> np.ndarray:
    """Sample the keyframe polyline into a (T, 8) trajectory; gripper changes get dwell waypoints."""
    rows = [_row(keyframes[0])]
    for a, b in zip(keyframes[:-1], keyframes[1:], strict=True):
        if abs(b.gripper - a.gripper) > 1e-9:
            for k in range(1, GRIPPER_WAYPOINTS + 1):
                g = a.gripper + (b.gripper - a.gripper) * k / GRIPPER_WAYPOINTS
                rows.append(_row(Keyframe(a.p, a.yaw, g)))
            a = Keyframe(a.p, a.yaw, b.gripper)
        n = max(1, int(np.ceil(np.linalg.norm(b.p - a.p) / spacing)), int(np.ceil(abs(b.yaw - a.yaw) / YAW_SPACING)))
        for k in range(1, n + 1):
            s = k / n
            rows.append(_row(Keyframe(a.p + s * (b.p - a.p), a.yaw + s * (b.yaw - a.yaw), b.gripper)))
    return np.stack(rows)


def _row(k: Keyframe) -> np.ndarray:
    return np.concatenate([k.p, topdown_quat(k.yaw), [k.gripper]])


class ScriptedExpert:
    """Plans a trajectory that accomplishes ``env``'s current task, from privileged state."""

    def __init__(self, spacing: float = SPACING, robot: str = "panda"):
        self.spacing = spacing
        self.robot = load_robot(robot)
        # The feasibility checker's IK (keyframes every 8 waypoints, the rest in one batch): the plan is
        # accepted when the path the checker would verify is clean; early exit refuses a yaw at its first
        # unreachable keyframe.
        self.ik_config = IKConfig(early_exit=True)

    def _yaw_options(self, env) -> list[float]:
        task = env.current_task
        X = env.objects[task.target]
        pX = env.data.xpos[env._obj_body[X.spec.name]].copy()
        yaw0 = yaw_of_topdown(env.data.body("panda_hand_tcp").xmat.reshape(3, 3))
        if task.family == "push":  # the paddle faces the push either way round
            u = tasks.DIRECTIONS[task.direction]
            y = _wrap_near(float(np.arctan2(u[1], u[0])), yaw0, np.pi)
            return [y, y - np.pi, y + np.pi]
        return self._grasp_yaws(env, task, X, pX, yaw0)

    def plan(self, env: TabletopEnv) -> EETrajectory:
        """The plan for the current task; grasp yaws are tried best-first until the IK path is clean."""
        env = env.unwrapped
        q_now = env.joint_positions()
        first = None
        for yaw in self._yaw_options(env):
            traj = self._plan_with_yaw(env, yaw)
            ik = solve_path_ik(self.robot, traj.data, q_now, config=self.ik_config)
            if ik.converged and ik.jump_ok:
                return traj
            first = first or traj
        return first

    def _plan_with_yaw(self, env, yaw_grasp: float) -> EETrajectory:
        task = env.current_task
        start = env.data.body("panda_hand_tcp")
        p0 = start.xpos.copy()
        yaw0 = yaw_of_topdown(start.xmat.reshape(3, 3))
        g0 = float(np.clip(round(env.gripper_closedness()), 0, 1))
        X = env.objects[task.target]
        pX = env.data.xpos[env._obj_body[X.spec.name]].copy()
        carry = self._carry_height(env, X, pX)
        frames = [Keyframe(p0, yaw0, g0)]
        if task.family == "push":
            frames += self._push(env, task, X, pX, yaw_grasp)
        else:
            frames += self._pick(pX, X, yaw_grasp, carry)
            if task.family == "pick_up":
                lift = pX + [0, 0, tasks.LIFT_HEIGHT + 0.07]
                frames += [Keyframe(lift, yaw_grasp, 1.0)]
            else:
                goal = self._place_point(env, task, X, pX)
                frames += [
                    Keyframe(np.array([*goal[:2], carry]), yaw_grasp, 1.0),
                    Keyframe(goal, yaw_grasp, 1.0),
                    Keyframe(goal, yaw_grasp, 0.0),
                    Keyframe(goal + [0, 0, APPROACH_HEIGHT], yaw_grasp, 0.0),
                ]
        return EETrajectory(densify(frames, self.spacing))

    # ------------------------------------------------------------------ pieces
    @staticmethod
    def _grasp_yaws(env, task, X, pX, yaw0: float) -> list[float]:
        """Yaws of the grasp, best first: square to a block's faces, and turning the hand (0.2 m wide along its
        finger axis) away from neighbouring objects; ties go to the smallest wrist rotation."""
        if X.spec.shape is Shape.BOX:
            quat = env.data.xquat[env._obj_body[X.spec.name]]  # (w, x, y, z)
            base = _wrap_near(2 * np.arctan2(quat[3], quat[0]), yaw0, np.pi / 2)
            options = [base, base + np.pi / 2, base - np.pi / 2]
        else:
            options = [yaw0 + a for a in np.linspace(-np.pi / 3, np.pi / 3, 7)]  # keeps joint 7 off its limits
        others = [o for k, o in enumerate(env.objects) if k != task.target]

        def clearance(yaw: float) -> float:
            axis = np.array([-np.sin(yaw), np.cos(yaw)])  # the hand's y axis (Rz(yaw) Rx(pi) e_y = -this)
            a, b = pX[:2] - tasks.HAND_HALF_WIDTH * axis, pX[:2] + tasks.HAND_HALF_WIDTH * axis
            return min((tasks._segment_distance(o.init_pos[:2], a, b) - o.spec.footprint_radius for o in others),
                       default=np.inf)

        return sorted(options, key=lambda y: (-min(clearance(y), 0.03), abs(y - yaw0)))

    @staticmethod
    def _carry_height(env, X, pX) -> float:
        """TCP height for transport: the carried object's bottom clears the tallest object by 5 cm."""
        grasp_above_bottom = ScriptedExpert._grasp_z(X, pX) - (pX[2] - X.spec.half_height)
        tallest = max(2 * o.spec.half_height for o in env.objects)
        return max(CARRY_HEIGHT, grasp_above_bottom + tallest + 0.05)

    @staticmethod
    def _grasp_z(X, pX) -> float:
        """TCP height of a grasp: the object's centre, but no deeper than ``FINGER_DEPTH`` below its top
        (the hand itself would hit a tall object) and no lower than ``MIN_GRASP_Z``."""
        top = pX[2] + X.spec.half_height
        return max(MIN_GRASP_Z, pX[2], top - FINGER_DEPTH)

    def _pick(self, pX, X, yaw, carry: float) -> list[Keyframe]:
        grasp = np.array([pX[0], pX[1], self._grasp_z(X, pX)])
        above = grasp + [0, 0, APPROACH_HEIGHT]
        return [
            Keyframe(above, yaw, 0.0),
            Keyframe(grasp, yaw, 0.0),
            Keyframe(grasp, yaw, 1.0),
            Keyframe(np.array([grasp[0], grasp[1], carry]), yaw, 1.0),
        ]

    def _place_point(self, env, task, X, pX) -> np.ndarray:
        Y = env.objects[task.reference]
        pY = env.data.xpos[env._obj_body[Y.spec.name]].copy()
        grasp_offset = self._grasp_z(X, pX) - pX[2]  # the TCP sits this far above X's centre
        if task.family == "pick_place":
            floor_top = pY[2] - Y.spec.half_height + (0.008 if Y.spec.shape is not Shape.PLATE else 2
                                                      * Y.spec.half_height)
            z = floor_top + X.spec.half_height + RELEASE_CLEARANCE + grasp_offset
            return np.array([pY[0], pY[1], z])
        # move_near: the free spot around Y, closest to X's start, at a footprint gap of NEAR_GAP.
        r = X.spec.footprint_radius + Y.spec.footprint_radius + NEAR_GAP
        others = [o for k, o in enumerate(env.objects) if k not in (task.target, task.reference)]
        best, best_d = None, np.inf
        for a in np.linspace(-np.pi, np.pi, 24, endpoint=False):
            q = pY[:2] + r * np.array([np.cos(a), np.sin(a)])
            if not (WORKSPACE_X[0] <= q[0] <= WORKSPACE_X[1] and WORKSPACE_Y[0] <= q[1] <= WORKSPACE_Y[1]):
                continue
            if any(np.linalg.norm(q - o.init_pos[:2]) < o.spec.footprint_radius + (
                    tasks.HAND_HALF_WIDTH if o.spec.half_height > TALL else X.spec.footprint_radius + 0.02)
                   for o in others):
                continue
            dist = np.linalg.norm(q - pX[:2])
            if dist < best_d:
                best, best_d = q, dist
        if best is None:
            best = pY[:2] + r * (pX[:2] - pY[:2]) / max(np.linalg.norm(pX[:2] - pY[:2]), 1e-9)
        z = X.spec.half_height + RELEASE_CLEARANCE + grasp_offset
        return np.array([best[0], best[1], max(z, MIN_GRASP_Z + RELEASE_CLEARANCE)])

    @staticmethod
    def _push(env, task, X, pX, yaw) -> list[Keyframe]:
        # Fingers close along the hand's y axis; ``yaw`` (from ``_yaw_options``) puts that axis
        # perpendicular to u, so the closed fingers are a paddle as wide as the pads.
        u = np.array([*tasks.DIRECTIONS[task.direction], 0.0])
        r = X.spec.footprint_radius if X.spec.category is not Category.BLOCK else X.spec.size[0]
        start = pX - u * (r + PUSH_BACKOFF)
        start[2] = PUSH_Z
        end = pX + u * (PUSH_TRAVEL - r - 0.01)
        end[2] = PUSH_Z
        above = start + [0, 0, APPROACH_HEIGHT]
        return [
            Keyframe(above, yaw, 0.0),
            Keyframe(above, yaw, 1.0),
            Keyframe(start, yaw, 1.0),
            Keyframe(end, yaw, 1.0),
            Keyframe(end + [0, 0, APPROACH_HEIGHT], yaw, 1.0),
        ]
