"""Benchmark of the batched feasibility checker: ``reranker feasibility-bench`` (or
``python benchmarks/bench_feasibility.py``).

Candidates: smooth random joint paths around the Panda's start pose mapped through FK (all
reachable, most feasible). Time = median over repeats of ``FeasibilityChecker.check`` on the whole
batch, all checks included. Floor = the Pinocchio calls the checks need at the very least, timed in
the same run: one ``framesForwardKinematics`` + one ``computeFrameJacobian`` per waypoint (one IK
iteration's worth; manipulability and collision placements reuse them).
"""

from __future__ import annotations

import os
import platform
import subprocess
import time

import numpy as np
import pinocchio as pin

from reranker.feasibility import FeasibilityChecker
from reranker.robots import Robot, load_robot

JOINT_SPREAD_RAD = 0.4  # end configuration offset from q_start, uniform in +-this per joint


def make_candidates(robot: Robot, N: int, T: int, rng: np.random.Generator) -> np.ndarray:
    """``(N, T, 8)`` trajectories: FK of joint paths q_start -> q_start + U(-s, s), eased in and out."""
    X = np.zeros((N, T, 8))
    s = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, T + 1) / T)  # (T,) ease in/out
    for n in range(N):
        dq = rng.uniform(-JOINT_SPREAD_RAD, JOINT_SPREAD_RAD, robot.nq)
        for t in range(T):
            X[n, t, :7] = robot.fk_xyzquat(np.clip(robot.q_start + s[t] * dq, robot.q_lower, robot.q_upper))
    return X


def time_median(fn, repeats: int) -> float:
    fn()  # warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def floor_time(robot: Robot, Q: np.ndarray, repeats: int) -> float:
    """Seconds for one frame FK + one frame Jacobian per configuration of ``Q (B, nq)``."""
    model, data, fid = robot.model, robot.data, robot.ee_frame_id

    def run():
        for q in Q:
            pin.framesForwardKinematics(model, data, q)
            pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)

    return time_median(run, repeats)


def run_benchmark(repeats: int = 5, seed: int = 0) -> str:
    """The Markdown report: checker time vs the Pinocchio floor for several (N, T)."""
    robot = load_robot("panda")
    checker = FeasibilityChecker(robot)
    rng = np.random.default_rng(seed)
    load_before = os.getloadavg()[0]
    lines = ["| N | T | checker [ms] | floor [ms] | ratio | feasible |", "|---|---|---|---|---|---|"]
    for N, T in [(64, 64), (1, 64), (4, 64), (16, 64), (64, 16), (64, 32), (64, 128)]:
        X = make_candidates(robot, N, T, rng)
        reports = checker.check(X)
        t_check = time_median(lambda X=X: checker.check(X), repeats)
        Q = np.concatenate([r.q_path for r in reports])
        t_floor = floor_time(robot, Q, repeats)
        lines.append(f"| {N} | {T} | {t_check * 1e3:.1f} | {t_floor * 1e3:.1f} | {t_check / t_floor:.1f} | "
                     f"{sum(r.feasible for r in reports)}/{N} |")
    cpu = subprocess.run("lscpu | grep 'Model name'", shell=True, capture_output=True, text=True).stdout.strip()
    load_after = os.getloadavg()[0]
    text = "\n".join([
        "# Feasibility checker benchmark",
        "",
        f"Command: `reranker feasibility-bench --repeats {repeats} --seed {seed}`",
        f"Machine: {cpu or platform.processor()}, {os.cpu_count()} cores; Python {platform.python_version()}, "
        f"pin {pin.__version__}; median of {repeats} repeats.",
        "",
        "Floor = one Pinocchio `framesForwardKinematics` + `computeFrameJacobian` per waypoint, same run.",
        f"Load average (1 min) {load_before:.1f} before, {load_after:.1f} after: other jobs share the cores, so",
        "the absolute times vary from run to run; the checker/floor ratio is the steadier number.",
        "",
        *lines,
        "",
    ])
    return text
