"""benchmarks/compare_studies.py: two runs of a study compared episode by episode, and refused when they differ in
their episodes or arms."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import compare_studies as cs  # noqa: E402

from reranker.ablations import FIELDS  # noqa: E402


def _run(folder: Path, rows: list[tuple[int, int, str]], arm: str = "shipped/reranker/N=16") -> Path:
    folder.mkdir()
    with open(folder / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        for seed, success, p in rows:
            w.writerow({k: "" for k in FIELDS} | {"arm": arm, "seed": seed, "success": success, "p_chosen": p})
    return folder


def test_outcomes_and_winners_are_compared_episode_by_episode(tmp_path):
    a = _run(tmp_path / "a", [(0, 1, "0.9"), (1, 0, "0.5"), (2, 1, "0.7")])
    b = _run(tmp_path / "b", [(2, 1, "0.6"), (1, 1, "0.5"), (0, 1, "0.9")])  # another order, another winner in 2
    c = cs.compare(cs.load(a, None), cs.load(b, None))
    assert c == {"episodes": 3, "success_a": 2, "success_b": 3, "outcome_differs": [1], "other_winner": [2]}


def test_other_episodes_or_several_arms_are_refused(tmp_path):
    a = _run(tmp_path / "a", [(0, 1, "0.9"), (1, 0, "0.5")])
    b = _run(tmp_path / "b", [(0, 1, "0.9"), (5, 0, "0.5")])
    with pytest.raises(SystemExit, match="other episode seeds"):
        cs.compare(cs.load(a, None), cs.load(b, None))
    with open(a / "results.csv", "a", newline="") as f:
        csv.DictWriter(f, FIELDS).writerow({k: "" for k in FIELDS} | {"arm": "shipped/random/N=16", "seed": 0,
                                                                     "success": 0, "p_chosen": ""})
    with pytest.raises(SystemExit, match="pass --arm"):
        cs.load(a, None)
    assert set(cs.load(a, "shipped/random/N=16")) == {0}
