"""Targeted mutation check: each listed mutant breaks one safety rule, and the default test run must notice.

    .venv/bin/python benchmarks/mutation_check.py [--only M03 M07] [--list] --report benchmarks/results/mutation.md

The tree (tracked and untracked, not ignored) is copied once to a temporary folder; per mutant, one or more
exact snippets of ``reranker/`` are replaced (each must occur exactly once), the test files that should kill
it run there (``pytest -x``, the default markers: slow tests included), and the file is restored. A mutant is
*killed* when a test fails (or errors). The test files of every mutant first run unmutated: they must pass, or
the check stops. Writes ``benchmarks/results/mutation.md`` (kill rate, the killing test of each mutant).

Scope: the safety-critical modules (``decision.py``, ``feasibility/``, ``timing.py``, ``executor.py``, ``ik.py``)
and ``robots.py``'s start-configuration check. The mutants are the ones the plan-safety work named
(the executor planning at 4x the acceleration and jerk limits, a swept-motion bound 10x too small, the
feasibility filter removed from the winner choice) and others judged critical (sign flips in margins, an
off-by-one first failing waypoint, no abstention threshold, swapped quaternion order, the timed plan unchecked,
no limit refusal, no start-configuration check...).

Not listed, because no test kills it and no candidate we could construct tells it apart: the first-stage
segment test without its margin (``two_margins = 0``, contact-free only). A segment it would wrongly certify
needs a contact inside the margin within less relative motion than the two end distances add up to, which the
conservative motion bound and the 1 cm grid leave practically no room for (searched on 120 shrunken grazing
segments: none).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from reranker.reports import default_report, write_report

ROOT = Path(__file__).resolve().parent.parent
SAFETY, REFERENCE, FEAS = "tests/test_safety.py", "tests/test_feasibility_reference.py", "tests/test_feasibility.py"
DECISION, EXECUTOR = "tests/test_decision.py", "tests/test_executor.py"
TIMING, IK = "tests/test_timing.py", "tests/test_ik.py"
GOLDEN = "tests/test_shipped_model.py"
RANKED = "tests/test_ranked_check.py"


@dataclass(frozen=True)
class Mutant:
    id: str
    what: str
    file: str
    edits: tuple[tuple[str, str], ...]  # (exact original, replacement)
    tests: tuple[str, ...]


MUTANTS = (
    # --- the mutants
    Mutant("M01", "executor plans at 4x the acceleration and jerk limits", "reranker/executor.py",
           (("self.robot.a_max * config.acceleration_scale,\n                                  self.robot.j_max * "
             "config.jerk_scale)",
             "self.robot.a_max * config.acceleration_scale * 4,\n                                  self.robot.j_max * "
             "config.jerk_scale * 4)"),),
           (SAFETY, EXECUTOR)),
    Mutant("M02", "swept-motion bound 10x too small", "reranker/feasibility/collision.py",
           (("self.rho[g, k - 1] = chain + self.reach[g]", "self.rho[g, k - 1] = 0.1 * (chain + self.reach[g])"),),
           (REFERENCE, FEAS, SAFETY)),
    Mutant("M03", "feasibility filter removed from the winner choice", "reranker/decision.py",
           (('"feasibility": 0.0 if feasible else float("-inf")', '"feasibility": 0.0'),
            ("feasible_order = [i for i in order if scores[i].feasible]", "feasible_order = list(order)")),
           (SAFETY, DECISION)),
    # --- the timed plan
    Mutant("M04", "the winner's timed samples are not checked", "reranker/decision.py",
           (("    verdict = checker.check_joint_path(plan.q)\n    if verdict.feasible:\n        return plan, False, "
             "\"\"",
             "    verdict = checker.check_joint_path(plan.q)\n    if True:\n        return plan, False, \"\""),),
           (SAFETY,)),
    Mutant("M05", "check_joint_path skips the segments between samples", "reranker/feasibility/checker.py",
           (("            if len(Q) > 1:  # segment s", "            if False:  # segment s"),), (REFERENCE, SAFETY)),
    Mutant("M06", "check_joint_path checks the samples against 0 instead of the margin",
           "reranker/feasibility/checker.py",
           (("                hit = (d < cfg.collision_margin_m).any(axis=0)",
             "                hit = (d < 0.0).any(axis=0)"),),
           (SAFETY, REFERENCE)),
    Mutant("M07", "Executor.plan returns a plan that breaks a limit", "reranker/executor.py",
           (("        verdict = check_plan_limits(plan, self.robot, scaled, dt)\n        if not verdict.ok:",
             "        verdict = check_plan_limits(plan, self.robot, scaled, dt)\n        if False:"),),
           (SAFETY, EXECUTOR)),
    Mutant("M08", "check_plan_limits ignores accelerations", "reranker/executor.py",
           (("    for status, lim, values, atol in checks:", "    for status, lim, values, atol in checks[::2]:"),),
           (SAFETY,)),
    Mutant("M09", "Executor.execute runs a given plan from anywhere", "reranker/executor.py",
           (("        if gap > PLAN_START_TOL_RAD:", "        if False:"),), (SAFETY,)),
    Mutant("M10", "Executor.plan ignores the checked joint path", "reranker/executor.py",
           (("        if q_path is None:\n            ik = solve_path_ik",
             "        if True:\n            ik = solve_path_ik"),),
           (SAFETY, DECISION)),
    Mutant("M11", "the velocity scale back to 1.0", "reranker/executor.py",
           (("    velocity_scale: float = 0.85", "    velocity_scale: float = 1.0"),), (SAFETY,)),
    Mutant("M12", "the timing stage stops at the first failed winner", "reranker/decision.py",
           (("                    result.dropped[i] = why\n                    continue",
             "                    result.dropped[i] = why\n                    break"),),
           (SAFETY, DECISION)),
    Mutant("M13", "timing ignores its deviation bound", "reranker/timing.py",
           (("        if kappa > 0.0 and dev > max_deviation_rad:", "        if False:"),), (TIMING, SAFETY)),
    Mutant("M14", "duration upper bound halved", "reranker/timing.py",
           (("    upper = rest_to_rest_duration(L, v, a, j).sum(axis=-1)",
             "    upper = 0.5 * rest_to_rest_duration(L, v, a, j).sum(axis=-1)"),),
           (TIMING, REFERENCE)),
    # --- the checker's rules and margins
    Mutant("M15", "sign flip in the joint-limit margin", "reranker/feasibility/common.py",
           (("    return np.minimum(q - robot.q_lower, robot.q_upper - q).min(axis=-1)",
             "    return np.minimum(robot.q_lower - q, robot.q_upper - q).min(axis=-1)"),), (FEAS, REFERENCE)),
    Mutant("M16", "sign flip in the collision margin", "reranker/feasibility/checker.py",
           (("        coll_scene = np.asarray((d_scene < cfg.collision_margin_m).any(axis=0))",
             "        coll_scene = np.asarray((d_scene < -cfg.collision_margin_m).any(axis=0))"),), (FEAS, REFERENCE)),
    Mutant("M17", "off-by-one first failing waypoint", "reranker/feasibility/checker.py",
           (("            self.note(int(n), reason, int(np.argmax(bad[n])))",
             "            self.note(int(n), reason, int(np.argmax(bad[n])) + 1)"),),
           (FEAS, REFERENCE)),
    Mutant("M18", "off-by-one waypoint of a configuration's collision", "reranker/feasibility/checker.py",
           (("            n, t = (0, 0) if b == 0 else divmod(b - 1, T)",
             "            n, t = (0, 0) if b == 0 else divmod(b, T)"),),
           (FEAS, REFERENCE)),
    Mutant("M19", "self-collisions at the waypoints ignored", "reranker/feasibility/checker.py",
           (("        coll_self = np.asarray((d_self < cfg.collision_margin_m).any(axis=0))  # (B,)",
             "        coll_self = np.zeros(d_self.shape[1], dtype=bool)  # (B,)"),), (FEAS, REFERENCE)),
    Mutant("M20", "manipulability comparison flipped", "reranker/feasibility/checker.py",
           (("        found.note_first(Reason.NEAR_SINGULAR, w < cfg.min_manipulability)",
             "        found.note_first(Reason.NEAR_SINGULAR, w > cfg.min_manipulability)"),), (FEAS, REFERENCE)),
    Mutant("M21", "branch-flip bound doubled", "reranker/feasibility/checker.py",
           (("        found.note_first(Reason.IK_JUMP, ik.steps > cfg.ik.max_joint_jump_rad)",
             "        found.note_first(Reason.IK_JUMP, ik.steps > 2 * cfg.ik.max_joint_jump_rad)"),),
           (FEAS, REFERENCE)),
    Mutant("M22", "swept checks sample 10x more coarsely", "reranker/feasibility/checker.py",
           (("        pieces = np.ceil(cm.motion_bounds(step).max(axis=0) / cfg.swept_resolution_m).astype(np.int64)",
             "        pieces = np.ceil(cm.motion_bounds(step).max(axis=0) / (10 * "
             "cfg.swept_resolution_m)).astype(np.int64)"),),
           (REFERENCE, FEAS)),
    Mutant("M23", "table contacts found inside segments dropped", "reranker/feasibility/checker.py",
           (("                for j in np.flatnonzero(dm < margin):",
             "                for j in np.flatnonzero((dm < margin) & (kind == 0)):"),),
           (REFERENCE, FEAS, SAFETY)),
    Mutant("M31", "a pair's stretch dropped when the other kind is settled (the pair-wise form of certifying a "
           "stretch on either kind, the bug the reference found)", "reranker/feasibility/checker.py",
           (("                done |= first[kind][n[k]] <= s[k]",
             "                done |= first[1 - kind][n[k]] <= s[k]"),),
           (REFERENCE, SAFETY)),
    # --- IK and inputs
    Mutant("M24", "quaternion order swapped (w first)", "reranker/ik.py",
           (("    qx, qy, qz, qw = (X[..., QUAT][..., k] for k in range(4))",
             "    qw, qx, qy, qz = (X[..., QUAT][..., k] for k in range(4))"),),
           (IK, FEAS)),
    Mutant("M25", "IK accepts a 1 cm position error", "reranker/ik.py",
           (("    ok = (pos_err <= config.pos_tol_m) & (rot_err <= config.rot_tol_rad)\n    status = np.where(ok, "
             "IKStatus.CONVERGED, IKStatus.NOT_CONVERGED).astype(np.int8)\n    steps = np.empty((N, T))",
             "    ok = (pos_err <= 10 * config.pos_tol_m) & (rot_err <= config.rot_tol_rad)\n    status = np.where(ok, "
             "IKStatus.CONVERGED, IKStatus.NOT_CONVERGED).astype(np.int8)\n    steps = np.empty((N, T))"),),
           (IK, REFERENCE)),
    Mutant("M26", "q_start outside the limits accepted", "reranker/robots.py",
           (("        if below.any() or above.any():", "        if False:"),), (SAFETY,)),
    # --- the decision
    Mutant("M27", "abstention threshold dropped", "reranker/decision.py",
           (("        if cfg.abstain and scores[feasible_order[0]].p_aligned < cfg.threshold:", "        if False:"),),
           (DECISION,)),
    Mutant("M28", "calibration multiplies by the temperature", "reranker/decision.py",
           (("    return 1.0 / (1.0 + np.exp(-np.log(p / (1 - p)) / temperature))",
             "    return 1.0 / (1.0 + np.exp(-np.log(p / (1 - p)) * temperature))"),), (DECISION, GOLDEN)),
    Mutant("M29", "ties go to the smaller collision margin", "reranker/decision.py",
           (("    return (-q, -margin, s.index)", "    return (-q, margin, s.index)"),), (DECISION, GOLDEN)),
    Mutant("M30", "the consensus term's sign flipped", "reranker/decision.py",
           (('terms["consensus"] = float(cfg.consensus_weight * log_density[i])',
             'terms["consensus"] = float(-cfg.consensus_weight * log_density[i])'),), (DECISION, GOLDEN)),
    # --- SelectConfig(check="ranked"): the lazy check
    Mutant("M32", "ranked: an unchecked candidate is taken for feasible (and timed without a check)",
           "reranker/decision.py",
           (("            todo = [i for i in group if i not in self.reports]", "            todo = []"),
            ("            group.sort(key=lambda i: (-_collision_margin(_margins(self.reports[i])), i))",
             "            group.sort(key=lambda i: (-_collision_margin(_margins(self.reports[i])) if i in "
             "self.reports else 0, i))"),
            ("            yield from (i for i in group if self.reports[i].feasible)",
             "            yield from (i for i in group if i not in self.reports or self.reports[i].feasible)"),
            ("        out = self.rr._checked_plan(self.cands[i], self.q0, self.reports[i])",
             "        out = self.rr._checked_plan(self.cands[i], self.q0, self.reports.get(i))")),
           (SAFETY, RANKED)),
    Mutant("M33", "ranked: a tie group is cut into single candidates (ties no longer go to the margin)",
           "reranker/decision.py",
           (("            while stop < len(order) and q[order[stop]] == q[order[start]]:",
             "            while False:"),), (RANKED,)),
    Mutant("M34", "ranked: a batch's verdicts filed under the wrong candidates", "reranker/decision.py",
           (("        for i, rep in zip(idx, self.rr.checker.check(batch, self.q0), strict=True):",
             "        for i, rep in zip(sorted(idx), self.rr.checker.check(batch, self.q0), strict=True):"),),
           (SAFETY, RANKED)),
    Mutant("M35", "ranked: the abstention threshold is applied to the second feasible candidate",
           "reranker/decision.py",
           (("            if k == 0 and cfg.abstain and p_cal[i] < cfg.threshold:",
             "            if k == 1 and cfg.abstain and p_cal[i] < cfg.threshold:"),), (RANKED,)),
    Mutant("M36", "ranked: the consensus density over the feasible candidates checked so far", "reranker/decision.py",
           (("consensus_log_density(self.cands, np.ones(N, dtype=bool), cfg.consensus_bandwidth_m)",
             "consensus_log_density(self.cands, np.arange(N) < RANKED_BATCH, cfg.consensus_bandwidth_m)"),),
           (RANKED,)),
    # --- the retreat to the start pose (Reranker.plan_retreat, Executor.plan_joint_path)
    Mutant("M37", "retreat: the timed motion is returned without checking its samples", "reranker/decision.py",
           (("            verdict = self.checker.check_joint_path(plan.q)\n            if verdict.feasible:",
             "            verdict = self.checker.check_joint_path(plan.q)\n            if True:"),), (SAFETY,)),
    Mutant("M38", "retreat: the joint path timed blended, off its checked segments", "reranker/executor.py",
           (("seg = time_parameterize(Q, self.limits, dt=dt, max_deviation_rad=0.0)",
             "seg = time_parameterize(Q, self.limits, dt=dt, max_deviation_rad=0.05)"),), (EXECUTOR,)),
    Mutant("M39", "retreat: a timed joint path that breaks a limit is not refused", "reranker/executor.py",
           (("self.configured_limits(), dt)\n        if not verdict.ok:",
             "self.configured_limits(), dt)\n        if False:"),),
           (EXECUTOR,)),
)


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").is_file() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def copy_tree(dst: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split("\n")
    for f in filter(None, files):
        src = ROOT / f
        if src.is_symlink():  # reranker/configs -> ../configs
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            os.symlink(os.readlink(src), dst / f)
        elif src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)


def run_tests(tree: Path, tests: tuple[str, ...], timeout: float) -> tuple[bool, str, float]:
    """(passed, first failing test or error line, seconds)."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    t = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-p", "no:randomly",
                            *tests], cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"timeout after {timeout:.0f} s", time.perf_counter() - t
    out = p.stdout + p.stderr
    first = next((ln for ln in out.splitlines() if ln.startswith(("FAILED", "ERROR"))), "")
    return p.returncode == 0, first.split(" - ")[0], time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="mutant ids")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per test run [s]")
    ap.add_argument("--report", type=Path, default=default_report("mutation"),
                    help="Markdown report file (benchmarks/results/mutation.md updates the tracked figures)")
    args = ap.parse_args()
    mutants = [m for m in MUTANTS if args.only is None or m.id in args.only]
    if args.list:
        for m in mutants:
            print(f"{m.id}  {m.what}  ({m.file}; {', '.join(m.tests)})")
        return
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory(prefix="mutants_") as tmp:
        tree = Path(tmp)
        copy_tree(tree)
        for m in mutants:  # every snippet exactly once, before anything runs
            text = (tree / m.file).read_text()
            for old, _ in m.edits:
                if text.count(old) != 1:
                    raise SystemExit(f"{m.id}: snippet found {text.count(old)} times in {m.file}: {old[:60]!r}")
        for tests in sorted({m.tests for m in mutants}):
            ok, first, sec = run_tests(tree, tests, args.timeout)
            print(f"baseline {' '.join(tests)}: {'pass' if ok else 'FAIL ' + first} ({sec:.0f} s)", flush=True)
            if not ok:
                raise SystemExit(f"the unmutated tests fail ({first}): fix them first")
        for m in mutants:
            path = tree / m.file
            original = path.read_text()
            mutated = original
            for old, new in m.edits:
                mutated = mutated.replace(old, new)
            path.write_text(mutated)
            try:
                passed, first, sec = run_tests(tree, m.tests, args.timeout)
            finally:
                path.write_text(original)
            rows.append((m, not passed, first, sec))
            print(f"{m.id} {'killed' if not passed else 'SURVIVED'} by {first or '-'} ({sec:.0f} s): {m.what}",
                  flush=True)
    killed = sum(r[1] for r in rows)
    lines = ["# Mutation check (targeted mutants)", "",
             f"Command: `.venv/bin/python benchmarks/mutation_check.py --report {args.report}`  ",
             f"Machine: {cpu_name()}, {os.cpu_count()} cores, no GPU, Python {platform.python_version()}; "
             f"{(time.perf_counter() - t0) / 60:.0f} min (one test run at a time).", "",
             f"**{killed} of {len(rows)} mutants killed ({100 * killed / max(len(rows), 1):.0f}%)** by the default "
             "test run of the files listed (slow tests included). Each mutant replaces exact snippets of one module "
             "(`benchmarks/mutation_check.py` lists them); the unmutated test files pass first.", "",
             "| id | mutant | module | killed by | s |", "|---|---|---|---|---|"]
    for m, k, first, sec in rows:
        lines.append(f"| {m.id} | {m.what} | `{m.file}` | "
                     f"{first.removeprefix('FAILED ').removeprefix('ERROR ') if k else '**survived**'} "
                     f"| {sec:.0f} |")
    write_report(args.report, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
