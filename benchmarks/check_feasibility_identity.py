"""Same reports from the batched checker as at a reference commit: every field of every report, exactly.

    .venv/bin/python benchmarks/check_feasibility_identity.py [--ref d568726] [--scenes 20] [--timing 10]

A speed-up of ``FeasibilityChecker`` must not change a single verdict: the reference commit's ``reranker``
package is extracted (``git archive``) into a temporary folder as the package ``_reranker_ref`` and run in the
same process on the same inputs as the working tree's:

* ``real``: the five decision batches of ``benchmarks/bench_decision.py`` (seeds 1_000_003.., N = 64, T = 64,
  ``q_start = env.joint_positions()``, as ``Reranker.select`` checks them);
* ``vla``: ``--scenes`` more seeded scenes of 64 VLA-sampler candidates resampled to T = 64, and ``--raw``
  scenes of candidates at their own lengths (one pass per length);
* ``adversarial``: ``policies.adversarial.generate`` from the start pose and from the real scenes' ``q_start``;
* ``smooth``: ``reranker.feasibility.bench.make_candidates`` (the feasibility benchmark's batches);
* ``joint_path``: ``check_joint_path`` on every IK joint path above (from ``q_start``), as the decision checks
  the winner's timed plan, and on ``policies.adversarial.dip`` segments (clear ends, a middle within 3 mm of
  the margin: only the swept test decides them);
* ``dip``: each of those segments as a candidate from its first end, there and back.

Compared: verdict, reasons, first failing waypoint, per-reason waypoints, the IK joint path and errors, the
duration and its bounds (exactly), the margins and a joint path's closest distance (to 1e-9; the count of
bitwise-equal report margins is printed too).
``--timing R``: old and new interleaved on the real batches, R repeats each, medians [ms]. Exit status 1 when
anything differs.
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REAL_SEEDS = tuple(1_000_003 + k for k in range(5))
REF_NAME = "_reranker_ref"


def load_reference(commit: str, where: Path):
    """The ``reranker`` package of ``commit`` imported as ``_reranker_ref`` (its imports rewritten)."""
    # configs/ too: reranker/configs links to it (the robot configs)
    blob = subprocess.run(["git", "archive", commit, "reranker", "configs"], cwd=ROOT, capture_output=True,
                          check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(where, filter="data")
    (where / "reranker").rename(where / REF_NAME)
    pattern = re.compile(r"^(\s*)(from|import) reranker(?=[\s.])", re.MULTILINE)
    for path in (where / REF_NAME).rglob("*.py"):
        text = path.read_text()
        path.write_text(pattern.sub(rf"\1\2 {REF_NAME}", text))
    sys.path.insert(0, str(where))
    return importlib.import_module(f"{REF_NAME}.feasibility")


def scene_batch(seed: int, N: int, T: int | None):
    """``(candidates, q_start)`` of a seeded scene as ``bench_decision.scene`` draws them (T None: raw lengths)."""
    import gymnasium as gym

    import envs  # noqa: F401
    from policies.candidates import Observation
    from policies.vla_sampler import VLALikeSampler
    from reranker.trajectory import resample

    env = gym.make("TabletopPanda-PickPlace-v0").unwrapped
    env.reset(seed=seed)
    obs = Observation.from_env(env, env.egocentric_image())
    cands = VLALikeSampler().sample(obs, N, np.random.default_rng(seed))
    X = [c.trajectory if T is None else resample(c.trajectory, T) for c in cands]
    return (np.stack(X) if T is not None else [np.asarray(x) for x in X]), env.joint_positions()


def build_cases(args) -> list[tuple[str, object, np.ndarray]]:
    """``(set name, candidates, q_start)`` for every batch of the comparison."""
    from policies.adversarial import generate
    from reranker.feasibility.bench import make_candidates
    from reranker.robots import load_robot

    robot = load_robot("panda")
    cases = []
    for seed in REAL_SEEDS:
        X, q0 = scene_batch(seed, 64, 64)
        cases.append(("real", X, q0))
    for k in range(args.scenes):
        X, q0 = scene_batch(args.seed + k, 64, 64)
        cases.append(("vla", X, q0))
    for k in range(args.raw):
        X, q0 = scene_batch(args.seed + args.scenes + k, 64, None)
        cases.append(("vla_raw", X, q0))
    rng = np.random.default_rng(args.seed)
    starts = [robot.q_start] + [q0 for name, _, q0 in cases if name == "real"]
    for q0 in starts:
        for _ in range(2):
            cases.append(("adversarial", [x for _, x in generate(robot, q0, 64, rng)], q0))
    for N, T in ((64, 64), (16, 64), (64, 16), (64, 128)):
        cases.append(("smooth", make_candidates(robot, N, T, rng), robot.q_start))
    return cases


def _same_array(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


def _same_float(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return (np.isnan(a) and np.isnan(b)) or a == b


def compare_report(new, old, tol: float = 1e-9) -> tuple[list[str], int]:
    """The fields where ``new`` differs from ``old`` (margins to ``tol``), and how many margins are bitwise equal."""
    bad = []
    if new.feasible != old.feasible:
        bad.append("feasible")
    if [r.value for r in new.reasons] != [r.value for r in old.reasons]:
        bad.append("reasons")
    if new.first_failing_waypoint != old.first_failing_waypoint:
        bad.append("first_failing_waypoint")
    if {r.value: t for r, t in new.reason_waypoints.items()} != {r.value: t for r, t in old.reason_waypoints.items()}:
        bad.append("reason_waypoints")
    for key in ("q_path", "ik_pos_err", "ik_rot_err"):
        if not _same_array(getattr(new, key), getattr(old, key)):
            bad.append(key)
    if not _same_float(new.duration_s, old.duration_s):
        bad.append("duration_s")
    if not all(_same_float(x, y) for x, y in zip(new.duration_bounds_s, old.duration_bounds_s, strict=True)):
        bad.append("duration_bounds_s")
    equal = 0
    for key in ("collision_distance", "joint_limit_distance", "manipulability"):
        x, y = getattr(new.margins, key), getattr(old.margins, key)
        equal += int(x == y)
        if not (x == y or abs(x - y) <= tol):
            bad.append(f"margins.{key}")
    return bad, equal


def compare_path(new, old, tol: float = 1e-9) -> list[str]:
    bad = []
    if new.feasible != old.feasible:
        bad.append("feasible")
    if [r.value for r in new.reasons] != [r.value for r in old.reasons]:
        bad.append("reasons")
    if {r.value: t for r, t in new.reason_samples.items()} != {r.value: t for r, t in old.reason_samples.items()}:
        bad.append("reason_samples")
    if not abs(new.collision_distance - old.collision_distance) <= tol:  # a margin: to 1e-9, as the reports'
        bad.append("collision_distance")
    return bad


def timing(new, old, cases, repeats: int) -> None:
    """Old and new interleaved on the real batches: per batch the median over ``repeats`` [ms]."""
    real = [(X, q0) for name, X, q0 in cases if name == "real"]
    for X, q0 in real:  # warm up (numba, caches)
        new.check(X, q_start=q0)
        old.check(X, q_start=q0)
    t_new, t_old = [[] for _ in real], [[] for _ in real]
    for _ in range(repeats):
        for i, (X, q0) in enumerate(real):
            for checker, out in ((old, t_old[i]), (new, t_new[i])):
                t0 = time.perf_counter()
                checker.check(X, q_start=q0)
                out.append(time.perf_counter() - t0)
    med_old = [1e3 * float(np.median(t)) for t in t_old]
    med_new = [1e3 * float(np.median(t)) for t in t_new]
    print(f"timing ({repeats} interleaved repeats, load average {os.getloadavg()}):")
    for seed, a, b in zip(REAL_SEEDS, med_old, med_new, strict=True):
        print(f"  seed {seed}: old {a:.1f} ms, new {b:.1f} ms ({a / b:.2f}x)")
    print(f"  median over batches: old {np.median(med_old):.1f} ms, new {np.median(med_new):.1f} ms "
          f"({np.median(med_old) / np.median(med_new):.2f}x)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="d568726", help="reference commit")
    ap.add_argument("--scenes", type=int, default=20, help="extra seeded scenes of 64 candidates, T = 64")
    ap.add_argument("--raw", type=int, default=4, help="extra seeded scenes of 64 candidates at their own lengths")
    ap.add_argument("--seed", type=int, default=2_000, help="first seed of the extra scenes")
    ap.add_argument("--dips", type=int, default=40, help="adversarial.dip segments of each kind (scene, self)")
    ap.add_argument("--timing", type=int, default=0, help="interleaved timing repeats on the real batches (0: none)")
    args = ap.parse_args()
    from policies.adversarial import dip
    from reranker.feasibility import FeasibilityChecker
    from reranker.feasibility.reference import ReferenceChecker

    with tempfile.TemporaryDirectory() as tmp:
        ref = load_reference(args.ref, Path(tmp))
        new, old = FeasibilityChecker("panda"), ref.FeasibilityChecker("panda")
        cases = build_cases(args)
        counts: dict[str, list[int]] = {}  # set -> [reports, differing reports, margins, bitwise-equal margins]
        diffs: dict[str, int] = {}
        paths = []
        for name, X, q0 in cases:
            got, want = new.check(X, q_start=q0), old.check(X, q_start=q0)
            c = counts.setdefault(name, [0, 0, 0, 0])
            for a, b in zip(got, want, strict=True):
                bad, equal = compare_report(a, b)
                c[0] += 1
                c[1] += bool(bad)
                c[2] += 3
                c[3] += equal
                for key in bad:
                    diffs[f"{name}.{key}"] = diffs.get(f"{name}.{key}", 0) + 1
                if b.q_path is not None and len(b.q_path):
                    paths.append(np.vstack([q0, b.q_path]))
        rng = np.random.default_rng(args.seed)
        judge = ReferenceChecker(new.robot)
        c = counts.setdefault("dip", [0, 0, 0, 0])
        for which in ("scene", "self"):
            for _ in range(args.dips):
                Q = dip(new.robot, judge.distances, rng, which)
                paths.append(Q)
                # the same segment as a candidate from its first end, there and back
                x = np.array([np.r_[new.robot.fk_xyzquat(q), 0.0] for q in (Q[1], Q[0])])
                bad, equal = compare_report(new.check([x], q_start=Q[0])[0], old.check([x], q_start=Q[0])[0])
                c[0], c[1], c[2], c[3] = c[0] + 1, c[1] + bool(bad), c[2] + 3, c[3] + equal
                for key in bad:
                    diffs[f"dip.{key}"] = diffs.get(f"dip.{key}", 0) + 1
        c = counts.setdefault("joint_path", [0, 0, 0, 0])
        for Q in paths:
            bad = compare_path(new.check_joint_path(Q), old.check_joint_path(Q))
            c[0] += 1
            c[1] += bool(bad)
            for key in bad:
                diffs[f"joint_path.{key}"] = diffs.get(f"joint_path.{key}", 0) + 1
        for name, (n, nd, nm, ne) in counts.items():
            extra = f", margins bitwise equal {ne}/{nm}" if nm else ""
            print(f"{name}: {n} reports, {nd} differ{extra}")
        print("differing fields:", diffs or "none")
        if args.timing:
            timing(new, old, cases, args.timing)
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
