"""Random and adversarial candidates that probe the feasibility filter and the timed plan (no env needed).

Each generator draws one ``(T, 8)`` trajectory for a robot from a start configuration ``q0`` with an explicit
``np.random.Generator``. They aim at the edges of every rule rather than at plausible tasks:

============== =========================================================================================
kind           what it draws
============== =========================================================================================
``joint_walk``  FK of a smooth random joint path from ``q0`` (steps up to ``0.05-0.3 rad``), gripper toggled
``graze``       a Cartesian line from FK(q0) (turning up to 0.6 rad about the vertical) down to a TCP height in
                [-0.005, 0.04] m over the table (the fingertips reach the 5 mm margin near +0.016 m from above),
                a grasp there, back up 15 cm
``skim``        a descent to 6 cm over the table, then 2-3 waypoints 10-50 mm over it, 7-45 cm apart: the
                joint-linear segments between them sag or bulge, so contacts lie between waypoints
``far_joint``   FK of a joint path towards a uniform random configuration (self-collision, limits)
``near_limit``  FK of a joint path that ends 0-0.05 rad from a random joint's limit
``reach``       a Cartesian line towards a point 0.6-1.4 m from the base (out of reach past ~0.9 m)
``flip``        a feasible joint walk with one waypoint rotated by pi about the tool axis (a wrist flip)
============== =========================================================================================

``generate(robot, q0, n, rng)`` draws ``n`` of them in a fixed cycle of kinds (so every batch has all).
``dip(robot, distances, rng, which)`` draws a joint *segment* whose ends are clear and whose middle grazes the
table or the robot itself within 3 mm of the margin: the cases only a swept test decides.
``corners(robot, distances, rng)`` draws a start over the table and a joint-space walk just above the margin:
the cases whose blended timing may cut below the checked path.

``AdversarialScorer`` is a scorer for ``reranker.Reranker`` that ranks first exactly what must never win.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from reranker.feasibility import FeasibilityChecker
from reranker.ik import solve_path_ik_reference
from reranker.robots import Robot

KINDS = ("joint_walk", "graze", "skim", "far_joint", "near_limit", "reach", "flip")
MARGIN_Q = 0.03  # [rad] joint paths stay this far inside the limits, except near_limit


def _fk_path(robot: Robot, q: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """``(T, 8)``: FK of every configuration of ``q (T, nq)`` and the gripper column."""
    return np.column_stack([np.array([robot.fk_xyzquat(qt) for qt in q]), gripper])


def _toggle(T: int, rng: np.random.Generator) -> np.ndarray:
    """A gripper column that closes at a random waypoint (or stays open)."""
    g = np.zeros(T)
    if rng.random() < 0.5 and T > 3:
        g[int(rng.integers(1, T - 1)):] = 1.0
    return g


def _joint_line(robot: Robot, q0: np.ndarray, q1: np.ndarray, T: int) -> np.ndarray:
    return q0 + (np.arange(1, T + 1) / T)[:, None] * (q1 - q0)


def joint_walk(robot: Robot, q0: np.ndarray, rng: np.random.Generator, T: int | None = None) -> np.ndarray:
    T = int(rng.integers(4, 17)) if T is None else T
    step = rng.uniform(0.05, 0.3)
    knots = rng.normal(0.0, step, (4, robot.nq))
    dq = np.array([np.interp(np.linspace(0, 3, T), np.arange(4), knots[:, j]) for j in range(robot.nq)]).T
    q = np.clip(q0 + np.cumsum(dq, axis=0) / np.sqrt(T), robot.q_lower + MARGIN_Q, robot.q_upper - MARGIN_Q)
    return _fk_path(robot, q, _toggle(T, rng))


def graze(robot: Robot, q0: np.ndarray, rng: np.random.Generator, T: int | None = None) -> np.ndarray:
    T = int(rng.integers(6, 17)) if T is None else T
    start = robot.fk(q0)
    yaw = rng.uniform(-0.6, 0.6)  # [rad] about the world z, spread over the descent
    bottom = np.array([rng.uniform(0.35, 0.65), rng.uniform(-0.3, 0.3), rng.uniform(-0.005, 0.04)])
    k = T // 2
    s = np.concatenate([np.arange(1, k + 1) / k, np.ones(T - k)])  # (T,) progress of the descent
    P = start.translation + s[:, None] * (bottom - start.translation)
    P[k + 1:, 2] += np.arange(1, T - k) / max(T - k - 1, 1) * 0.15  # back up 15 cm
    R = [pin.exp3(np.array([0.0, 0.0, yaw * si])) @ start.rotation for si in s]
    quat = np.array([pin.SE3ToXYZQUAT(pin.SE3(Rt, np.zeros(3)))[3:] for Rt in R])
    g = np.zeros(T)
    g[k + 1:] = 1.0 if rng.random() < 0.7 else 0.0
    return np.column_stack([P, quat, g])


def skim(robot: Robot, q0: np.ndarray, rng: np.random.Generator, T: int | None = None) -> np.ndarray:
    n_low = int(rng.integers(2, 4)) if T is None else max(T - 6, 2)
    start = robot.fk(q0)
    a = np.array([rng.uniform(0.35, 0.6), rng.uniform(-0.25, 0.25)])
    heading = rng.uniform(-np.pi, np.pi)
    b = a + rng.uniform(0.15, 0.45) * np.array([np.cos(heading), np.sin(heading)])
    above = np.r_[a, 0.06]
    descent = start.translation + (np.arange(1, 7) / 6)[:, None] * (above - start.translation)  # 6 waypoints
    s = np.arange(n_low) / (n_low - 1)
    low = np.column_stack([a + s[:, None] * (b - a), rng.uniform(0.01, 0.05, n_low)])  # [m] sparse, low
    P = np.vstack([descent, low])
    quat = pin.SE3ToXYZQUAT(start)[3:]
    return np.column_stack([P, np.tile(quat, (len(P), 1)), np.zeros(len(P))])


def far_joint(robot: Robot, q0: np.ndarray, rng: np.random.Generator, T: int | None = None) -> np.ndarray:
    T = int(rng.integers(6, 17)) if T is None else T
    q1 = rng.uniform(robot.q_lower + MARGIN_Q, robot.q_upper - MARGIN_Q)
    q1 = q0 + rng.uniform(0.1, 0.6) * (q1 - q0)
    return _fk_path(robot, _joint_line(robot, q0, q1, T), _toggle(T, rng))


def near_limit(robot: Robot, q0: np.ndarray, rng: np.random.Generator, T: int | None = None) -> np.ndarray:
    T = int(rng.integers(4, 13)) if T is None else T
    j = int(rng.integers(robot.nq))
    q1 = q0 + rng.normal(0.0, 0.1, robot.nq)
    upper = rng.random() < 0.5
    gap = rng.uniform(0.0, 0.05)
    q1[j] = robot.q_upper[j] - gap if upper else robot.q_lower[j] + gap
    q1 = np.clip(q1, robot.q_lower, robot.q_upper)
    return _fk_path(robot, _joint_line(robot, q0, q1, T), _toggle(T, rng))


def reach(robot: Robot, q0: np.ndarray, rng: np.random.Generator, T: int | None = None) -> np.ndarray:
    T = int(rng.integers(4, 13)) if T is None else T
    start = robot.fk_xyzquat(q0)
    angle = rng.uniform(-np.pi / 2, np.pi / 2)
    target = rng.uniform(0.6, 1.4) * np.array([np.cos(angle), np.sin(angle), 0.0]) + [0.0, 0.0, rng.uniform(0.1, 0.6)]
    P = start[:3] + (np.arange(1, T + 1) / T)[:, None] * (target - start[:3])
    return np.column_stack([P, np.tile(start[3:], (T, 1)), np.zeros(T)])


def flip(robot: Robot, q0: np.ndarray, rng: np.random.Generator, T: int | None = None) -> np.ndarray:
    x = joint_walk(robot, q0, rng, T)
    t = int(rng.integers(1, len(x)))
    R = pin.Quaternion(x[t, 6], *x[t, 3:6]).toRotationMatrix() @ pin.rpy.rpyToMatrix(0.0, 0.0, np.pi)
    x[t, 3:7] = pin.SE3ToXYZQUAT(pin.SE3(R, x[t, :3]))[3:]
    return x


GENERATORS = {"joint_walk": joint_walk, "graze": graze, "skim": skim, "far_joint": far_joint, "near_limit": near_limit,
              "reach": reach, "flip": flip}


def generate(robot: Robot, q0: np.ndarray, n: int, rng: np.random.Generator,
             kinds: tuple[str, ...] = KINDS) -> list[tuple[str, np.ndarray]]:
    """``n`` (kind, trajectory) pairs from ``q0``, the kinds in a fixed cycle."""
    return [(kinds[i % len(kinds)], GENERATORS[kinds[i % len(kinds)]](robot, q0, rng)) for i in range(n)]


def dip(robot: Robot, distances, rng: np.random.Generator, which: str = "scene", margin: float = 0.005,
        max_tries: int = 200) -> np.ndarray:
    """A joint segment ``(2, nq)`` whose two ends are clear (every distance >= ``margin`` + 2 mm) but whose
    middle configuration comes within -3 to +3 mm of ``margin`` from the table (``which="scene"``) or from the
    robot itself (``"self"``): only a swept test can tell. ``distances(q) -> (self (P,), scene (S,))`` [m] is
    the judge (``ReferenceChecker.distances``). The middle is found by bisection between a configuration in
    contact and one clear of it.
    """
    lo, hi = robot.q_lower + MARGIN_Q, robot.q_upper - MARGIN_Q
    k = 1 if which == "scene" else 0

    def d(q):
        return distances(q)[k].min(initial=np.inf)

    for _ in range(max_tries):
        if which == "scene":  # the hand 1 cm into the table and 5 cm above it, tilted a little
            tilt = pin.exp3(np.r_[rng.normal(0.0, 0.2, 2), rng.uniform(-np.pi, np.pi)])
            R = tilt @ robot.fk(robot.q_start).rotation
            p = np.array([rng.uniform(0.3, 0.65), rng.uniform(-0.3, 0.3), -0.01])
            rows = [np.r_[pin.SE3ToXYZQUAT(pin.SE3(R, p + [0.0, 0.0, dz])), 0.0] for dz in (0.06, 0.0)]
            ik = solve_path_ik_reference(robot, np.array(rows), robot.q_start)
            if not ik.converged:
                continue
            q_free, q_hit = ik.q
        else:  # a configuration clear of everything, and one in self-contact (about 1 in 15 uniform draws)
            q_free, q_hit = rng.uniform(lo, hi), rng.uniform(lo, hi, (50, robot.nq))
            hit = [q for q in q_hit if d(q) < 0.0]
            if not hit or min(distances(q_free)[j].min(initial=np.inf) for j in (0, 1)) < margin + 0.01:
                continue
            q_hit = hit[0]
        a, b = 0.0, 1.0  # d(q_free + a (q_hit - q_free)) > margin >= d(... b ...)
        for _ in range(30):
            m = 0.5 * (a + b)
            if d(q_free + m * (q_hit - q_free)) > margin:
                a = m
            else:
                b = m
        q_mid = q_free + (a + rng.uniform(-0.02, 0.02) * (b - a)) * (q_hit - q_free)
        if not (np.all(q_mid >= lo) and np.all(q_mid <= hi) and abs(d(q_mid) - margin) <= 0.003):
            continue
        grad = np.zeros(robot.nq)
        if which == "self":  # move along the contact, so that both ends can clear it
            grad = np.array([(d(q_mid + 1e-4 * e) - d(q_mid)) / 1e-4 for e in np.eye(robot.nq)])  # [m / rad]
        for _ in range(20):
            delta = rng.normal(0.0, 1.0, robot.nq)
            delta -= (delta @ grad) / max(grad @ grad, 1e-12) * grad
            delta *= rng.uniform(0.05, 0.24) / np.abs(delta).max()  # [rad]
            q_a, q_b = q_mid + delta, q_mid - delta
            if np.any(q_a < lo) or np.any(q_a > hi) or np.any(q_b < lo) or np.any(q_b > hi):
                continue
            if all(min(x.min(initial=np.inf) for x in distances(q)) >= margin + 0.002 for q in (q_a, q_b)):
                return np.stack([q_a, q_b])
    raise RuntimeError(f"no {which} dip found in {max_tries} tries")


def corners(robot: Robot, distances, rng: np.random.Generator, T: int = 8, margin: float = 0.005
            ) -> tuple[np.ndarray, np.ndarray]:
    """``(q0, (T, 8))``: a random walk in joint space (steps of 0.05-0.15 rad, along the table's distance level
    set) that starts with the hand 0.5-3 mm above the margin over it and keeps every waypoint 0.2-4 mm above it:
    the straight joint
    segments may clear the table while Ruckig's blended corners (up to 0.02 rad off them) cut below.
    ``distances`` as for ``dip``."""
    lo, hi = robot.q_lower + MARGIN_Q, robot.q_upper - MARGIN_Q

    def d(q):
        return min(x.min(initial=np.inf) for x in distances(q))

    for _ in range(200):
        tilt = pin.exp3(np.r_[rng.normal(0.0, 0.15, 2), rng.uniform(-np.pi, np.pi)])
        R = tilt @ robot.fk(robot.q_start).rotation
        p = np.array([rng.uniform(0.35, 0.6), rng.uniform(-0.25, 0.25), -0.01])
        rows = [np.r_[pin.SE3ToXYZQUAT(pin.SE3(R, p + [0.0, 0.0, dz])), 0.0] for dz in (0.06, 0.0)]
        ik = solve_path_ik_reference(robot, np.array(rows), robot.q_start)
        if not ik.converged:
            continue
        q_free, q_hit = ik.q
        target = margin + rng.uniform(0.0005, 0.003)
        a, b = 0.0, 1.0
        for _ in range(30):
            m = 0.5 * (a + b)
            a, b = (m, b) if d(q_free + m * (q_hit - q_free)) > target else (a, m)
        q = [q_free + a * (q_hit - q_free)]
        for _ in range(50 * T):  # random steps, each kept if it stays just above the margin
            if len(q) > T:
                break
            grad = np.array([(d(q[-1] + 1e-4 * e) - d(q[-1])) / 1e-4 for e in np.eye(robot.nq)])  # [m / rad]
            step = rng.normal(0.0, 1.0, robot.nq)
            step -= (step @ grad) / max(grad @ grad, 1e-12) * grad  # along the table: the walk stays low
            nxt = q[-1] + rng.uniform(0.05, 0.15) * step / np.abs(step).max()  # [rad]
            if np.all(nxt >= lo) and np.all(nxt <= hi) and margin + 0.0002 <= d(nxt) <= margin + 0.004:
                q.append(nxt)
        if len(q) > T:
            Q = np.array(q)
            return Q[0], _fk_path(robot, Q[1:], np.zeros(T))
    raise RuntimeError("no low start configuration found in 200 tries")


class AdversarialScorer:
    """A scorer (``score(image, text, candidates) -> p``) that prefers exactly what must not win: p = 0.999 for
    every candidate its checker rejects from ``q0``, then the feasible ones from the smallest collision margin up
    (closest to the table or to the robot itself, whose blended corners are likeliest to cut below the checked
    path): ``p = 0.9 - 0.4 min(margin / 2 cm, 1)``."""

    image_size = (32, 32)

    def __init__(self, robot: Robot, q0: np.ndarray):
        self.checker, self.q0 = FeasibilityChecker(robot), np.asarray(q0, dtype=np.float64)

    def score(self, image, text, candidates) -> np.ndarray:
        reports = self.checker.check(candidates, self.q0)
        margin = np.array([r.margins.collision_distance for r in reports])  # [m], saturated at 0.02
        feasible = np.array([r.feasible for r in reports])
        return np.where(feasible, 0.9 - 0.4 * np.clip(margin / 0.02, 0.0, 1.0), 0.999)
