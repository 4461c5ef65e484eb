"""The generated-mutant tool (benchmarks/mutation_generated.py) mutates what it says, once, and nothing else."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))

import mutation_generated as mg  # noqa: E402

SOURCE = '''"""Docstring with 3 numbers < 4."""
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    LIMIT = 7


def f(x: int = 2, y: float = 0.5) -> bool:
    if x < 3 and not y:
        raise ValueError(f"x = {x} must be < 3")
    return x * y >= -1.0


def __repr__(self):
    return 1 + 1
'''


def _ops(source: str) -> list[tuple[int, str]]:
    return [(s.line, s.operator) for s in mg.sites("m.py", source)]


def test_sites_cover_the_operators_and_skip_strings_raises_reprs_and_type_checking():
    ops = _ops(SOURCE)
    assert sorted(ops) == sorted([
        (8, "2 -> 3"), (8, "0.5 -> 1.5"),  # defaults (their annotations are not mutated)
        (9, "and -> or"), (9, "< -> <="), (9, "3 -> 4"), (9, "not x -> x"),
        (11, ">= -> >"), (11, "* -> /"), (11, "-x -> x"), (11, "1.0 -> 2.0"),
    ])  # nothing from the docstring, the raise's message, TYPE_CHECKING or __repr__


def test_each_mutant_changes_exactly_its_node():
    original = ast.dump(ast.parse(SOURCE))
    for site in mg.sites("m.py", SOURCE):
        mutated = mg.mutate(SOURCE, site)
        assert ast.dump(ast.parse(mutated)) != original, site
        assert mg.sites("m.py", mutated) != mg.sites("m.py", SOURCE)
    lt = next(s for s in mg.sites("m.py", SOURCE) if s.operator == "< -> <=")
    assert "x <= 3 and (not y)" in mg.mutate(SOURCE, lt)
    before, after = {}, {}
    exec(compile(SOURCE, "m", "exec"), before)  # the test's own source
    exec(compile(mg.mutate(SOURCE, lt), "m", "exec"), after)
    assert before["f"](3, 0.0) is True  # 3 < 3 is false: no error, 0 >= -1
    with pytest.raises(ValueError, match="x = 3"):  # 3 <= 3: the mutant raises
        after["f"](3, 0.0)
    assert before["f"](4, 0.0) is after["f"](4, 0.0) is True


def test_a_changed_source_is_refused_rather_than_mutated_elsewhere():
    site = mg.sites("m.py", SOURCE)[2]
    with pytest.raises(RuntimeError, match="source changed"):
        mg.mutate(SOURCE, mg.Site(site.module, site.index, site.line, "not the operator there"))


def test_wilson_interval():
    lo, hi = mg.wilson(9, 10)
    assert 59 < lo < 60 and 98 < hi < 99.5
    assert mg.wilson(0, 0) == (0.0, 100.0)
