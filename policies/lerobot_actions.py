"""The two action representations a base policy's dataset can use (``record(..., action_space=...)``).

- ``joint`` (nq + 1,): a joint-space waypoint, the joint targets [rad] + gripper in [0, 1];
- ``ee`` (10,): an end-effector waypoint in the robot's base frame,
  ``(x, y, z, r11, r21, r31, r12, r22, r32, gripper)``: the TCP position [m], the first two columns
  of its rotation matrix (the continuous 6D rotation representation of Zhou et al., CVPR 2019; a
  quaternion has two signs for every rotation, so a regression target would jump between them) and
  the gripper command.

Both are the executed plan's joint targets, one planning period ahead; ``ee`` is their forward
kinematics. An end-effector waypoint is a near-affine function of the object poses the policy sees
(the grasp point is the object's position plus an offset), where a joint waypoint is that composed
with inverse kinematics: a small policy learns the first from a few hundred scenes and the second
not. The executor runs IK on the winning candidate either way.

The action's length tells the two apart: ``nq + 1`` is ``joint``, 10 is ``ee`` (a robot with nq = 9
would make them ambiguous; ``action_space_of`` refuses it).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from reranker.errors import InvalidInputError

ACTION_SPACES = ("joint", "ee")
EE_DIM = 10
EE_NAMES = ["ee_x", "ee_y", "ee_z", "r11", "r21", "r31", "r12", "r22", "r32", "gripper"]


def action_space_of(dim: int, nq: int) -> str:
    """``joint`` or ``ee`` for an action of length ``dim`` on a robot with ``nq`` joints."""
    if nq + 1 == EE_DIM:
        raise InvalidInputError(f"a robot with nq = {nq} makes joint ({nq + 1},) and ee ({EE_DIM},) actions ambiguous")
    if dim == nq + 1:
        return "joint"
    if dim == EE_DIM:
        return "ee"
    raise InvalidInputError(f"an action of length {dim} is neither joint targets + gripper ({nq + 1},) nor an "
                            f"end-effector waypoint ({EE_DIM},) = xyz + 6D rotation + gripper")


def action_names(action_space: str, joint_names: list[str]) -> list[str]:
    if action_space == "joint":
        return list(joint_names)
    if action_space == "ee":
        return list(EE_NAMES)
    raise InvalidInputError(f"unknown action space {action_space!r}; valid: {list(ACTION_SPACES)}")


def rot6d(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 6): the first two columns, column-major."""
    R = np.asarray(R, dtype=np.float64)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def matrix_from_rot6d(r: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt: the nearest rotation whose first column is along r[:3]."""
    r = np.asarray(r, dtype=np.float64)
    a, b = r[..., :3], r[..., 3:6]
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(na < 1e-6):
        raise InvalidInputError("a 6D rotation has a first column of length ~0: not a rotation")
    c1 = a / na
    b = b - np.sum(c1 * b, axis=-1, keepdims=True) * c1
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    if np.any(nb < 1e-6):
        raise InvalidInputError("a 6D rotation has parallel columns: not a rotation")
    c2 = b / nb
    c3 = np.cross(c1, c2)
    return np.stack([c1, c2, c3], axis=-1)


def ee_action(robot, q: np.ndarray, gripper: float) -> np.ndarray:
    """The (10,) end-effector waypoint of joint target ``q`` (forward kinematics) and ``gripper``."""
    T = robot.fk(q)
    return np.concatenate([T.translation, rot6d(T.rotation), [gripper]])


def ee_to_xyzquat(a: np.ndarray) -> np.ndarray:
    """(H, 10) end-effector waypoints -> (H, 7) rows ``(x, y, z, qx, qy, qz, qw)`` (gripper dropped)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != EE_DIM:
        raise InvalidInputError(f"end-effector waypoints must be (H, {EE_DIM}); got {a.shape}")
    quat = Rotation.from_matrix(matrix_from_rot6d(a[:, 3:9])).as_quat()  # (x, y, z, w), the trajectory's order
    return np.concatenate([a[:, :3], quat], axis=1)
