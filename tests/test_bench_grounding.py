"""benchmarks/bench_grounding.py: its scenes have exactly one aligned candidate (executed), round-trip
through the npz + JSON cache, and its figures count what they claim."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_grounding as bg  # noqa: E402


@pytest.mark.slow
def test_scenes_hold_one_aligned_candidate_per_object_and_round_trip(tmp_path):
    data = bg.build_split("unseen_objects", 2, seed=bg.DEFAULT_SEED, log=lambda *a: None)
    assert len(data["scenes"]) == 2 and {s["kind"] for s in data["scenes"]} == {"same", "other"}
    for s in data["scenes"]:
        assert s["objects"][s["correct"]] in bg.HELDOUT_OBJECTS and len(s["candidates"]) >= 2
        assert len(s["candidates"]) == len(s["objects"]) == len(s["same_category"])
        assert s["same_category"][s["correct"]]  # the target shares its own category
        others = [j for j in range(len(s["objects"])) if j != s["correct"]]
        assert any(s["same_category"][j] for j in others) == (s["kind"] == "same")
    bg.save_split(tmp_path / "u", data)
    back = bg.load_split(tmp_path / "u")
    for a, b in zip(data["scenes"], back["scenes"], strict=True):
        np.testing.assert_array_equal(a["image"], b["image"])
        assert a["instruction"] == b["instruction"] and a["correct"] == b["correct"]
        for x, y in zip(a["candidates"], b["candidates"], strict=True):
            np.testing.assert_array_equal(x, y)


class _Oracle:
    """A stand-in scorer for counting only: p = 1 for the candidate that goes to a chosen object."""

    image_size = (224, 224)

    def __init__(self, pick):
        self.pick = pick

    def score(self, image, text, cands):
        p = np.zeros(len(cands))
        p[self.pick(image, len(cands))] = 1.0
        return p


def test_figures_count_top1_and_pairs_by_category():
    img = np.zeros((224, 224, 3), np.uint8)
    scenes = [{"image": img, "instruction": "x", "candidates": [np.zeros((3, 8))] * 3, "correct": 1, "kind": "same",
               "same_category": [True, True, False], "objects": ["coke can", "7up can", "apple"]},
              {"image": img + 1, "instruction": "x", "candidates": [np.zeros((3, 8))] * 2, "correct": 0,
               "kind": "other", "same_category": [True, False], "objects": ["blue block", "lime"]}]
    r = bg.score_split(_Oracle(lambda image, n: 1 if n == 3 else 0), scenes, seed=0)["real"]
    assert r["top1"]["value"] == 1.0 and r["top1"]["n"] == 2 and r["chance"] == pytest.approx((1 / 3 + 1 / 2) / 2)
    assert (r["pairwise_same"]["n"], r["pairwise_other"]["n"]) == (1, 2)  # one same-category wrong one, two others
    r = bg.score_split(_Oracle(lambda image, n: 0), scenes, seed=0)["real"]  # always the first candidate
    # scene 1: loses to the same-category one, ties the other (1/2); scene 2: beats the other
    assert r["top1"]["value"] == 0.5 and r["pairwise_same"]["value"] == 0.0 and r["pairwise_other"]["value"] == 0.75
    # per target object: the 7up can's scene missed, the blue block's hit; only the first has a same-category pair
    assert {k: v["value"] for k, v in r["top1_by_target"].items()} == {"7up can": 0.0, "blue block": 1.0}
    assert {k: (v["n"], v["value"]) for k, v in r["pairwise_same_by_target"].items()} == {"7up can": (1, 0.0)}
    lo, hi = bg.wilson(5, 10)
    assert lo < 0.5 < hi and bg.wilson(0, 0)[0] != bg.wilson(0, 0)[0]  # NaN without trials


@pytest.mark.parametrize("instruction, family, kind", [
    ("raise the can on the left off the table", "pick_up", "side"),
    ("pick the block on the right up", "pick_up", "side"),
    ("grab the block next to the bottle and hold it up", "pick_up", "landmark"),
    ("put the coke can next to the bowl", "move_near", "attribute"),  # the template's own "next to"
    ("put the can next to the plate next to the bowl", "move_near", "landmark"),
    ("pick up the large block", "pick_up", "attribute"),
])
def test_the_expression_kind_is_read_off_the_instruction(instruction, family, kind):
    assert bg.expression_kind(instruction, family) == kind
