"""Generated mutation check: every operator, comparison and number of the safety modules, mutated one at a time.

    .venv/bin/python benchmarks/mutation_generated.py --sample 10 --seed 0 --jobs 2 \
        --report benchmarks/results/mutation_generated.md
    .venv/bin/python benchmarks/mutation_generated.py --list            # the population, module by module

Where ``benchmarks/mutation_check.py`` holds hand-written mutants of named safety rules, this script generates
the mutants mechanically, the way mutmut and cosmic-ray do, from the source of the modules the safety issue
names: ``decision.py`` (``select``), ``feasibility/`` (checker, swept-motion collision, scene, common),
``timing.py``, ``executor.py`` and ``ik.py``. The operators, each applied to one AST node:

- comparison: ``<`` <-> ``<=``, ``>`` <-> ``>=``, ``==`` <-> ``!=``, ``is`` <-> ``is not``, ``in`` <-> ``not in``
- arithmetic (also in ``+=`` ...): ``+`` <-> ``-``, ``*`` <-> ``/``, ``//`` -> ``/``, ``**`` -> ``*``, ``%`` -> ``*``
- boolean: ``and`` <-> ``or``; ``not x`` -> ``x``; ``-x`` -> ``x``
- numbers: an integer ``n`` -> ``n + 1``, a float ``x`` -> ``x + 1.0`` (mutmut's rule); ``True`` <-> ``False``

Not mutated: docstrings and other strings, annotations, the arguments of ``raise`` (error messages), the bodies
of ``__repr__``/``__str__`` and ``if TYPE_CHECKING`` blocks (none of which a robot's safety depends on).

The population is large (each mutant is one run of the module's test files, ``pytest -x``, default markers), so
``--sample K`` draws K mutants per module with ``--seed``; the kill rate is reported with its Wilson interval.
A mutant is *killed* when a test fails, errors or times out. The mutated module is written with ``ast.unparse``
into a copy of the tree (never into the checkout); the test files of each module first pass unmutated.

Each result is appended to ``--log`` as it comes, so a stopped run resumes: a result is reused while the
module's AST is unchanged (re-wrapping lines keeps it), and a survivor's only while its test files are unchanged
too (a test added after it survived gets its chance). The sample is drawn per module (``seed:module``), and the
first K of a larger sample are the sample of K, so a sample can be grown.

Survivors are listed with their line. Those judged *equivalent* (no input can tell them apart from the original,
e.g. ``x >= 0`` -> ``x > 0`` where ``x == 0`` gives the same result on both branches) are recorded in
``EQUIVALENT`` with the reason and reported separately: the kill rate is stated both over all mutants and over the
non-equivalent ones.
"""

from __future__ import annotations

import argparse
import ast
import copy
import hashlib
import json
import os
import platform
import random
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mutation_check import copy_tree, cpu_name  # noqa: E402
from mutation_check import run_tests as _run_tests  # noqa: E402

from reranker.ablations import wilson_interval  # noqa: E402
from reranker.reports import default_report, write_report  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SAFETY, REFERENCE, FEAS = "tests/test_safety.py", "tests/test_feasibility_reference.py", "tests/test_feasibility.py"
DECISION, EXECUTOR = "tests/test_decision.py", "tests/test_executor.py"
TIMING, IK = "tests/test_timing.py", "tests/test_ik.py"
CANDIDATES, GOLDEN = "tests/test_candidates.py", "tests/test_shipped_model.py"

# module -> the test files that guard it (the fastest to fail first)
MODULES: dict[str, tuple[str, ...]] = {
    "reranker/decision.py": (DECISION, SAFETY, GOLDEN),
    "reranker/feasibility/checker.py": (FEAS, REFERENCE, SAFETY, CANDIDATES),
    "reranker/feasibility/collision.py": (FEAS, REFERENCE, SAFETY),
    "reranker/feasibility/common.py": (FEAS, REFERENCE, SAFETY),
    "reranker/feasibility/scene.py": (FEAS, REFERENCE, SAFETY),
    "reranker/timing.py": (TIMING, EXECUTOR, SAFETY),
    "reranker/executor.py": (EXECUTOR, SAFETY),
    "reranker/ik.py": (IK, FEAS, SAFETY),
}

# (module, the source line stripped, operator[, occurrence on the line]) -> why no input tells the mutant from the
# original
EQUIVALENT: dict[tuple, str] = {
    ("reranker/decision.py", "consensus=cfg.consensus_weight > 0)", "> -> >="):
        "speed only: at weight 0 the scorer also returns the candidates' distances, which nothing then reads",
    ("reranker/decision.py", "if max(image.shape[:2]) > MAX_IMAGE_SIDE:", "2 -> 3"):
        "the image is (H, W, 3) here (checked just above): max(H, W, 3) > 4096 iff max(H, W) > 4096",
    ("reranker/feasibility/common.py", "if not exact and (cap is None or hi <= cap):", "<= -> <"):
        "differs only when the upper duration bound equals the cap exactly; Ruckig then decides, and its duration "
        "is at most that bound: the same verdict",
    ("reranker/feasibility/checker.py", "n, t = (0, 0) if b == 0 else divmod(b - 1, T)", "0 -> 1", 1):
        "n is not read when b == 0 (the start configuration: every candidate is noted)",
    ("reranker/timing.py", "result = TimingResult.OK if max_duration is None or duration <= max_duration else "
     "TimingResult.EXCEEDS_MAX_DURATION", "<= -> <"): "differs only for a duration exactly equal to the cap",
    ("reranker/ik.py", "bad = (sink.pos[c] > config.pos_tol_m) | (sink.rot[c] > config.rot_tol_rad)", "> -> >="):
        "differs only for an error exactly equal to the tolerance",
    ("reranker/executor.py",
     "if abs(g[i + 1] - g[i]) > GRIPPER_EVENT:  # gripper interval: move (if at all), then hold", "> -> >="):
        "differs only for a gripper change of exactly GRIPPER_EVENT (1e-3), where either choice is right",
    ("reranker/executor.py", "while j < T - 1 and abs(g[j + 1] - g[j]) <= GRIPPER_EVENT:", "<= -> <"):
        "differs only for a gripper change of exactly GRIPPER_EVENT (1e-3), where either choice is right",
    ("reranker/executor.py", "gripper=np.concatenate(gs), duration=(len(q) - 1) * dt, limits_ok=False)",
     "False -> True"): "overwritten: limits_ok is set True only after check_plan_limits passes, and every return "
                       "before that drops the plan",
    ("reranker/ik.py", "NOT_CONVERGED = 1  # iteration budget spent with an error above a tolerance", "1 -> 2"):
        "an IntEnum's value: every use goes through the name (no code compares the raw number)",
    ("reranker/feasibility/common.py",
     "lo, hi = (float(x) for x in (duration_bounds(path, lim) if bounds is None else bounds))", "is -> is not"):
        "the checker passes the duration bounds of the same path (batched): recomputing them gives the same numbers",
    ("reranker/feasibility/common.py", "if not exact and cap is not None and lo > cap:  # cap is not None here: the "
     "case above", "> -> >="): "differs only when the lower duration bound equals the cap exactly (Ruckig decides "
                               "there instead: its duration is at least the bound, so too fast unless equal too)",
    ("reranker/feasibility/checker.py", "if body is not None:", "is not -> is"):
        "speed only: the body-pair pre-test certifies segments early; without it every segment gets the tighter "
        "per-pair test (the same verdicts; the reference tests cover both paths' results)",
    ("reranker/feasibility/checker.py",
     "for d, rho in zip(body, (cm.rho_body_self, cm.rho_body_scene), strict=True):", "True -> False"):
        "zip's strict check: the two sequences always have two items",
    ("reranker/feasibility/checker.py", "frac = (i1 - i0) / np.maximum(pieces[k], 1)", "- -> +"):
        "speed only, conservative: a larger motion bound per stretch certifies fewer stretches, so more grid "
        "configurations are evaluated; every configuration within the margin is reached either way (the verdict, "
        "reasons and first waypoints are the minimum over the same hits)",
    ("reranker/feasibility/checker.py", "done |= first[kind][n[k]] <= s[k]", "<= -> <"):
        "speed only: a stretch in the segment of its candidate's first contact of that kind is searched on; any "
        "contact found there is noted at the same segment, so no reason's first waypoint moves",
    ("reranker/feasibility/collision.py", "p, b = np.nonzero(lb < horizon)", "< -> <="):
        "differs only for a bound exactly at the horizon, where the refined bound and the coarse one both mean "
        "'not near'",
}

_CMP_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
             ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_BIN_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Div,
             ast.Pow: ast.Mult, ast.Mod: ast.Mult}
_SYM = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!=", ast.Is: "is",
        ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in", ast.Add: "+", ast.Sub: "-", ast.Mult: "*",
        ast.Div: "/", ast.FloorDiv: "//", ast.Pow: "**", ast.Mod: "%", ast.And: "and", ast.Or: "or"}


@dataclass(frozen=True)
class Site:
    module: str
    index: int  # the index-th mutable site in the module's walk order
    line: int
    operator: str  # e.g. "< -> <=", "3 -> 4", "not x -> x"


def _skipped(tree: ast.Module) -> set[int]:
    """ids of the nodes that are not mutated (docstrings, annotations, raise arguments, reprs, TYPE_CHECKING)."""
    skip: set[int] = set()

    def drop(node: ast.AST | None) -> None:
        if node is not None:
            skip.update(id(n) for n in ast.walk(node))

    for node in ast.walk(tree):
        if isinstance(node, ast.Raise):
            drop(node.exc)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            drop(node.returns)
            for a in [*node.args.args, *node.args.kwonlyargs, *node.args.posonlyargs]:
                drop(a.annotation)
            if node.name in ("__repr__", "__str__"):
                drop(node)
        elif isinstance(node, ast.AnnAssign):
            drop(node.annotation)
        elif isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            drop(node)
        elif isinstance(node, ast.JoinedStr):
            drop(node)
    return skip


def _mutations(node: ast.AST) -> Iterator[tuple[str, ast.AST]]:
    """(operator, mutated copy) for each mutation of one node."""
    if isinstance(node, ast.Compare):
        for i, op in enumerate(node.ops):
            if type(op) in _CMP_SWAP:
                new = copy.deepcopy(node)
                new.ops[i] = _CMP_SWAP[type(op)]()
                yield f"{_SYM[type(op)]} -> {_SYM[_CMP_SWAP[type(op)]]}", new
    elif isinstance(node, (ast.BinOp, ast.AugAssign)) and type(node.op) in _BIN_SWAP:
        new = copy.deepcopy(node)
        new.op = _BIN_SWAP[type(node.op)]()
        eq = "=" if isinstance(node, ast.AugAssign) else ""
        yield f"{_SYM[type(node.op)]}{eq} -> {_SYM[type(new.op)]}{eq}", new
    elif isinstance(node, ast.BoolOp):
        new = copy.deepcopy(node)
        new.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        yield f"{_SYM[type(node.op)]} -> {_SYM[type(new.op)]}", new
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
        yield ("not x -> x" if isinstance(node.op, ast.Not) else "-x -> x"), copy.deepcopy(node.operand)
    elif isinstance(node, ast.Constant) and type(node.value) in (bool, int, float):
        v = node.value
        nv = (not v) if isinstance(v, bool) else v + 1 if isinstance(v, int) else v + 1.0
        yield f"{v!r} -> {nv!r}", ast.copy_location(ast.Constant(nv), node)


def _walk(tree: ast.Module) -> Iterator[ast.AST]:
    """The nodes in a fixed order (ast.walk is breadth-first and stable for the same source)."""
    skip = _skipped(tree)
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            continue
        yield node


def sites(module: str, source: str | None = None) -> list[Site]:
    """Every mutation of the module (its file under the repository, or ``source``), in walk order."""
    tree = ast.parse((ROOT / module).read_text() if source is None else source)
    out: list[Site] = []
    for node in _walk(tree):
        for op, _ in _mutations(node):
            out.append(Site(module, len(out), getattr(node, "lineno", 0), op))
    return out


def mutate(source: str, site: Site) -> str:
    """The module's source with the site's mutation applied (ast.unparse of the whole module)."""
    tree = ast.parse(source)
    k = 0
    for node in _walk(tree):
        for op, new in _mutations(node):
            if k == site.index:
                if op != site.operator:
                    raise RuntimeError(f"{site}: the walk found {op!r} there (the source changed)")
                _replace(tree, node, new)
                return ast.unparse(ast.fix_missing_locations(tree))
            k += 1
    raise RuntimeError(f"{site}: not found")


def _replace(tree: ast.Module, old: ast.AST, new: ast.AST) -> None:
    for parent in ast.walk(tree):
        for field, value in ast.iter_fields(parent):
            if value is old:
                setattr(parent, field, new)
                return
            if isinstance(value, list):
                for i, item in enumerate(value):
                    if item is old:
                        value[i] = new
                        return
    raise RuntimeError("node not found in its tree")


def run_tests(tree: Path, tests: tuple[str, ...], timeout: float) -> tuple[bool, str, float]:
    """``mutation_check.run_tests``; a failure without a FAILED/ERROR line (an import error in collection, a
    crash) reads "collection / import error"."""
    passed, first, sec = _run_tests(tree, tests, timeout)
    return passed, first or ("" if passed else "collection / import error"), sec


def wilson(k: int, n: int) -> tuple[float, float]:
    """The 95% Wilson interval of k / n in percent (``reranker.ablations.wilson_interval``)."""
    lo, hi = wilson_interval(k, n)
    return 100 * lo, 100 * hi


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modules", nargs="*", default=list(MODULES), help="modules to mutate (default: all in scope)")
    ap.add_argument("--sample", type=int, default=0, help="mutants drawn per module (0: all of them)")
    ap.add_argument("--seed", type=int, default=0, help="the sample's seed")
    ap.add_argument("--jobs", type=int, default=1, help="mutants tested at once (one tree copy each)")
    ap.add_argument("--timeout", type=float, default=900.0, help="per test run [s]; a timeout counts as killed")
    ap.add_argument("--list", action="store_true", help="print the population and exit")
    ap.add_argument("--log", default="outputs/mutation_generated/results.jsonl",
                    help="results, one JSON line per mutant; a rerun resumes from it (see _load)")
    ap.add_argument("--report", type=Path, default=default_report("mutation_generated"),
                    help="Markdown report (benchmarks/results/mutation_generated.md updates the tracked figures)")
    args = ap.parse_args()
    unknown = sorted(set(args.modules) - set(MODULES))
    if unknown:
        raise SystemExit(f"unknown module(s) {unknown}; in scope: {sorted(MODULES)}")
    population = {m: sites(m) for m in args.modules}
    chosen: list[Site] = []
    for m, ss in population.items():  # one generator per module: a module's sample does not depend on the others
        rng = random.Random(f"{args.seed}:{m}")
        chosen += sorted(rng.sample(ss, min(args.sample, len(ss))) if args.sample else ss, key=lambda s: s.index)
    if args.list:
        for m, ss in population.items():
            print(f"{m}: {len(ss)} mutants")
        for s in chosen:
            print(f"  {s.module}:{s.line}  {s.operator}")
        return
    chosen = _round_robin(chosen)  # the modules advance together: a stopped run still covers each of them
    log = Path(args.log)
    done = _load(log, population) if log.exists() else {}
    results: dict[Site, tuple[bool, str, float]] = {s: done[s] for s in chosen if s in done}
    todo = [s for s in chosen if s not in results]
    t0 = time.perf_counter()
    print(f"{len(chosen)} mutants of {sum(map(len, population.values()))} ({args.sample or 'all'} per module, "
          f"seed {args.seed}); {len(results)} already in {log}, {len(todo)} to test, {args.jobs} at a time",
          flush=True)
    if todo:
        _test(todo, args, log, results)
    minutes = (time.perf_counter() - t0) / 60
    reused = len(chosen) - len(todo)
    write_report(args.report, report(args, population, chosen, results, minutes, reused))
    print(Path(args.report).read_text() if Path(args.report).exists() else "")


def _key(site: Site) -> tuple[str, str, str]:
    return site.module, (ROOT / site.module).read_text().splitlines()[site.line - 1].strip(), site.operator


def _equivalent(site: Site) -> str | None:
    """Why ``site`` is equivalent: ``EQUIVALENT`` keyed by (module, line, operator), or with a fourth item, the
    occurrence of that operator on the line (0 first, in the walk order) when only one of them is."""
    same = [s.index for s in sites(site.module) if (s.line, s.operator) == (site.line, site.operator)]
    return EQUIVALENT.get((*_key(site), same.index(site.index))) or EQUIVALENT.get(_key(site))


def _round_robin(chosen: list[Site]) -> list[Site]:
    by_module: dict[str, list[Site]] = {}
    for s in chosen:
        by_module.setdefault(s.module, []).append(s)
    out = []
    for i in range(max(map(len, by_module.values()), default=0)):
        out += [ss[i] for ss in by_module.values() if i < len(ss)]
    return out


def digest(module: str, source: str | None = None) -> str:
    """The module's AST without positions and docstrings: re-wrapping lines keeps a mutant's result (docstrings and
    strings are never mutated; a string wrapped into implicit concatenation parses to the same constant)."""
    tree = ast.parse((ROOT / module).read_text() if source is None else source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) \
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
            body[0].value.value = ""
    return hashlib.sha256(ast.dump(tree, include_attributes=False).encode()).hexdigest()[:16]


def tests_digest(module: str) -> str:
    h = hashlib.sha256()
    for t in (*MODULES[module], "tests/conftest.py"):
        h.update((ROOT / t).read_bytes())
    return h.hexdigest()[:16]


def _load(log: Path, population: dict[str, list[Site]]) -> dict[Site, tuple[bool, str, float]]:
    """Earlier results still valid: the module's AST is unchanged, and for a survivor also its test files (a kill
    stays a kill when tests are added; a survivor is tested again once the tests change)."""
    by_key = {(s.module, s.index, s.operator): s for ss in population.values() for s in ss}
    digests = {m: digest(m) for m in population}
    tdigests = {m: tests_digest(m) for m in population}
    out: dict[Site, tuple[bool, str, float]] = {}
    for line in log.read_text().splitlines():
        r = json.loads(line)
        site = by_key.get((r["module"], r["index"], r["operator"]))
        if site is None or r["digest"] != digests[site.module]:
            continue
        if not r["killed"] and r["tests_digest"] != tdigests[site.module]:
            continue
        out[site] = (r["killed"], r["first"], r["seconds"])
    return out


def _test(todo: list[Site], args, log: Path, results: dict[Site, tuple[bool, str, float]]) -> None:
    """Test each mutant of ``todo`` in a copy of the tree, appending each result to ``log`` as it comes."""
    modules = sorted({s.module for s in todo})
    digests = {m: digest(m) for m in modules}
    tdigests = {m: tests_digest(m) for m in modules}
    log.parent.mkdir(parents=True, exist_ok=True)
    lock = threading.Lock()
    with tempfile.TemporaryDirectory(prefix="mutgen_") as tmp:
        trees = [Path(tmp) / f"tree{j}" for j in range(args.jobs)]
        for tree in trees:
            tree.mkdir()
            copy_tree(tree)
        for tests in sorted({MODULES[m] for m in modules}):
            ok, first, sec = run_tests(trees[0], tests, args.timeout)
            print(f"baseline {' '.join(tests)}: {'pass' if ok else 'FAIL ' + first} ({sec:.0f} s)", flush=True)
            if not ok:
                raise SystemExit(f"the unmutated tests fail ({first}): fix them first")
        free = list(trees)
        n0 = len(results)

        def one(site: Site) -> None:
            tree = free.pop()
            path = tree / site.module
            original = path.read_text()
            try:
                path.write_text(mutate(original, site))
                passed, first, sec = run_tests(tree, MODULES[site.module], args.timeout)
            finally:
                path.write_text(original)
                free.append(tree)
            with lock:
                results[site] = (not passed, first, sec)
                with log.open("a") as f:
                    f.write(json.dumps({"module": site.module, "index": site.index, "line": site.line,
                                        "operator": site.operator, "digest": digests[site.module],
                                        "tests_digest": tdigests[site.module], "killed": not passed,
                                        "first": first, "seconds": round(sec, 1)}) + "\n")
                print(f"[{len(results) - n0}/{len(todo)}] {site.module}:{site.line} {site.operator}: "
                      f"{'killed by ' + first if not passed else 'SURVIVED'} ({sec:.0f} s)", flush=True)

        with ThreadPoolExecutor(args.jobs) as pool:
            list(pool.map(one, todo))


def report(args, population: dict[str, list[Site]], chosen: list[Site],
           results: dict[Site, tuple[bool, str, float]], minutes: float, reused: int) -> str:
    cmd = (f"`.venv/bin/python benchmarks/mutation_generated.py --sample {args.sample} --seed {args.seed} "
           f"--jobs {args.jobs} --report {args.report}`")
    killed = sum(results[s][0] for s in chosen)
    equivalent = [s for s in chosen if not results[s][0] and _equivalent(s)]
    n_eff = len(chosen) - len(equivalent)
    lo, hi = wilson(killed, len(chosen))
    lo2, hi2 = wilson(killed, n_eff)
    lines = ["# Mutation check (generated mutants)", "", f"Command: {cmd}  ",
             f"Machine: {cpu_name()}, {os.cpu_count()} cores, no GPU, Python {platform.python_version()}; "
             f"this run {minutes:.0f} min ({reused} results reused from `{args.log}`); the test runs of all "
             f"{len(chosen)} mutants {sum(results[s][2] for s in chosen) / 60:.0f} min in all, {args.jobs} at a time "
             "while other jobs shared the cores.", "",
             f"**{killed} of {len(chosen)} generated mutants killed ({100 * killed / max(len(chosen), 1):.1f}%, "
             f"95% interval {lo:.1f}-{hi:.1f}%)**; excluding the {len(equivalent)} survivors judged equivalent: "
             f"{killed} of {n_eff} ({100 * killed / max(n_eff, 1):.1f}%, {lo2:.1f}-{hi2:.1f}%). "
             "Operators and what is not mutated: the docstring of `benchmarks/mutation_generated.py`.", "",
             "| module | mutants generated | tested | killed | survived (equivalent) | kill rate | tests run |",
             "|---|---|---|---|---|---|---|"]
    for m, ss in population.items():
        mine = [s for s in chosen if s.module == m]
        k = sum(results[s][0] for s in mine)
        eq = sum(1 for s in equivalent if s.module == m)
        tests = ", ".join(t.removeprefix("tests/") for t in MODULES[m])
        lines.append(f"| `{m}` | {len(ss)} | {len(mine)} | {k} | {len(mine) - k} ({eq}) | "
                     f"{100 * k / max(len(mine), 1):.0f}% | {tests} |")
    survivors = [s for s in chosen if not results[s][0]]
    if survivors:
        lines += ["", "Survivors:", "", "| module:line | mutation | source line | equivalent? |", "|---|---|---|---|"]
        for s in survivors:
            src = (ROOT / s.module).read_text().splitlines()[s.line - 1].strip().replace("|", "\\|")
            why = _equivalent(s) or "no: a test is missing"
            lines.append(f"| `{s.module}:{s.line}` | `{s.operator}` | `{src[:90]}` | {why} |")
    lines += ["", "Killed: the first failing test of each mutant is in the run's log."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
