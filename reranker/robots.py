"""Robot configs (YAML under ``configs/robots``) and the Pinocchio/coal robot they build.

A robot is a config, not code: ``load_robot("panda")`` reads ``configs/robots/panda.yaml`` (package data,
``reranker.resources``),
builds the URDF model, locks every joint that is not an arm joint at its stated position
(``pin.buildReducedModel``), adds the end-effector frame if the URDF lacks it, and builds the
collision ``pin.GeometryModel`` (coal) with the SRDF's disabled pairs removed.

The base frame of every trajectory is the URDF root (Pinocchio's ``universe``); for the Panda
that is ``panda_link0``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from reranker.assets import example_robot_data_dir, robot_file
from reranker.config_io import from_dict, read_yaml
from reranker.errors import InvalidInputError, UnknownNameError
from reranker.inputs import real_array
from reranker.kinematics import BatchKinematics
from reranker.resources import CONFIGS

_CONFIG_DIR = CONFIGS / "robots"  # package data (reranker.resources)
# A start configuration may lie this far past a URDF position limit [rad] (encoder noise, a simulator's
# soft joint limits); anything further is refused. The planned motion itself never leaves the limits.
Q_LIMIT_TOL_RAD = 1e-3
_SUPPORTED_JOINTS = {"RX", "RY", "RZ", "RevoluteUnaligned", "PX", "PY", "PZ", "PrismaticUnaligned"}


@dataclass(frozen=True)
class RobotConfig:
    """Everything robot-specific the checker, IK and timing need. Joint vectors follow ``arm_joints``."""

    # --- identity and files (relative to example-robot-data's robots folder)
    name: str
    urdf: str
    srdf: str | None
    # --- kinematics
    arm_joints: tuple[str, ...]
    ee_frame: str
    locked_joints: dict[str, float] = field(default_factory=dict)  # joint name -> position [m or rad]
    ee_parent_frame: str | None = None  # set both to add ee_frame = parent * offset when the URDF lacks it
    ee_offset_xyz_rpy: tuple[float, ...] | None = None  # (x, y, z [m], roll, pitch, yaw [rad])
    # --- start configuration and limits (per arm joint)
    q_start: tuple[float, ...] = ()  # [rad]
    v_max: tuple[float, ...] = ()  # [rad/s]
    a_max: tuple[float, ...] = ()  # [rad/s^2]
    j_max: tuple[float, ...] = ()  # [rad/s^3]

    def __post_init__(self) -> None:
        for key in ("arm_joints", "q_start", "v_max", "a_max", "j_max"):
            object.__setattr__(self, key, tuple(getattr(self, key)))
        if self.ee_offset_xyz_rpy is not None:
            object.__setattr__(self, "ee_offset_xyz_rpy", tuple(float(x) for x in self.ee_offset_xyz_rpy))
        n = len(self.arm_joints)
        if n == 0:
            raise InvalidInputError(f"robot '{self.name}': arm_joints is empty")
        if len(set(self.arm_joints)) != n:
            raise InvalidInputError(f"robot '{self.name}': arm_joints has duplicates: {self.arm_joints}")
        for key in ("q_start", "v_max", "a_max", "j_max"):
            vec = np.asarray(getattr(self, key), dtype=np.float64)
            if vec.shape != (n,):
                raise InvalidInputError(
                    f"robot '{self.name}': {key} needs one value per arm joint ({n}); got {len(vec)}"
                )
            if not np.all(np.isfinite(vec)):
                raise InvalidInputError(f"robot '{self.name}': {key} has non-finite values {vec.tolist()}")
            if key != "q_start" and np.any(vec <= 0):
                raise InvalidInputError(f"robot '{self.name}': {key} must be positive; got {vec.tolist()}")
        if (self.ee_parent_frame is None) != (self.ee_offset_xyz_rpy is None):
            raise InvalidInputError(
                f"robot '{self.name}': set both ee_parent_frame and ee_offset_xyz_rpy, or neither"
            )
        if self.ee_offset_xyz_rpy is not None and len(self.ee_offset_xyz_rpy) != 6:
            raise InvalidInputError(
                f"robot '{self.name}': ee_offset_xyz_rpy must be (x, y, z, roll, pitch, yaw); "
                f"got {self.ee_offset_xyz_rpy}"
            )
        overlap = set(self.locked_joints) & set(self.arm_joints)
        if overlap:
            raise InvalidInputError(f"robot '{self.name}': joints both locked and in the arm: {sorted(overlap)}")


def available_robots() -> list[str]:
    """Names of the robot configs shipped under ``configs/robots``."""
    return sorted(p.stem for p in _CONFIG_DIR.glob("*.yaml"))


def load_robot_config(name: str) -> RobotConfig:
    """Read ``configs/robots/<name>.yaml``; raise ``UnknownNameError`` listing the valid names."""
    path = _CONFIG_DIR / f"{name}.yaml"
    if path.is_file():
        return from_dict(RobotConfig, read_yaml(path))
    raise UnknownNameError(f"unknown robot '{name}'; valid names: {available_robots()}")


class Robot:
    """The reduced ``pin.Model`` of the arm, its ``pin.Data``, its collision ``pin.GeometryModel``.

    Attributes:
        config: the ``RobotConfig``.
        model, data: reduced Pinocchio model (arm joints only) and its data.
        geom_model: collision geometry (coal) attached to the reduced model; ``collisionPairs``
            holds every pair the SRDF does not disable.
        ee_frame_id: Pinocchio frame id of the end-effector frame.
        kinematics: the batched forward kinematics (``reranker.kinematics.BatchKinematics``), built on first use
            and shared by the IK, the collision check and the executor.
        q_lower, q_upper: position limits [rad] ``(nq,)``; v_max, a_max, j_max ``(nq,)``; q_start ``(nq,)``.
    """

    def __init__(self, config: RobotConfig) -> None:
        self.config = config
        urdf = str(robot_file(config.urdf))
        package_dirs = [str(example_robot_data_dir().parent.parent)]  # holds example-robot-data/robots
        full = pin.buildModelFromUrdf(urdf)
        geom_full = pin.buildGeomFromUrdf(full, urdf, pin.COLLISION, package_dirs=package_dirs)
        names = list(full.names)
        unknown = [j for j in (*config.arm_joints, *config.locked_joints) if j not in names]
        if unknown:
            raise InvalidInputError(f"robot '{config.name}': joints {unknown} not in {config.urdf}; it has {names[1:]}")
        q_ref = pin.neutral(full)
        for jname, value in config.locked_joints.items():
            q_ref[full.joints[full.getJointId(jname)].idx_q] = value
        lock = [full.getJointId(j) for j in names[1:] if j not in config.arm_joints]
        self.model, (self.geom_model,) = pin.buildReducedModel(full, [geom_full], lock, q_ref)
        if list(self.model.names[1:]) != list(config.arm_joints):
            raise InvalidInputError(
                f"robot '{config.name}': arm_joints must be listed in URDF chain order "
                f"{list(self.model.names[1:])}; got {list(config.arm_joints)}"
            )
        for j in self.model.joints[1:]:
            kind = j.shortname().removeprefix("JointModel")
            if kind not in _SUPPORTED_JOINTS:
                raise InvalidInputError(f"robot '{config.name}': joint type {kind} unsupported; use 1-DoF joints")
        self._add_ee_frame()
        self.ee_frame_id = self.model.getFrameId(config.ee_frame)
        self.geom_model.addAllCollisionPairs()
        if config.srdf is not None:
            pin.removeCollisionPairs(self.model, self.geom_model, str(robot_file(config.srdf)))
        self.data = self.model.createData()
        self.nq = self.model.nq
        self.q_lower = self.model.lowerPositionLimit.copy()  # (nq,) [rad]
        self.q_upper = self.model.upperPositionLimit.copy()  # (nq,) [rad]
        self.v_max = np.asarray(config.v_max, dtype=np.float64)  # (nq,) [rad/s]
        self.a_max = np.asarray(config.a_max, dtype=np.float64)  # (nq,) [rad/s^2]
        self.j_max = np.asarray(config.j_max, dtype=np.float64)  # (nq,) [rad/s^3]
        self.q_start = np.asarray(config.q_start, dtype=np.float64)  # (nq,) [rad]
        self.validate_q(self.q_start, name=f"robot '{config.name}' q_start")

    @functools.cached_property
    def kinematics(self) -> BatchKinematics:
        return BatchKinematics(self.model, self.ee_frame_id)

    def _add_ee_frame(self) -> None:
        cfg = self.config
        if cfg.ee_parent_frame is None or cfg.ee_offset_xyz_rpy is None:  # RobotConfig: both or neither
            if not self.model.existFrame(cfg.ee_frame):
                frames = [f.name for f in self.model.frames]
                raise InvalidInputError(
                    f"robot '{cfg.name}': ee_frame '{cfg.ee_frame}' not in the URDF; frames: {frames}; "
                    f"or set ee_parent_frame and ee_offset_xyz_rpy"
                )
            return
        if not self.model.existFrame(cfg.ee_parent_frame):
            raise InvalidInputError(f"robot '{cfg.name}': ee_parent_frame '{cfg.ee_parent_frame}' not in the URDF")
        parent = self.model.frames[self.model.getFrameId(cfg.ee_parent_frame)]
        x, y, z, roll, pitch, yaw = cfg.ee_offset_xyz_rpy
        pMee = pin.SE3(pin.rpy.rpyToMatrix(roll, pitch, yaw), np.array([x, y, z]))
        self.model.addFrame(
            pin.Frame(cfg.ee_frame, parent.parentJoint, self.model.getFrameId(cfg.ee_parent_frame),
                      parent.placement * pMee, pin.FrameType.OP_FRAME)
        )

    @property
    def name(self) -> str:
        return self.config.name

    def validate_q(self, q: np.ndarray, *, name: str = "q") -> np.ndarray:
        """Return ``q`` as a float64 ``(nq,)`` array; raise ``InvalidInputError`` on size or NaN, and on
        anything but real numbers (strings such as "home", mappings, complex: ``reranker.inputs.real_array``)."""
        arr = real_array(q, name=name, expect=f"({self.nq},) joint positions [rad]")
        if arr.shape != (self.nq,):
            raise InvalidInputError(
                f"{name} must have shape ({self.nq},) for robot '{self.name}' (joints {list(self.config.arm_joints)}); "
                f"got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise InvalidInputError(f"{name} has non-finite values: {arr.tolist()}")
        return arr

    def validate_q_start(self, q: np.ndarray, *, name: str = "q_start") -> np.ndarray:
        """``validate_q``, and within the URDF position limits up to ``Q_LIMIT_TOL_RAD``.

        A start configuration is where the robot *is*: the planner never leaves the limits, so one past them by
        more than a sensor's noise is a wrong input (degrees for radians, another robot's joint order, a
        stale reading), and is refused with the joint, its value and its range.
        """
        arr = self.validate_q(q, name=name)
        below, above = arr < self.q_lower - Q_LIMIT_TOL_RAD, arr > self.q_upper + Q_LIMIT_TOL_RAD
        if below.any() or above.any():
            j = int(np.flatnonzero(below | above)[0])
            raise InvalidInputError(
                f"{name}[{j}] ({self.config.arm_joints[j]}) = {arr[j]:.6g} rad is outside the joint's limits "
                f"[{self.q_lower[j]:.6g}, {self.q_upper[j]:.6g}] rad (tolerance {Q_LIMIT_TOL_RAD} rad) of robot "
                f"'{self.name}'; joint positions are in radians, in the order {list(self.config.arm_joints)}")
        return arr

    def fk(self, q: np.ndarray) -> pin.SE3:
        """``T_base_ee``: placement of the end-effector frame in the base frame at ``q``."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=np.float64))
        return pin.SE3(self.data.oMf[self.ee_frame_id])

    def fk_xyzquat(self, q: np.ndarray) -> np.ndarray:
        """The ``(7,)`` row ``(x, y, z, qx, qy, qz, qw)`` of ``fk(q)``, as trajectories store it."""
        return pin.SE3ToXYZQUAT(self.fk(q))

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nq={self.nq}, ee={self.config.ee_frame!r}, geoms={self.geom_model.ngeoms})"


@functools.cache
def _load_by_name(name: str) -> Robot:
    return Robot(load_robot_config(name))


def load_robot(name_or_config: str | RobotConfig | Robot = "panda") -> Robot:
    """Return the ``Robot`` for a config name (cached), a ``RobotConfig``, or pass a ``Robot`` through."""
    if isinstance(name_or_config, Robot):
        return name_or_config
    if isinstance(name_or_config, RobotConfig):
        return Robot(name_or_config)
    if not isinstance(name_or_config, str):
        raise InvalidInputError(f"robot must be a name, RobotConfig or Robot; got {type(name_or_config).__name__}")
    return _load_by_name(name_or_config)
