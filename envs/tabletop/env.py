"""``TabletopPanda``: a Gymnasium environment of a Franka Panda on a table with 3-6 objects.

Observation (``Dict``), the keys LeRobot's ``preprocess_observation`` understands:
- ``pixels``: egocentric RGB from the ``head`` camera, uint8 (H, W, 3), default 224 x 224;
- ``agent_pos``: float32 (8,): the 7 arm joint positions [rad] and the gripper closedness in
  [0, 1] (0 open, 1 closed, as in the trajectory type; ``gripper_closedness()``);
- ``environment_state``: float32 (MAX_OBJECTS * 8,): per object slot (x, y, z [m] in the robot base
  frame, qw, qx, qy, qz, present), slots in scene order, absent slots zero. **The orientation is
  scalar-first (w, x, y, z)**, MuJoCo's ``xquat`` order, while trajectories use scalar-last (x, y, z, w):
  the shipped LeRobot base policy (``reranker/lerobot_data/checkpoints/diffusion_pickup``) was trained on
  this layout, so it stays (``ENV_STATE_QUAT_ORDER``); ``object_poses(environment_state)`` returns the
  poses in the trajectories' convention.

Action: float32 (8,) in a ``Box``: 7 joint position targets [rad] within the Panda's limits and a
gripper command in [0, 1]. ``step`` follows Gymnasium's conventions: an action outside the Box (beyond
``ACTION_TOL``, float32 rounding), of the wrong shape or type, or non-finite is refused with an
``InvalidInputError`` naming the component and its bounds (never clipped silently: wrap the env in
``gymnasium.wrappers.ClipAction`` to clip); stepping before ``reset`` or after the episode ended
raises ``EnvStateError``. ``apply_action`` / ``apply_actions``, the executor's
interface, clamp joint targets to the limits (as the servos' control range would). The default control
rate is 50 Hz (``control_dt`` = 0.02 s, 5 physics substeps of 4 ms: ``physics_dt``): fast enough for
Ruckig-timed trajectories of the Panda to be sampled finely
(joint steps of at most 2.6 rad/s * 0.02 s = 0.05 rad), slow enough for a policy to act.
Within a control step the joint target moves linearly from the previous target to the new
one (first-order hold) and the velocity reference is their difference over ``control_dt``, so
the servos track a smooth joint trajectory with a small error. Objects at rest sleep (MuJoCo's
``mjENBL_SLEEP``, ``physics_sleep``) until something awake touches them; the arm never sleeps.

The instruction is ``env.task`` / ``env.task_description`` (read by LeRobot) and ``info["task"]``.
``info`` carries ``is_success`` every step and ``task_family``. ``outcome()`` evaluates the
success predicate at any time (the executor calls it after a trajectory has run).

Episodes end by success (``terminate_on_success``) or by truncation, which is Gymnasium's ``TimeLimit``'s
(``max_episode_steps`` of the registered ids, ``envs.MAX_EPISODE_STEPS`` by default), as in Gymnasium's
MuJoCo envs: this class counts no steps toward a limit. The ids' outermost wrapper
(``envs.tabletop.episode.EpisodeEnd``) adds ``info["failure_reason"]`` to the step that ends an episode
without success and refuses a step after the end (until ``reset``); this class alone refuses a step after
a terminating success.
"""

from __future__ import annotations

import copy
import ctypes
import glob
import os
import warnings
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from mujoco import rollout

from envs.tabletop import tasks
from envs.tabletop.catalogue import CATALOGUE, Category, ObjectSpec, body_name
from envs.tabletop.scene import (
    ARM_JOINTS,
    FINGER_BODIES,
    FINGER_JOINTS,
    FINGER_OPEN,
    PHYSICS_SLEEP,
    PHYSICS_TIMESTEP,
    build_spec,
    event_sensor_names,
)
from reranker.errors import EnvStateError, InvalidInputError, UnknownNameError
from reranker.inputs import real_array

MAX_OBJECTS = 6
MIN_OBJECTS = 3
SLOT = 8  # floats per object slot in environment_state
HOME_Q = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)  # [rad] the start pose: hand 0.49 m above the table
WORKSPACE_X = (0.40, 0.68)  # [m] object centres are drawn here (all reachable, top-down)
WORKSPACE_Y = (-0.26, 0.26)  # [m]
CLEARANCE = 0.03  # [m] minimum gap between object footprints
FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # what mujoco.rollout starts from
SCENE_MODEL_CACHE = 64  # compiled per-object-set physics models kept
STATE_BOUND = 5.0  # [m] bound of environment_state entries (positions within the room, unit quaternions)
SETTLE_STEPS = 50  # physics steps after placing objects, so they rest before the first frame
ACTION_TOL = 1e-5  # [rad] / [1] how far outside the action Box ``step`` accepts (float32 rounding of the bounds)
ENV_STATE_QUAT_ORDER = "wxyz"  # environment_state orientations: scalar first (trajectories: "xyzw")
_ACTION_SPEC = "8 numbers: 7 joint position targets [rad] within the joint limits and a gripper command in [0, 1]"


def object_poses(environment_state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``environment_state`` (..., MAX_OBJECTS * SLOT) -> positions (..., K, 3) [m], unit quaternions
    (..., K, 4) in the trajectories' scalar-last order (x, y, z, w), presence (..., K) bool."""
    x = np.asarray(environment_state, dtype=np.float64)
    if x.shape[-1:] != (MAX_OBJECTS * SLOT,):
        raise InvalidInputError(f"environment_state must end in {MAX_OBJECTS * SLOT} values; got shape {x.shape}")
    slots = x.reshape(*x.shape[:-1], MAX_OBJECTS, SLOT)
    return slots[..., :3], slots[..., [4, 5, 6, 3]], slots[..., 7] > 0.5


def object_first(environment_state: np.ndarray, k: int) -> np.ndarray:
    """``environment_state`` (..., MAX_OBJECTS * SLOT) with object ``k``'s slot moved to the front, the
    others after it in scene order: the layout of a policy told which object to act on, not why."""
    x = np.asarray(environment_state)
    if x.shape[-1] != MAX_OBJECTS * SLOT:
        raise InvalidInputError(f"environment_state must end in {MAX_OBJECTS * SLOT}; got {x.shape}")
    if not 0 <= k < MAX_OBJECTS:
        raise InvalidInputError(f"object index must be in 0..{MAX_OBJECTS - 1}; got {k}")
    slots = x.reshape(*x.shape[:-1], MAX_OBJECTS, SLOT)
    order = [k] + [j for j in range(MAX_OBJECTS) if j != k]
    return slots[..., order, :].reshape(x.shape)


def low_dim_obs(env) -> dict[str, np.ndarray]:
    """``agent_pos`` and ``environment_state`` of a ``TabletopEnv`` (or a wrapper of one) as it observes them,
    without rendering: the head camera costs ~30 ms on these CPUs, 10x the physics of a control step."""
    u = env.unwrapped
    agent = np.append(u.joint_positions(), np.clip(u.gripper_closedness(), 0, 1)).astype(np.float32)
    env_state = np.zeros(MAX_OBJECTS * SLOT, dtype=np.float32)
    for k, o in enumerate(u.objects):
        b = u._obj_body[o.spec.name]
        env_state[k * SLOT: (k + 1) * SLOT] = [*u.data.xpos[b], *u.data.xquat[b], 1.0]
    return {"agent_pos": agent, "environment_state": env_state}


def _update_sleep(m: mujoco.MjModel, d: mujoco.MjData) -> None:
    """MuJoCo's ``mj_updateSleep`` (public C API, not wrapped by the Python bindings): recompute the awake
    lists from ``d.tree_asleep`` after it was written, as ``mj_setState`` does for the state vector."""
    global _MJ_UPDATE_SLEEP
    if _MJ_UPDATE_SLEEP is None:
        lib = ctypes.CDLL(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*"))[0])
        _MJ_UPDATE_SLEEP = lib.mj_updateSleep
        _MJ_UPDATE_SLEEP.argtypes, _MJ_UPDATE_SLEEP.restype = [ctypes.c_void_p, ctypes.c_void_p], None
    _MJ_UPDATE_SLEEP(m._address, d._address)


_MJ_UPDATE_SLEEP = None


@dataclass(frozen=True)
class Outcome:
    success: bool
    failure_reason: tasks.FailureReason
    family: str


class TabletopEnv(gym.Env):
    """Tabletop manipulation with language instructions; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, *, task_family: str | None = None, n_objects: tuple[int, int] = (MIN_OBJECTS, MAX_OBJECTS),
                 control_dt: float = 0.02, image_size: tuple[int, int] = (224, 224),
                 render_size: tuple[int, int] = (240, 320), render_mode: str = "rgb_array",
                 template_groups: tuple[str, ...] = ("A", "B"), terminate_on_success: bool = False,
                 objects: tuple[str, ...] | None = None,
                 physics_dt: float = PHYSICS_TIMESTEP, physics_sleep: bool = PHYSICS_SLEEP,
                 same_category_share: float | None = None):
        if task_family is not None and task_family not in tasks.FAMILIES:
            raise UnknownNameError(f"unknown task_family '{task_family}'; valid: {list(tasks.FAMILIES)} or None (any)")
        lo, hi = n_objects
        if not (2 <= lo <= hi <= MAX_OBJECTS):
            raise InvalidInputError(f"n_objects must satisfy 2 <= lo <= hi <= {MAX_OBJECTS}; got {n_objects}")
        if render_mode != "rgb_array":
            raise InvalidInputError(f"render_mode must be 'rgb_array'; got {render_mode!r}")
        if same_category_share is not None and not 0.0 <= same_category_share <= 1.0:
            raise InvalidInputError(f"same_category_share must be in [0, 1] or None; got {same_category_share!r}")
        # None: objects drawn uniformly (the scene distribution of every shipped dataset and study); p: with
        # probability p a scene holds two objects of one category (two cans, two blocks, two fruits).
        self.same_category_share = same_category_share
        self.task_family = task_family
        self.n_objects = (int(lo), int(hi))
        self.template_groups = tuple(template_groups)
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode
        self.image_size = tuple(image_size)
        self.render_size = tuple(render_size)
        self._catalogue = CATALOGUE if objects is None else tuple(o for o in CATALOGUE if o.name in objects)

        if not physics_dt > 0:
            raise InvalidInputError(f"physics_dt must be > 0 s; got {physics_dt}")
        self._spec_kwargs = dict(timestep=physics_dt, image_size=self.image_size, sleep=bool(physics_sleep))
        # Rendering uses one model with every catalogue object (those not in the episode parked out of
        # view); the physics runs on a model compiled per object set with just the episode's objects
        # (``_use_objects``), since parked free bodies cost every step ~30% for nothing.
        self._render_model = build_spec(**self._spec_kwargs).compile()
        self._render_data = mujoco.MjData(self._render_model)
        rm = self._render_model
        self._render_robot_qadr = np.array([rm.joint(n).qposadr[0] for n in ARM_JOINTS + FINGER_JOINTS])
        self._render_obj_qadr = {o.name: rm.joint(body_name(o) + "_free").qposadr[0] for o in CATALOGUE}
        self._scene_models: OrderedDict[tuple[str, ...], mujoco.MjModel] = OrderedDict()
        self._active: tuple[str, ...] | None = None
        self._use_objects(tuple(o.name for o in CATALOGUE))
        self.physics_dt = self.model.opt.timestep
        self.n_substeps = int(round(control_dt / self.physics_dt))
        if self.n_substeps < 1 or abs(self.n_substeps * self.physics_dt - control_dt) > 1e-9:
            raise InvalidInputError(f"control_dt must be a multiple of the physics step {self.physics_dt} s; "
                                    f"got {control_dt}")
        self.control_dt = self.n_substeps * self.physics_dt
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.control_dt))}
        m = self.model
        self.joint_lower = m.jnt_range[[m.joint(n).id for n in ARM_JOINTS], 0].copy()
        self.joint_upper = m.jnt_range[[m.joint(n).id for n in ARM_JOINTS], 1].copy()

        self.action_space = spaces.Box(
            low=np.append(self.joint_lower, 0.0).astype(np.float32),
            high=np.append(self.joint_upper, 1.0).astype(np.float32), dtype=np.float32)
        h, w = self.image_size
        self.observation_space = spaces.Dict({
            "pixels": spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8),
            "agent_pos": spaces.Box(
                low=np.append(self.joint_lower, 0.0).astype(np.float32),
                high=np.append(self.joint_upper, 1.0).astype(np.float32), dtype=np.float32),
            "environment_state": spaces.Box(-STATE_BOUND, STATE_BOUND, shape=(MAX_OBJECTS * SLOT,), dtype=np.float32),
        })
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self.objects: list[tasks.SceneObject] = []
        self.current_task: tasks.Task | None = None
        self.task = ""
        self.task_description = ""
        self.seed_used: int | None = None
        self._episode_over: bool | None = None  # None: never reset; True: terminated (success, terminate_on_success)

    # ------------------------------------------------------------------ scene sampling
    def _sample_scene(self, rng: np.random.Generator) -> list[tasks.SceneObject]:
        """3-6 objects (``n_objects``) at non-overlapping places; a draw that could not place at least the
        minimum number (about 1 in 100: a large tray leaves no room) is drawn again."""
        for _ in range(100):
            placed = self._draw_scene(rng)
            if len(placed) >= self.n_objects[0]:
                return placed
        raise InvalidInputError(f"could not place {self.n_objects[0]} objects from {len(self._catalogue)} in 100 draws")

    def _draw_scene(self, rng: np.random.Generator) -> list[tasks.SceneObject]:
        n = int(rng.integers(self.n_objects[0], self.n_objects[1] + 1))
        receptacles = [o for o in self._catalogue if o.category is Category.RECEPTACLE]
        items = [o for o in self._catalogue if o.category is not Category.RECEPTACLE]
        pair = self._pair_category(items, rng)
        n_rec = int(rng.integers(1, min(2, len(receptacles)) + 1)) if receptacles else 0
        if pair is not None:  # room for the pair among the graspable objects
            n_rec = min(n_rec, n - 2)
        chosen: list[ObjectSpec] = [receptacles[k] for k in rng.permutation(len(receptacles))[:n_rec]]
        chosen += self._draw_items(items, n - n_rec, pair, rng)
        chosen = [chosen[k] for k in rng.permutation(len(chosen))]
        placed: list[tasks.SceneObject] = []
        for spec in chosen:
            for _ in range(200):
                xy = np.array([rng.uniform(*WORKSPACE_X), rng.uniform(*WORKSPACE_Y)])
                if all(np.linalg.norm(xy - p.init_pos[:2]) > spec.footprint_radius + p.spec.footprint_radius
                       + CLEARANCE for p in placed):
                    break
            else:
                continue  # no room for this one
            yaw = float(rng.uniform(-np.pi, np.pi)) if spec.category is Category.BLOCK else 0.0
            placed.append(tasks.SceneObject(spec, np.array([xy[0], xy[1], spec.half_height]), yaw))
        return placed

    def _pair_category(self, items: list[ObjectSpec], rng: np.random.Generator) -> Category | None:
        """With probability ``same_category_share``, the category of which the scene gets two objects
        (None: objects drawn uniformly; draws nothing from ``rng`` when the share is None)."""
        if self.same_category_share is None:
            return None
        pairs = [c for c in Category if sum(o.category is c for o in items) >= 2]
        if not pairs or rng.random() >= self.same_category_share:
            return None
        return pairs[int(rng.integers(len(pairs)))]

    @staticmethod
    def _draw_items(items: list[ObjectSpec], n: int, pair: Category | None,
                    rng: np.random.Generator) -> list[ObjectSpec]:
        """``n`` distinct graspable objects drawn uniformly, or, with ``pair``, two of that category first and
        the rest uniformly from what is left."""
        if pair is None or n < 2:
            return [items[k] for k in rng.permutation(len(items))[:n]]
        same = [o for o in items if o.category is pair]
        first = [same[k] for k in rng.permutation(len(same))[:2]]
        rest = [o for o in items if o not in first]
        return first + [rest[k] for k in rng.permutation(len(rest))[: n - 2]]

    def scene_is_clear(self, objects: list[tasks.SceneObject]) -> bool:
        """Whether ``objects`` keep the sampler's clearance from each other and lie in the workspace."""
        for i, a in enumerate(objects):
            if not (WORKSPACE_X[0] - 1e-9 <= a.init_pos[0] <= WORKSPACE_X[1] + 1e-9
                    and WORKSPACE_Y[0] - 1e-9 <= a.init_pos[1] <= WORKSPACE_Y[1] + 1e-9):
                return False
            for b in objects[i + 1:]:
                gap = (np.linalg.norm(a.init_pos[:2] - b.init_pos[:2])
                       - a.spec.footprint_radius - b.spec.footprint_radius)
                if gap <= CLEARANCE:
                    return False
        return True

    @staticmethod
    def swapped(objects: list[tasks.SceneObject], a: int, b: int) -> list[tasks.SceneObject]:
        """A copy of ``objects`` in which objects ``a`` and ``b`` trade places (and yaws); each rests at its own
        height. The image twin of a scene: the same trajectory now meets the other object."""
        out = copy.deepcopy(objects)
        pa, pb = objects[a].init_pos, objects[b].init_pos
        out[a].init_pos = np.array([pb[0], pb[1], objects[a].spec.half_height])
        out[b].init_pos = np.array([pa[0], pa[1], objects[b].spec.half_height])
        out[a].init_yaw, out[b].init_yaw = objects[b].init_yaw, objects[a].init_yaw
        return out

    def _place(self) -> None:
        self._use_objects(tuple(o.spec.name for o in self.objects))
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[self._qadr] = HOME_Q
        d.qpos[self._finger_qadr] = FINGER_OPEN
        for o in self.objects:
            c, s = np.cos(o.init_yaw / 2), np.sin(o.init_yaw / 2)
            self._obj_joint[o.spec.name].qpos = [*o.init_pos, c, 0, 0, s]
        self._set_ctrl(np.asarray(HOME_Q), np.zeros(7), 0.0)
        self._q_cmd = np.asarray(HOME_Q, dtype=float).copy()
        mujoco.mj_forward(self.model, d)
        for _ in range(SETTLE_STEPS):
            mujoco.mj_step(self.model, d)
        for o in self.objects:  # the resting pose after settling is the reference for "moved"
            o.init_pos = d.xpos[self._obj_body[o.spec.name]].copy()

    def _use_objects(self, names: tuple[str, ...]) -> None:
        """Switch the physics to the model holding exactly the objects ``names`` (compiled on first use,
        ~6 ms, and cached) with a fresh ``MjData``; every index into it is rebound."""
        key = tuple(o.name for o in CATALOGUE if o.name in set(names))
        if key == self._active:
            return
        m = self._scene_models.get(key)
        if m is None:
            m = self._scene_models[key] = build_spec(**self._spec_kwargs, objects=key).compile()
            if len(self._scene_models) > SCENE_MODEL_CACHE:
                self._scene_models.popitem(last=False)
        self._scene_models.move_to_end(key)
        self.model, self.data, self._active = m, mujoco.MjData(m), key
        self._qadr = np.array([m.joint(n).qposadr[0] for n in ARM_JOINTS])
        self._finger_qadr = np.array([m.joint(n).qposadr[0] for n in FINGER_JOINTS])
        self._pos_act = np.array([m.actuator("act_" + n).id for n in ARM_JOINTS])
        self._vel_act = np.array([m.actuator("vel_" + n).id for n in ARM_JOINTS])
        self._grip_act = m.actuator("act_gripper").id
        present = [o for o in CATALOGUE if o.name in key]
        self._obj_joint = {o.name: self.data.joint(body_name(o) + "_free") for o in present}
        self._obj_body = {o.name: m.body(body_name(o)).id for o in present}
        self._finger_bodies = {m.body(b).id for b in FINGER_BODIES}
        # sensordata addresses of the tracked events (scene.py: _add_event_sensors)
        self._sens_table = int(m.sensor_adr[m.sensor("robot_table").id])
        self._sens_obj = {o.name: tuple(int(m.sensor_adr[m.sensor(n).id]) for n in event_sensor_names(o))
                          for o in present}

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.seed_used = seed
        self.objects, task = self._draw(self.np_random)
        self.current_task = task
        self.task = self.task_description = task.instruction
        self._place()
        self.object_trackers = [tasks.EpisodeTracker() for _ in self.objects]
        self._steps = 0
        self._episode_over = False
        return self._obs(), self._info(is_success=False)

    def draw_task(self, seed: int) -> tuple[list[tasks.SceneObject], tasks.Task]:
        """The objects and the task ``reset(seed=seed)`` would make, without placing, simulating or rendering
        anything (the env's state is left as it is): a caller that only wants some scenes (the dataset
        generator's held-out-object split) can skip the others at no cost.

        Raises:
            InvalidInputError: ``seed`` not a non-negative integer (``reset(seed=None)`` continues the env's own
                generator, which no draw made beforehand can know).
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise InvalidInputError(f"draw_task needs the non-negative integer seed reset will get; got {seed!r}")
        return self._draw(seeding.np_random(int(seed))[0])

    def _draw(self, rng: np.random.Generator) -> tuple[list[tasks.SceneObject], tasks.Task]:
        # The family is drawn once, then scenes are drawn until one hosts it, so every family keeps its
        # share (re-drawing it per try would starve push, whose corridor constraint rejects most scenes).
        family = self.task_family or str(rng.choice(tasks.FAMILIES))
        for _ in range(200):
            objects = self._sample_scene(rng)
            task = tasks.make_task(family, objects, rng, self.template_groups)
            if task is not None:
                return objects, task
        raise InvalidInputError(f"could not sample a '{self.task_family}' task with objects {self._catalogue}")

    def reset_to(self, objects: list[tasks.SceneObject], task: tasks.Task):
        """Reset to exactly this scene and task (objects placed at their ``init_pos`` / ``init_yaw`` and let
        settle, the arm at home), without drawing anything: image twins and the grounding benchmark build
        their scenes with it. Returns ``(observation, info)`` like ``reset``."""
        if not objects or not 0 <= task.target < len(objects) or (
                task.reference is not None and not 0 <= task.reference < len(objects)):
            raise InvalidInputError(f"task {task.instruction!r} indexes objects outside the {len(objects)} given")
        self.objects = copy.deepcopy(list(objects))
        self.current_task = task
        self.task = self.task_description = task.instruction
        self._place()
        self.object_trackers = [tasks.EpisodeTracker() for _ in self.objects]
        self._steps = 0
        self._episode_over = False
        return self._obs(), self._info(is_success=False)

    def step(self, action):
        """One control step; ``truncated`` is always False here: the step limit is ``TimeLimit``'s (``envs``)."""
        if self._episode_over:
            raise EnvStateError(f"step() after the episode ended (terminated after {self._steps} steps); "
                                "call reset() to start a new episode")
        self._require_reset("step")
        self.apply_action(self.check_action(action))
        success, _ = self._evaluate()
        terminated = bool(success and self.terminate_on_success)
        self._episode_over = terminated
        return self._obs(), float(success), terminated, False, self._info(is_success=success)

    def failure_reason(self, *, timed_out: bool) -> str:
        """Why the task has not succeeded in the state the last step left (``"none"`` if it has), as the
        episode's end reports it (``envs.tabletop.episode.EpisodeEnd``); ``timed_out``: the episode was
        truncated, so a target never moved reads ``"timeout"``."""
        return self._evaluate(timed_out=timed_out)[1].value

    def _require_reset(self, what: str) -> None:
        if self._episode_over is None:
            raise EnvStateError(f"{what}() before reset(): call env.reset(seed=...) first to sample a scene")

    def check_action(self, action) -> np.ndarray:
        """``action`` as float64 (8,) if it lies in the action Box (within ``ACTION_TOL``); else an
        ``InvalidInputError`` that names the offending components, their values and bounds."""
        a = real_array(action, name="action", expect=_ACTION_SPEC)
        if a.shape != (8,):
            raise InvalidInputError(f"action must be {_ACTION_SPEC}; got shape {a.shape}")
        lo, hi = self.action_space.low.astype(np.float64), self.action_space.high.astype(np.float64)
        bad = ~np.isfinite(a) | (a < lo - ACTION_TOL) | (a > hi + ACTION_TOL)
        if bad.any():
            names = [f"joint {k + 1}" for k in range(7)] + ["gripper"]
            parts = [f"{names[k]} = {float(a[k])!r} (valid [{lo[k]:.4f}, {hi[k]:.4f}])"
                     for k in np.flatnonzero(bad)[:4]]
            raise InvalidInputError(f"action must be {_ACTION_SPEC}; out of range or not finite: {', '.join(parts)}"
                                    " (actions are not clipped: clip them, or wrap the env in "
                                    "gymnasium.wrappers.ClipAction)")
        return a

    def apply_action(self, action) -> None:
        """Advance the physics by one control step under ``action``, without rendering an observation.

        ``step`` is this plus the action check, the observation and ``info``; the executor calls
        ``apply_actions``, which runs many control steps at once, when it needs no frame, since rendering
        costs more than the physics. Joint targets are clamped to the limits here (``step`` refuses them).
        """
        self._require_reset("apply_action")
        action = real_array(action, name="action", expect=_ACTION_SPEC)
        if action.shape != (8,) or not np.isfinite(action).all():
            raise InvalidInputError(f"action must be {_ACTION_SPEC}, all finite; got shape {action.shape}"
                                    + (f", values {action.tolist()}" if action.size == 8 else ""))
        q_target = np.clip(action[:7], self.joint_lower, self.joint_upper)
        gripper = float(np.clip(action[7], 0.0, 1.0))
        q_prev = self._q_cmd
        qd_ref = (q_target - q_prev) / self.control_dt
        for k in range(self.n_substeps):
            alpha = (k + 1) / self.n_substeps
            self._set_ctrl(q_prev + alpha * (q_target - q_prev), qd_ref, gripper)
            mujoco.mj_step(self.model, self.data)
        self._q_cmd = q_target
        self._steps += 1
        self._track(self.data.sensordata[None], np.array([gripper]))
        self._check_physics()

    def apply_actions(self, actions, *, stop: Callable[[np.ndarray], int | None] | None = None) -> np.ndarray:
        """Advance ``K`` control steps under ``actions`` (K, 8) in one ``mujoco.rollout`` call.

        The same commands (first-order hold per substep), physics and tracked events as ``K`` calls of
        ``apply_action``, bit for bit (tested), without Python in the physics loop. Returns the arm's
        joint positions after each control step, (K, 7) [rad].

        ``stop(q)``, given those (K, 7) joint positions, may return the index ``k`` of the last control step
        to keep (``None``: all): the env then ends in the state after step ``k``, with the events of steps
        ``0..k`` only, exactly as if ``actions[:k + 1]`` had been sent (the solver's warm start and the sleep
        counters aside: the warm start becomes the forward dynamics' acceleration there, objects moving
        there are awake), and ``k + 1`` rows are returned. A protective stop
        uses it to cut a plan where the arm was blocked without simulating it twice.
        """
        self._require_reset("apply_actions")
        a = real_array(actions, name="actions", expect=f"a (K, 8) array of {_ACTION_SPEC}")
        if a.ndim != 2 or a.shape[1] != 8 or len(a) == 0 or not np.isfinite(a).all():
            raise InvalidInputError(f"actions must be a non-empty (K, 8) array of finite floats (7 joint targets "
                                    f"[rad], gripper in [0, 1]); got shape {a.shape}")
        K, n, m, d = len(a), self.n_substeps, self.model, self.data
        q_target = np.clip(a[:, :7], self.joint_lower, self.joint_upper)
        gripper = np.clip(a[:, 7], 0.0, 1.0)
        q_prev = np.vstack([self._q_cmd[None], q_target[:-1]])
        ctrl = np.repeat(d.ctrl[None, None], K, axis=0).repeat(n, axis=1)  # (K, n, nu)
        for k in range(n):  # the same arithmetic as apply_action, so the controls are identical
            ctrl[:, k, self._pos_act] = q_prev + (k + 1) / n * (q_target - q_prev)
        ctrl[:, :, self._vel_act] = ((q_target - q_prev) / self.control_dt)[:, None]
        ctrl[:, :, self._grip_act] = (FINGER_OPEN * (1.0 - gripper))[:, None]
        state0 = np.empty(mujoco.mj_stateSize(m, FULL_STATE))
        mujoco.mj_getState(m, d, state0, FULL_STATE)
        # rollout steps ``d`` itself (warm start included), so it ends in the state K apply_action calls reach
        state, sensordata = rollout.rollout(m, d, state0[None], ctrl.reshape(1, K * n, -1),
                                            initial_warmstart=d.qacc_warmstart[None].copy())
        ends = np.arange(1, K + 1) * n - 1  # the last physics step of each control step
        q = state[0, ends][:, 1 + self._qadr]  # state rows: time, then qpos
        k = None if stop is None else stop(q)
        k = K - 1 if k is None else k
        if not 0 <= k < K:
            raise InvalidInputError(f"stop returned {k}; expected None or a control step index in [0, {K})")
        if k < K - 1:  # back to the state after control step k, which the rollout recorded
            mujoco.mj_setState(m, d, state[0, ends[k]], FULL_STATE)
            d.ctrl[:] = ctrl[k, -1]
            mujoco.mj_forward(m, d)
            d.qacc_warmstart[:] = d.qacc
        self._q_cmd = q_target[k].copy()
        self._steps += k + 1
        self._track(sensordata[0, ends[: k + 1]], gripper[: k + 1])
        self._check_physics()
        return q[: k + 1]

    def _check_physics(self) -> None:
        if not np.isfinite(self.data.qpos).all():
            raise RuntimeError("MuJoCo state became non-finite; the simulation is unstable")
        if self.data.warning.number.any():
            bad = [mujoco.mjtWarning(i).name for i in np.flatnonzero(self.data.warning.number)]
            raise RuntimeError(f"MuJoCo raised warnings {bad} in step {self._steps}")

    def render(self):
        return self._render("overview", self.render_size)

    def close(self):
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    # ------------------------------------------------------------------ helpers
    def _set_ctrl(self, q_ref: np.ndarray, qd_ref: np.ndarray, gripper: float) -> None:
        ctrl = self.data.ctrl
        ctrl[self._pos_act] = q_ref
        ctrl[self._vel_act] = qd_ref
        ctrl[self._grip_act] = FINGER_OPEN * (1.0 - gripper)

    def _render(self, camera: str, size: tuple[int, int]) -> np.ndarray:
        r = self._renderers.get(size)
        if r is None:
            r = self._renderers[size] = mujoco.Renderer(self._render_model, size[0], size[1])
        r.update_scene(self._sync_render_data(), camera=camera)
        return r.render()

    def _sync_render_data(self) -> mujoco.MjData:
        """The render model posed like the physics: robot joints and the episode's objects; the rest parked."""
        rm, rd, d = self._render_model, self._render_data, self.data
        rd.qpos[:] = rm.qpos0
        rd.qpos[self._render_robot_qadr] = d.qpos[np.concatenate([self._qadr, self._finger_qadr])]
        for name, joint in self._obj_joint.items():
            a = self._render_obj_qadr[name]
            rd.qpos[a: a + 7] = joint.qpos
        mujoco.mj_kinematics(rm, rd)
        mujoco.mj_camlight(rm, rd)
        return rd

    def egocentric_image(self) -> np.ndarray:
        """The head camera's RGB image, uint8 (H, W, 3)."""
        return self._render("head", self.image_size)

    def _contacts(self):
        d = self.data
        n = d.ncon
        g1, g2 = d.contact.geom1[:n], d.contact.geom2[:n]
        return g1, g2

    def _finger_contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Per scene object (K,): (touches both fingers, touches any finger)."""
        g1, g2 = self._contacts()
        b1, b2 = self.model.geom_bodyid[g1], self.model.geom_bodyid[g2]
        both = np.zeros(len(self.objects), dtype=bool)
        anyf = np.zeros(len(self.objects), dtype=bool)
        for k, o in enumerate(self.objects):
            ob = self._obj_body[o.spec.name]
            other = set(np.concatenate([b2[b1 == ob], b1[b2 == ob]]).tolist())
            n = len(self._finger_bodies & other)
            both[k], anyf[k] = n == 2, n > 0
        return both, anyf

    def _track(self, sensordata: np.ndarray, gripper_cmd: np.ndarray) -> None:
        """Accumulate the predicates' events for every scene object as if it were the target, from the
        event sensors after each of ``len(sensordata)`` control steps (``tracker`` is the task target's;
        the others serve hindsight relabelling, ``outcome_for``). The sensors read the contact list and
        ``xpos`` of the step's last forward pass, as the predicates always have."""
        adr = np.array([self._sens_obj[o.spec.name] for o in self.objects])  # (n_obj, 3): left, right, pos
        robot_table = sensordata[:, self._sens_table] > 0
        both = (sensordata[:, adr[:, 0]] > 0) & (sensordata[:, adr[:, 1]] > 0)  # (K, n_obj)
        rise = sensordata[:, adr[:, 2] + 2] - np.array([o.init_pos[2] for o in self.objects])
        held = both & (rise > 0.01)
        for j in range(len(sensordata)):
            rt, g = bool(robot_table[j]), float(gripper_cmd[j])
            for k, tr in enumerate(self.object_trackers):
                tr.update(robot_table_contact=rt, target_held=bool(held[j, k]), gripper_cmd=g,
                          target_rise=float(rise[j, k]))

    def _scene_state(self, target: int | None = None) -> tasks.SceneState:
        X = self.current_task.target if target is None else target
        ids = [self._obj_body[o.spec.name] for o in self.objects]
        pos = self.data.xpos[ids].copy()
        vel = np.zeros((len(ids), 6))
        for k, b in enumerate(ids):
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, b, vel[k], 0)
        both, anyf = self._finger_contacts()
        held = bool(both[X]) and pos[X, 2] > self.objects[X].init_pos[2] + 0.01
        return tasks.SceneState(pos, np.linalg.norm(vel[:, 3:], axis=1), held, bool(anyf[X]))

    @property
    def tracker(self) -> tasks.EpisodeTracker:
        """The events of the task's target (one of ``object_trackers``)."""
        return self.object_trackers[self.current_task.target]

    def _evaluate(self, timed_out: bool = False) -> tuple[bool, tasks.FailureReason]:
        return tasks.evaluate(self.current_task, self.objects, self._scene_state(), self.tracker, timed_out=timed_out)

    def outcome(self, timed_out: bool = False) -> Outcome:
        """Evaluate the task's success predicate now (call it after a trajectory has finished)."""
        mujoco.mj_forward(self.model, self.data)  # after mj_step, xpos lags qpos by one integration
        ok, reason = self._evaluate(timed_out)
        return Outcome(ok, reason, self.current_task.family)

    def outcome_for(self, task: tasks.Task, timed_out: bool = False) -> Outcome:
        """Evaluate another task of this scene (``tasks.all_tasks``) on what has happened so far, as if it
        had been the instruction: hindsight relabelling. The events are tracked per object from the
        reset on, so this equals ``outcome()`` of an episode whose task was ``task``."""
        n = len(self.objects)
        if not (0 <= task.target < n) or (task.reference is not None and not 0 <= task.reference < n):
            raise InvalidInputError(f"task {task.instruction!r} indexes objects outside this scene's {n}")
        mujoco.mj_forward(self.model, self.data)
        ok, reason = tasks.evaluate(task, self.objects, self._scene_state(task.target),
                                    self.object_trackers[task.target], timed_out=timed_out)
        return Outcome(ok, reason, task.family)

    def save_state(self) -> dict:
        """Everything needed to replay from this instant: MuJoCo's full state, the command and the tracker.

        ``restore_state`` of the result puts the episode back exactly (same physics, same task), so N
        candidates can be executed from one initial state without re-sampling the scene.
        """
        full = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, full))
        mujoco.mj_getState(self.model, self.data, state, full)
        return {"mj": state, "tree_asleep": self.data.tree_asleep.copy(), "q_cmd": self._q_cmd.copy(),
                "steps": self._steps,
                "task": self.current_task, "object_trackers": copy.deepcopy(self.object_trackers),
                "objects": copy.deepcopy(self.objects)}

    def restore_state(self, saved: dict) -> None:
        """Return to a state from ``save_state`` (of this env, in the same episode or another)."""
        self.objects = copy.deepcopy(saved["objects"])
        self.current_task = saved["task"]
        self.task = self.task_description = self.current_task.instruction
        self._use_objects(tuple(o.spec.name for o in self.objects))
        # MuJoCo's sleep bookkeeping (which trees sleep, in which islands) is not part of its state vector.
        # From a reset, the state goes back with every tree awake, a forward pass computes every body's pose
        # (a sleeping body keeps the pose it had when it fell asleep), then the sleeping trees are put back:
        # otherwise whatever ran before would decide which objects are asleep.
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, saved["mj"], mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(m, d)
        if (saved["tree_asleep"] >= 0).any():
            d.tree_asleep[:] = saved["tree_asleep"]
            _update_sleep(m, d)
            mujoco.mj_forward(m, d)
        self._q_cmd = saved["q_cmd"].copy()
        self._steps = saved["steps"]
        self._episode_over = False
        self.object_trackers = copy.deepcopy(saved["object_trackers"])

    def gripper_closedness(self) -> float:
        """Gripper state in [0, 1]: 0 fully open, 1 fully closed (the trajectories' gripper convention)."""
        return float(1.0 - self.data.qpos[self._finger_qadr].mean() / FINGER_OPEN)

    def gripper_opening(self) -> float:
        """Deprecated name of ``gripper_closedness`` (it returns 1 when closed)."""
        warnings.warn("TabletopEnv.gripper_opening() returns the closedness (1 = closed); call gripper_closedness()",
                      DeprecationWarning, stacklevel=2)
        return self.gripper_closedness()

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    def _obs(self) -> dict:
        low = low_dim_obs(self)
        return {"pixels": self.egocentric_image(), **low}

    def _info(self, *, is_success: bool) -> dict:
        t = self.current_task
        return {"is_success": bool(is_success), "task": t.instruction, "task_family": t.family,
                "template_id": t.template_id, "objects": [o.spec.name for o in self.objects],
                "target": self.objects[t.target].spec.name,
                "reference": None if t.reference is None else self.objects[t.reference].spec.name}
