"""Compose the tabletop scene with ``MjSpec``: table, Franka Panda (example-robot-data URDF), objects.

Frames: the world frame *is* the robot base frame (``panda_link0``), with the table
top at z = 0. Every trajectory, object pose and camera below is expressed in it.

Robot edits (the URDF has no actuators and MuJoCo cannot read its ``.dae`` visuals):
- arm joints get armature and damping, and each arm joint two actuators that together
  form the tracking law ``tau = kp (q_ref - q) + kv (qd_ref - qd)``: a position servo
  (``act_<joint>``) and a velocity servo (``vel_<joint>``); robot bodies use MuJoCo's
  gravity compensation (``gravcomp``), as the real Panda's controller does;
- the two fingers are coupled by an equality constraint and driven by one position
  actuator on a tendon that splits the force equally (the MuJoCo Menagerie design),
  with a force limit so a closed gripper squeezes instead of crushing;
- the fingertip boxes of the URDF become high-friction pads (condim 6, elliptic cones).
Visuals are the collision STLs and boxes of the URDF, rendered in Panda white.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import mujoco
import numpy as np

from envs.tabletop.catalogue import CATALOGUE, RECEPTACLE_WALL, ObjectSpec, Shape, body_name
from reranker.assets import example_robot_data_dir, robot_file
from reranker.errors import UnknownNameError

PANDA_URDF = "panda_description/urdf/panda.urdf"
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
EE_BODY = "panda_hand_tcp"  # the URDF's tool-centre-point link, 0.1034 m along the hand's z axis
FINGER_OPEN = 0.04  # [m] per finger, URDF upper limit
TABLE_HEIGHT = 0.75  # [m] from the floor to the table top
TABLE_HALF = (0.65, 0.80, 0.025)  # [m] half-sizes of the table top
TABLE_CENTRE_X = 0.35  # [m] the robot sits near the table's back edge
PARK_X = 3.0  # [m] objects not in the episode rest on the floor here, out of every camera's view


@dataclass(frozen=True)
class ServoGains:
    """Joint-space tracking gains ``tau = kp (q_ref - q) + kv (qd_ref - qd)`` [N m / rad, N m s / rad]."""

    kp: tuple[float, ...] = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
    kv: tuple[float, ...] = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
    # Torque limits [N m] from the URDF's <limit effort>: 87 for joints 1-4, 12 for 5-7.
    # Raised by MAX_TORQUE_FACTOR for the servo only, since gravity compensation is separate.
    gripper_kp: float = 400.0  # [N / m] on the finger tendon
    gripper_force: float = 70.0  # [N] squeeze limit (the Panda hand's continuous force is 70 N)


PANDA_WHITE = [0.93, 0.93, 0.94, 1.0]
PANDA_GREY = [0.22, 0.22, 0.24, 1.0]
WORLD_CONTYPE = 1  # contype bit of the table, floor and objects
ROBOT_CONTYPE = 2
ALL_CONAFFINITY = WORLD_CONTYPE | ROBOT_CONTYPE
ARMATURE = 0.1  # [kg m^2] reflected rotor inertia, MuJoCo Menagerie's Panda value
JOINT_DAMPING = 1.0  # [N m s / rad]
MAX_TORQUE_FACTOR = 1.0
PAD_FRICTION = (1.5, 0.02, 0.002)  # sliding, torsional, rolling
# Sliding friction 0.7 (plastic or wood on wood). At 1.0 a 4.4 cm block pushed at its centre height
# is exactly at the tipping limit (push height / half-width = 1 / mu).
OBJECT_FRICTION = (0.7, 0.01, 0.001)
# [s] 4 ms, 5 substeps per 50 Hz control step. Against 2 ms, the same 400 VLA-like candidates (100 scenes)
# get the same label 99.2% of the time (3 borderline noisy plans flip to success; success rate 62.5% vs
# 61.8%) at 2/3 of the execution time (benchmarks/bench_physics_timestep.py, results/physics_timestep.md).
PHYSICS_TIMESTEP = 0.004
# MuJoCo's sleeping: an object at rest (speed under ``sleep_tolerance`` for mjMINAWAKE steps) stops being
# simulated until something awake touches it; the arm, being actuated, never sleeps. Resting objects are
# most of the contacts, so a step costs ~40% less (benchmarks/bench_physics_timestep.py checks the labels).
PHYSICS_SLEEP = True
WALL_LIFT = 0.002  # [m] receptacle walls stop this far above the table, so only their floor touches it


def _panda_spec() -> mujoco.MjSpec:
    urdf = robot_file(PANDA_URDF).read_text()
    urdf = urdf.replace("package://example-robot-data/robots/", str(example_robot_data_dir()) + "/")
    compiler = '<mujoco><compiler discardvisual="true" fusestatic="false" strippath="false"/></mujoco>'
    urdf = re.sub(r"(<robot[^>]*>)", r"\1" + compiler, urdf, count=1)
    return mujoco.MjSpec.from_string(urdf)


def _add_object(spec: mujoco.MjSpec, obj: ObjectSpec, park_index: int) -> None:
    body = spec.worldbody.add_body(name=body_name(obj), pos=[PARK_X + 0.3 * park_index, 0.0, 0.2 - TABLE_HEIGHT])
    body.add_freejoint(name=body_name(obj) + "_free")
    common = dict(rgba=list(obj.rgba), friction=list(OBJECT_FRICTION), condim=4, contype=WORLD_CONTYPE,
                  conaffinity=ALL_CONAFFINITY)
    s = obj.size
    if obj.shape is Shape.BOX:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(s), mass=obj.mass, **common)
    elif obj.shape is Shape.CYLINDER:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[s[0], s[1], 0], mass=obj.mass, **common)
    elif obj.shape is Shape.SPHERE:  # condim 6: rolling friction keeps fruit from rolling away
        common["condim"] = 6
        common["friction"] = [1.0, 0.01, 0.01]
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[s[0], 0, 0], mass=obj.mass, **common)
    elif obj.shape is Shape.PLATE:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[s[0], s[1], 0], mass=obj.mass, **common)
    elif obj.shape is Shape.BOWL:
        r, h, w = s[0], s[1], RECEPTACLE_WALL
        floor_h = 0.004
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, floor_h, 0], pos=[0, 0, -h + floor_h],
                      mass=obj.mass * 0.4, **common)
        n_wall = 16
        seg = 2 * np.pi * r / n_wall * 0.55
        for k in range(n_wall):
            a = 2 * np.pi * k / n_wall
            quat = [np.cos(a / 2), 0, 0, np.sin(a / 2)]
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[w / 2, seg, h - WALL_LIFT / 2],
                          pos=[(r - w / 2) * np.cos(a), (r - w / 2) * np.sin(a), WALL_LIFT / 2], quat=quat,
                          mass=obj.mass * 0.6 / n_wall, **common)
    elif obj.shape is Shape.TRAY:
        a, b, h, w = s[0], s[1], s[2], RECEPTACLE_WALL
        floor_h = 0.004
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[a, b, floor_h], pos=[0, 0, -h + floor_h],
                      mass=obj.mass * 0.5, **common)
        hw = h - WALL_LIFT / 2
        for sx, sy, size in ((1, 0, [w / 2, b, hw]), (-1, 0, [w / 2, b, hw]), (0, 1, [a, w / 2, hw]),
                             (0, -1, [a, w / 2, hw])):
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=size,
                          pos=[sx * (a - w / 2), sy * (b - w / 2), WALL_LIFT / 2], mass=obj.mass * 0.125, **common)
    else:  # pragma: no cover - every Shape is handled above
        raise AssertionError(obj.shape)


def build_spec(gains: ServoGains = ServoGains(), timestep: float = PHYSICS_TIMESTEP,
               image_size: tuple[int, int] = (224, 224), objects: tuple[str, ...] | None = None,
               sleep: bool = PHYSICS_SLEEP) -> mujoco.MjSpec:
    """Return the ``MjSpec`` of the scene: robot, table, and the catalogue objects named in ``objects``
    (default: all), each parked on the floor out of view until the env places it.

    The env compiles one model per episode with just that episode's objects (a step costs ~1.4x less
    than with all 14 parked in it) and renders from a model with all of them."""
    spec = _panda_spec()
    _set_options(spec, timestep, image_size, sleep)
    _edit_robot(spec, timestep)
    _add_arm_servos(spec, gains)
    _add_gripper(spec, gains, timestep)
    _add_world(spec)
    included = _catalogue_objects(objects)
    for k, obj in included:
        _add_object(spec, obj, k)
    _add_event_sensors(spec, [obj for _, obj in included])
    return spec


def _set_options(spec: mujoco.MjSpec, timestep: float, image_size: tuple[int, int], sleep: bool) -> None:
    """The simulation options (integrator, friction cones, sleeping), the offscreen buffer and the statistics."""
    spec.modelname = "tabletop_panda"
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    if sleep:
        spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
    spec.visual.global_.offwidth = max(640, image_size[1])
    spec.visual.global_.offheight = max(480, image_size[0])
    spec.visual.quality.shadowsize = 1024  # the default 4096 costs 140 ms a frame in software EGL; 1024: 26 ms
    spec.stat.center = [0.4, 0.0, 0.1]
    spec.stat.extent = 1.0


def _edit_robot(spec: mujoco.MjSpec, timestep: float) -> None:
    """The robot's bodies, joints and fingertips as the module docstring lists, and the ``tcp`` site."""
    for body in spec.bodies:
        if not body.name.startswith("panda"):
            continue
        body.gravcomp = 1.0
        for g in body.geoms:
            # Robot geoms collide with the world and objects but not with each other (self-collision is
            # the feasibility checker's job); this halves the cost of a physics step.
            g.contype, g.conaffinity = ROBOT_CONTYPE, WORLD_CONTYPE
            g.material = ""
            g.rgba = PANDA_GREY if ("finger" in body.name or body.name == "panda_hand") else PANDA_WHITE
    for name in ARM_JOINTS:
        j = spec.joint(name)
        j.armature = ARMATURE
        j.damping = [JOINT_DAMPING, 0.0, 0.0]
        j.actgravcomp = 1
    for name in FINGER_JOINTS:
        spec.joint(name).armature = 0.01
    # Fingertip pads: the last box of each finger in the URDF is the rubber tip.
    for finger in ("panda_leftfinger", "panda_rightfinger"):
        boxes = [g for g in spec.body(finger).geoms if g.type == mujoco.mjtGeom.mjGEOM_BOX]
        tip = min(boxes, key=lambda g: -g.pos[2])
        tip.name = finger + "_pad"
        tip.friction = list(PAD_FRICTION)
        tip.condim = 6
        tip.priority = 1
        tip.solref = [max(0.004, 2 * timestep), 1.0]  # MuJoCo's safe minimum time constant is 2 steps
        tip.solimp = [0.95, 0.99, 0.001, 0.5, 2.0]
    spec.body(EE_BODY).add_site(name="tcp", size=[0.004, 0, 0], rgba=[1, 0, 0, 0])


def _add_arm_servos(spec: mujoco.MjSpec, gains: ServoGains) -> None:
    """Each arm joint's position servo ``act_<joint>`` and velocity servo ``vel_<joint>``."""
    lower_upper = {}
    for name in ARM_JOINTS:
        j = spec.joint(name)
        lower_upper[name] = (float(j.range[0]), float(j.range[1]))
    efforts = (87.0,) * 4 + (12.0,) * 3
    for i, name in enumerate(ARM_JOINTS):
        lo, hi = lower_upper[name]
        a = spec.add_actuator(name="act_" + name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=gains.kp[i])
        a.ctrlrange = [lo, hi]
        a.forcerange = [-MAX_TORQUE_FACTOR * efforts[i], MAX_TORQUE_FACTOR * efforts[i]]
        v = spec.add_actuator(name="vel_" + name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        v.set_to_velocity(kv=gains.kv[i])
        v.ctrlrange = [-3.0, 3.0]
        v.forcerange = [-MAX_TORQUE_FACTOR * efforts[i], MAX_TORQUE_FACTOR * efforts[i]]


def _add_gripper(spec: mujoco.MjSpec, gains: ServoGains, timestep: float) -> None:
    """The fingers coupled by an equality and driven by one actuator on the tendon that splits its force."""
    tendon = spec.add_tendon(name="finger_split")
    for name in FINGER_JOINTS:
        tendon.wrap_joint(name, 0.5)
    spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=FINGER_JOINTS[0], name2=FINGER_JOINTS[1],
                      data=np.array([0, 1] + [0] * 10, dtype=float),
                      solref=[max(0.005, 2 * timestep), 1.0])
    g = spec.add_actuator(name="act_gripper", target="finger_split", trntype=mujoco.mjtTrn.mjTRN_TENDON)
    g.set_to_position(kp=gains.gripper_kp, kv=20.0)
    g.ctrlrange = [0.0, FINGER_OPEN]
    g.forcerange = [-gains.gripper_force, gains.gripper_force]


def _add_world(spec: mujoco.MjSpec) -> None:
    """Table, floor, lights, cameras."""
    wb = spec.worldbody
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.32, 0.34, 0.36], rgb2=[0.28, 0.30, 0.32], width=256, height=256)
    floor_mat = spec.add_material(name="floor", texrepeat=[8, 8], rgba=[1, 1, 1, 1])
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], pos=[0, 0, -TABLE_HEIGHT],
                material="floor", contype=WORLD_CONTYPE, conaffinity=ALL_CONAFFINITY)
    wb.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(TABLE_HALF),
                pos=[TABLE_CENTRE_X, 0, -TABLE_HALF[2]], rgba=[0.62, 0.50, 0.38, 1], friction=list(OBJECT_FRICTION),
                contype=WORLD_CONTYPE, conaffinity=ALL_CONAFFINITY)
    for sx in (-1, 1):
        for sy in (-1, 1):
            wb.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.03, (TABLE_HEIGHT - 0.05) / 2],
                        pos=[TABLE_CENTRE_X + sx * (TABLE_HALF[0] - 0.05), sy * (TABLE_HALF[1] - 0.05),
                             -(TABLE_HEIGHT + 0.05) / 2],
                        rgba=[0.45, 0.36, 0.28, 1], contype=0, conaffinity=0)
    wb.add_light(name="key", pos=[0.4, -0.6, 1.6], dir=[0, 0.35, -1], diffuse=[0.7, 0.7, 0.7], castshadow=True)
    wb.add_light(name="fill", pos=[0.3, 0.8, 1.2], dir=[0, -0.5, -1], diffuse=[0.35, 0.35, 0.35], castshadow=False)
    # Egocentric head camera, fixed in the base frame above and beside the shoulder, looking over the
    # table (RT-1's camera sits on the robot's head); offset to +y so the arm does not hide the table.
    wb.add_camera(name="head", mode=mujoco.mjtCamLight.mjCAMLIGHT_FIXED, fovy=HEAD_FOVY,
                  pos=list(HEAD_POS), xyaxes=list(_look_at_xyaxes(HEAD_POS, HEAD_TARGET)))
    wb.add_camera(name="overview", mode=mujoco.mjtCamLight.mjCAMLIGHT_FIXED, fovy=50,
                  pos=[1.45, -0.95, 0.85], xyaxes=list(_look_at_xyaxes((1.45, -0.95, 0.85), (0.35, 0.0, 0.1))))


def _catalogue_objects(objects: tuple[str, ...] | None) -> list[tuple[int, ObjectSpec]]:
    """``(catalogue index, object)`` of the objects named (all for None), in catalogue order; an unknown name
    raises ``UnknownNameError``."""
    included = [(k, obj) for k, obj in enumerate(CATALOGUE) if objects is None or obj.name in objects]
    if objects is not None and len(included) != len(set(objects)):
        unknown = sorted(set(objects) - {o.name for o in CATALOGUE})
        raise UnknownNameError(f"unknown objects {unknown}; valid: {[o.name for o in CATALOGUE]}")
    return included


ROBOT_ROOT = "panda_link0"  # every robot body is in its subtree
FINGER_BODIES = ("panda_leftfinger", "panda_rightfinger")


def event_sensor_names(obj: ObjectSpec) -> tuple[str, str, str]:
    """Names of an object's sensors: contact with the left finger, with the right finger, its position."""
    b = body_name(obj)
    return b + "_touch_left", b + "_touch_right", b + "_pos"


def _add_event_sensors(spec: mujoco.MjSpec, objects: list[ObjectSpec]) -> None:
    """Sensors for what the success predicates track every control step, read from ``sensordata``.

    They measure exactly what ``TabletopEnv._track`` reads from the contact list and ``xpos``:
    ``robot_table`` counts contacts between the robot's subtree and the table, ``<body>_touch_left`` /
    ``_touch_right`` contacts between an object and each finger, ``<body>_pos`` its position. With them
    a whole joint trajectory runs inside ``mujoco.rollout`` and the events are recovered afterwards.
    """
    found = [1, 0, 1]  # data = "found" (the number of matching contacts), reduce = none, num = 1
    spec.add_sensor(name="robot_table", type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=mujoco.mjtObj.mjOBJ_XBODY,
                    objname=ROBOT_ROOT, reftype=mujoco.mjtObj.mjOBJ_GEOM, refname="table", intprm=found)
    for obj in objects:
        left, right, pos = event_sensor_names(obj)
        for name, finger in ((left, FINGER_BODIES[0]), (right, FINGER_BODIES[1])):
            spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=mujoco.mjtObj.mjOBJ_BODY,
                            objname=body_name(obj), reftype=mujoco.mjtObj.mjOBJ_BODY, refname=finger, intprm=found)
        spec.add_sensor(name=pos, type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_BODY,
                        objname=body_name(obj))


HEAD_POS = (0.05, 0.55, 1.00)  # [m] in the base frame
HEAD_TARGET = (0.55, -0.05, 0.0)  # [m]
HEAD_FOVY = 55.0  # [deg]


def _look_at_xyaxes(pos, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera ``xyaxes`` for a camera at ``pos`` looking at ``target`` (MuJoCo cameras look along -z)."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    x = np.cross(forward, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, forward)
    return np.concatenate([x, y])
