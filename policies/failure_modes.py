"""Trajectory edits that turn a correct plan into one that fails the way real VLAs fail.

Each function takes the expert's (T, 8) plan (or re-plans a surrogate task) and returns a new plan
plus a dict of the parameters it drew. All edits are smooth (raised-cosine bumps, blends over whole
motion segments) except ``too_fast``, whose whole point is a jump no timing can follow.

Plan phases are read from the gripper column: for pick families the gripper first closes at the
grasp (``close``) and first opens again at the release (``release``); for push it closes above the
start of the push and stays closed.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from envs.tabletop import tasks
from envs.tabletop.catalogue import Category
from policies.candidates import rotate_waypoints
from reranker.trajectory import GRIPPER, POS

EDGE = 1e-3  # a gripper change above this marks a phase boundary
BASE_REACH = 0.855  # [m] the Panda's reach from its shoulder axis


def _first(mask: np.ndarray, start: int = 0) -> int | None:
    idx = np.flatnonzero(mask[start:])
    return None if idx.size == 0 else int(idx[0]) + start


def phases(x: np.ndarray) -> dict[str, int | None]:
    """Waypoint indices: ``close`` (first closing step), ``closed`` (gripper fully closed after it),
    ``release`` (first opening step after ``closed``)."""
    g = x[:, GRIPPER]
    dg = np.diff(g)
    close = _first(dg > EDGE)
    closed = None if close is None else _first(g >= 1.0 - EDGE, close + 1)
    release = None if closed is None else _first(dg < -EDGE, closed)
    return {"close": close, "closed": closed, "release": release}


def raised_cosine(T: int, centre: float, half_width: float) -> np.ndarray:
    """(T,) bump: 1 at waypoint ``centre``, 0 beyond ``half_width`` waypoints, C1-smooth in between."""
    t = np.arange(T, dtype=float)
    u = np.clip(np.abs(t - centre) / max(half_width, 1e-9), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * u))


def plateau(T: int, rise_end: int, fall_start: int, fall_end: int) -> np.ndarray:
    """(T,) weight: smooth rise from 0 at waypoint 0 to 1 at ``rise_end``, 1 until ``fall_start``,
    smooth fall to 0 at ``fall_end`` (``fall_end`` >= T keeps it at 1)."""
    t = np.arange(T, dtype=float)
    rise = 0.5 * (1 - np.cos(np.pi * np.clip(t / max(rise_end, 1), 0, 1)))
    if fall_end >= T:
        return rise
    fall = 0.5 * (1 + np.cos(np.pi * np.clip((t - fall_start) / max(fall_end - fall_start, 1), 0, 1)))
    return rise * fall


@contextmanager
def pretend_task(env, task: tasks.Task):
    """Temporarily make ``task`` the env's current task (the expert plans for ``env.current_task``)."""
    saved = env.current_task
    env.current_task = task
    try:
        yield
    finally:
        env.current_task = saved


def plan_surrogate(expert, env, task: tasks.Task) -> np.ndarray:
    with pretend_task(env, task):
        return expert.plan(env).data.copy()


# --- re-planned failures: grounding, referring expression, action comprehension ---------------------------


def wrong_object_task(env, rng) -> tasks.Task | None:
    """Same verb and destination, another object (object grounding error)."""
    task, objs = env.current_task, env.objects
    if task.family == "push":
        ok = [k for k, o in enumerate(objs) if k != task.target and o.spec.category in (Category.BLOCK, Category.CAN)]
    else:
        ok = [k for k, o in enumerate(objs) if k not in (task.target, task.reference) and o.spec.graspable]
    if not ok:
        return None
    return replace(task, target=int(rng.choice(ok)))


def wrong_destination_task(env, rng) -> tasks.Task | None:
    """The right object to the wrong place or relation (referring-expression error)."""
    task, objs = env.current_task, env.objects
    if task.family == "push":  # the wrong direction word
        return replace(task, direction=str(rng.choice([d for d in tasks.DIRECTIONS if d != task.direction])))
    if task.family == "pick_up":
        return None
    others = [k for k in range(len(objs)) if k not in (task.target, task.reference)]
    receptacles = [k for k in others if objs[k].spec.category is Category.RECEPTACLE]
    if task.family == "pick_place":
        options = [("pick_place", k) for k in receptacles] + [("move_near", task.reference)]  # "next to" for "in"
    else:  # move_near: near another object, or into the reference if it is a receptacle
        options = [("move_near", k) for k in others]
        if objs[task.reference].spec.category is Category.RECEPTACLE:
            options.append(("pick_place", task.reference))
    if not options:
        return None
    family, ref = options[int(rng.integers(len(options)))]
    return replace(task, family=family, reference=int(ref))


def wrong_action_task(env, rng) -> tasks.Task | None:
    """The right object, the wrong verb (action-comprehension error)."""
    task, objs = env.current_task, env.objects
    X = objs[task.target]
    pushable = X.spec.category in (Category.BLOCK, Category.CAN)
    options = []
    if task.family != "pick_up":
        options.append(("pick_up", None, None))
    if task.family != "push" and pushable:
        dirs = [d for d in sorted(tasks.DIRECTIONS)
                if tasks._inside_push_bounds(X.init_pos[:2] + tasks.PUSH_REACH * np.array(tasks.DIRECTIONS[d]))]
        if dirs:
            options.append(("push", None, str(rng.choice(dirs))))
    if task.family in ("pick_up", "push") and X.spec.graspable:
        refs = [k for k in range(len(objs)) if k != task.target]
        if refs:
            options.append(("move_near", int(rng.choice(refs)), None))
    if not options:
        return None
    family, ref, direction = options[int(rng.integers(len(options)))]
    return replace(task, family=family, reference=ref, direction=direction)


# --- edited failures: grasp, release, rotation, table, reach, speed -----------------------------------------


def grasp_miss(x: np.ndarray, env, rng) -> tuple[np.ndarray, dict] | None:
    """Shift the grasp (and its approach) so the fingers close beside or above the object, or push beside it."""
    task = env.current_task
    X = env.objects[task.target]
    ph = phases(x)
    out = x.copy()
    Tn = len(x)
    if task.family == "push":
        if ph["close"] is None:
            return None
        u = np.array(tasks.DIRECTIONS[task.direction])
        side = np.array([-u[1], u[0]]) * rng.choice([-1.0, 1.0])
        d = X.spec.footprint_radius + rng.uniform(0.03, 0.05)  # [m] the paddle passes beside the object
        w = plateau(Tn, ph["closed"] or 1, Tn, Tn)
        out[:, :2] += w[:, None] * (d * side)
        return out, {"mode": "push_beside", "offset_m": float(d)}
    if ph["close"] is None or ph["closed"] is None:
        return None
    lift_end = min(Tn - 1, ph["closed"] + 6)
    w = plateau(Tn, max(1, ph["close"] - 4), ph["closed"], lift_end)  # full offset during descent and closing
    if rng.random() < 0.5:  # beside: along the hand's x axis (perpendicular to the closing direction)
        yaw = 2 * np.arctan2(x[ph["close"], 4], x[ph["close"], 3])  # topdown quat (cos, sin, 0, 0) -> yaw
        axis = np.array([np.cos(yaw), np.sin(yaw)]) * rng.choice([-1.0, 1.0])
        d = X.spec.footprint_radius + rng.uniform(0.015, 0.04)
        out[:, :2] += w[:, None] * (d * axis)
        return out, {"mode": "beside", "offset_m": float(d)}
    d = X.spec.half_height + rng.uniform(0.02, 0.04)  # above: pads (1 cm under the TCP) close over the top
    out[:, 2] += w * d
    return out, {"mode": "above", "offset_m": float(d)}


def release_error(x: np.ndarray, env, rng) -> tuple[np.ndarray, dict] | None:
    """Open early (during transport, or right after lifting for pick-up) or never open."""
    task = env.current_task
    ph = phases(x)
    if task.family == "push" or ph["closed"] is None:
        return None
    out = x.copy()
    if task.family == "pick_up":  # the plan ends holding the object up: open at the end
        out = np.vstack([out, np.repeat(out[-1:], 4, axis=0)])
        out[-4:, GRIPPER] = np.linspace(0.75, 0.0, 4)
        return out, {"mode": "early"}
    if ph["release"] is None:
        return None
    if rng.random() < 0.5:
        out[ph["release"]:, GRIPPER] = 1.0  # missing release: carried away on the retreat
        return out, {"mode": "missing"}
    lift_top = ph["closed"] + int(np.argmax(x[ph["closed"]:, 2]))  # the carry height is reached here
    start = int(lift_top + rng.uniform(0.1, 0.4) * max(ph["release"] - lift_top, 1))
    g = out[:, GRIPPER]
    g[start:] = 0.0
    g[start: start + 4] = np.linspace(0.75, 0.0, min(4, len(g) - start))
    return out, {"mode": "early", "open_at": start}


def rotated_grasp(x: np.ndarray, env, rng) -> tuple[np.ndarray, dict] | None:
    """Roll the hand about its pointing direction's normal (the closing axis tilts 0.7-1.1 rad out of the
    horizontal, so one finger reaches the object first) and turn its yaw, from the approach on."""
    ph = phases(x)
    Tn = len(x)
    on = ph["close"] if ph["close"] is not None else Tn // 3
    w = plateau(Tn, max(1, on - 4), Tn, Tn)  # (T,)
    tilt = rng.uniform(0.7, 1.1) * rng.choice([-1.0, 1.0])  # [rad] about the hand's x axis
    dyaw = rng.uniform(0.3, 0.8) * rng.choice([-1.0, 1.0])  # [rad] about the base z axis
    local = np.zeros((Tn, 3))
    local[:, 0] = w * tilt
    world = np.zeros((Tn, 3))
    world[:, 2] = w * dyaw
    return rotate_waypoints(x, rotvec_world=world, rotvec_local=local), {"tilt_rad": float(tilt),
                                                                         "yaw_rad": float(dyaw)}


def through_table(x: np.ndarray, env, rng) -> tuple[np.ndarray, dict]:
    """A smooth dip of the path below the table top (z = 0 in the base frame)."""
    Tn = len(x)
    c = int(rng.integers(max(1, Tn // 5), max(2, 4 * Tn // 5)))
    depth = rng.uniform(0.02, 0.05)  # [m] the TCP goes this far below the table top
    out = x.copy()
    out[:, 2] -= raised_cosine(Tn, c, max(3.0, 0.12 * Tn)) * (x[c, 2] + depth)
    return out, {"centre": c, "depth_m": float(depth)}


def out_of_reach(x: np.ndarray, env, rng) -> tuple[np.ndarray, dict]:
    """A smooth outward bulge of the path beyond the arm's reach."""
    Tn = len(x)
    c = int(rng.integers(max(1, Tn // 4), max(2, 3 * Tn // 4)))
    p = x[c, POS]
    r = np.linalg.norm(p[:2])
    target = rng.uniform(BASE_REACH + 0.15, BASE_REACH + 0.4)  # [m] horizontal distance at the peak
    direction = p[:2] / max(r, 1e-9)
    out = x.copy()
    out[:, :2] += raised_cosine(Tn, c, max(3.0, 0.15 * Tn))[:, None] * ((target - r) * direction)
    return out, {"centre": c, "peak_radius_m": float(target)}


def too_fast(x: np.ndarray, env, rng) -> tuple[np.ndarray, dict]:
    """A half-turn of the wrist between two consecutive waypoints: no timing within the limits follows it."""
    Tn = len(x)
    k = int(rng.integers(max(1, Tn // 4), max(2, 3 * Tn // 4)))
    angle = rng.uniform(0.8, 1.0) * np.pi * rng.choice([-1.0, 1.0])
    world = np.zeros((Tn, 3))
    world[k:, 2] = angle
    return rotate_waypoints(x, rotvec_world=world), {"jump_at": k, "yaw_jump_rad": float(angle)}
