"""What ``select`` accepts and refuses at its boundary (issues 16 and 17): typed errors for inputs outside the
project's types, the supported batch sizes, a required ``q_start``, ``Candidate`` objects, hints for inputs in
another convention, a short ``repr``, and a config override that keeps the checkpoint's calibration."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401
import reranker
from policies.candidates import Candidate
from policies.scripted_expert import ScriptedExpert
from reranker.consensus import CONSENSUS_MAX_NEIGHBOURS, consensus_distances, consensus_log_density
from reranker.decision import Reranker, SelectConfig
from reranker.errors import InvalidInputError, InvalidTrajectoryError, RerankerWarning
from reranker.trajectory import MAX_BATCH_WAYPOINTS, MAX_CANDIDATES


@pytest.fixture(scope="module")
def scene():
    env = gym.make("TabletopPanda-PickPlace-v0")
    obs, info = env.reset(seed=3)
    good = ScriptedExpert().plan(env).data
    q0 = env.unwrapped.joint_positions()
    env.close()
    return obs["pixels"], info["task"], [good, good + np.r_[0.003, 0, 0, 0, 0, 0, 0, 0]], q0


@pytest.fixture(scope="module")
def rr(tiny_checkpoint):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RerankerWarning)  # the tiny checkpoint is uncalibrated
        return Reranker.from_pretrained(tiny_checkpoint, config=SelectConfig(threshold=0.0))


@pytest.mark.parametrize("bad_q, match", [
    ("home", r"q_start must be \(7,\) joint positions \[rad\]; got str 'home'"),
    ({"panda_joint1": 0.0}, "got dict"),
    (np.zeros(7) + 1j, "complex numbers"),
    (["0.1"] * 7, "strings"),
    (np.ones(7, bool), "booleans"),
    (np.zeros(6), r"shape \(7,\)"),
])
def test_q_start_outside_the_types_gets_a_typed_error(rr, scene, bad_q, match):
    image, text, cands, _ = scene
    with pytest.raises(InvalidInputError, match=match):
        rr.select(image, text, cands, q_start=bad_q)


def test_q_start_is_required_and_recorded(rr, scene):
    image, text, cands, q0 = scene
    with pytest.raises(InvalidInputError, match=r"q_start is required.*env.joint_positions\(\)"):
        rr.select(image, text, cands)
    res = rr.select(image, text, cands, q_start=torch.tensor(q0))  # a tensor is fine
    np.testing.assert_array_equal(res.q_start, q0)
    assert res.plan is not None and np.allclose(res.plan.q[0], q0, atol=1e-9)  # the plan starts where the arm is


@pytest.mark.parametrize("edit, match", [
    (lambda c: [x + 0j for x in c], "complex numbers"),
    (lambda c: [x.astype(str) for x in c], "strings"),
    (lambda c: [[[str(v) for v in row] for row in x] for x in c], "strings"),
    (lambda c: [np.where(np.arange(8) == 0, 1e300, x) for x in c], r"1e\+300; positions are metres"),
    (lambda c: [np.c_[x[:, :3] * 1000, x[:, 3:]] for x in c], r"millimetres\? divide by 1000"),
    (lambda c: c[0], "one candidate: pass"),  # a single (T, 8) array is not a batch
    (lambda c: Candidate(c[0], "correct"), r"one candidate: pass \[candidate\]"),
    (lambda c: [c[0][:2]] * (MAX_CANDIDATES + 1), f"at most {MAX_CANDIDATES} are supported"),
    (lambda c: [np.repeat(c[0][:1], 4096, 0)] * (MAX_BATCH_WAYPOINTS // 4096 + 1), f"at most {MAX_BATCH_WAYPOINTS}"),
])
def test_candidates_outside_the_types_or_ranges_get_typed_errors(rr, scene, edit, match):
    image, text, cands, q0 = scene
    with pytest.raises(InvalidTrajectoryError, match=match):
        rr.select(image, text, edit(cands), q_start=q0)


def test_project_candidates_tensors_and_strided_images_are_accepted(rr, scene):
    image, text, cands, q0 = scene
    ref = rr.select(image, text, cands, q_start=q0)
    as_objects = rr.select(image, text, [Candidate(c, "correct") for c in cands], q_start=q0)
    as_tensors = rr.select(image, text, [torch.tensor(c, requires_grad=True) for c in cands], q_start=q0)
    assert ref.index == as_objects.index == as_tensors.index
    np.testing.assert_allclose([s.p_aligned for s in as_tensors.scores], [s.p_aligned for s in ref.scores], rtol=1e-6)
    flipped = rr.select(image[::-1], text, cands, q_start=q0)  # negative strides: accepted, scored as that image
    same = rr.select(np.ascontiguousarray(image[::-1]), text, cands, q_start=q0)
    assert [s.p_aligned for s in flipped.scores] == [s.p_aligned for s in same.scores]


@pytest.mark.parametrize("text, match", [
    ("pick up \ud800 the can", "not valid Unicode"),
    ("\u200b\u200c\ufeff", "none of them visible"),
    ("\x00\x07\x1b", "none of them visible"),
])
def test_texts_that_are_not_instructions_are_refused(rr, scene, text, match):
    image, _, cands, q0 = scene
    with pytest.raises(InvalidInputError, match=match):
        rr.select(image, text, cands, q_start=q0)


def test_image_beyond_the_supported_size_is_refused(rr, scene):
    _, text, cands, q0 = scene
    with pytest.raises(InvalidInputError, match="at most 4096 a side"):
        rr.select(np.zeros((8, 4097, 3), np.uint8), text, cands, q_start=q0)


@pytest.mark.parametrize("kw", [{"threshold": float("nan")}, {"threshold": "0.5"}, {"tie_tolerance": float("nan")},
                                {"consensus_weight": float("nan")}, {"temperature": float("inf")},
                                {"abstain": "false"}, {"scorer_retries": -1}, {"scorer_timeout_s": 0}])
def test_select_config_refuses_nan_strings_and_out_of_range(kw):
    with pytest.raises(InvalidInputError, match="SelectConfig"):
        SelectConfig(**kw)


def test_repr_is_a_short_summary(rr, scene):
    image, text, cands, q0 = scene
    res = rr.select(image, text, cands * 32, q_start=q0)  # 64 candidates
    r = repr(res)
    assert len(r) < 300 and r.startswith(f"SelectionResult(winner {res.index}, p_aligned ")
    assert "64/64 feasible" in r or "feasible; rejected for:" in r


def test_convention_hints(rr, scene):
    image, text, cands, q0 = scene
    shifted = [np.c_[c[:, :3] + np.r_[0.5, 0.5, 0.0], c[:, 3:]] for c in cands]  # world frame, base 0.5 m off
    with pytest.warns(RerankerWarning, match="robot base frame"):
        res = rr.select(image, text, shifted, q_start=q0)
    assert res.abstained and any("a shift of about (+0.50" in w and "+0.500, +0.000) m" in w for w in res.warnings)
    scalar_first = [np.c_[c[:, :3], c[:, [6, 3, 4, 5]], c[:, 7:]] for c in cands]  # (w, x, y, z) in columns 3:7
    res = rr.select(image, text, scalar_first, q_start=q0)
    assert res.abstained and any("scalar-first" in w for w in res.warnings)
    inverted = [np.c_[c[:, :7], 1.0 - c[:, 7]] for c in cands]  # the opening instead of the closedness
    res = rr.select(image, text, inverted, q_start=q0)
    assert any("1 - g" in w for w in res.warnings)
    assert rr.select(image, text, cands, q_start=q0).warnings == ()  # the right conventions: no hint


def test_consensus_is_exact_below_the_neighbour_cap_and_bounded_above():
    rng = np.random.default_rng(0)
    base = np.tile(np.r_[0.5, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 0.0], (16, 1))
    cands = [base + np.c_[rng.normal(0, 0.02, (16, 3)), np.zeros((16, 5))] for _ in range(100)]

    def reference(cands, cols):  # one candidate at a time, the docstring's definition
        out = []
        for i, c in enumerate(cands):
            d = consensus_distances([c] + [cands[j] for j in cols])[0, 1:]
            k = [np.exp(-0.5 * (dj / 0.03) ** 2) for dj, j in zip(d, cols, strict=True) if j != i]
            out.append(np.log(max(np.mean(k), 1e-3)))
        return np.array(out)

    few = np.zeros(100, bool)
    few[:40] = True
    np.testing.assert_allclose(consensus_log_density(cands, few, 0.03), reference(cands, np.flatnonzero(few)),
                               rtol=1e-9)
    cols = np.unique(np.linspace(0, 99, CONSENSUS_MAX_NEIGHBOURS).round().astype(int))
    np.testing.assert_allclose(consensus_log_density(cands, np.ones(100, bool), 0.03), reference(cands, cols),
                               rtol=1e-9)


def test_consensus_distances_match_their_definition():
    """The vectorised distances (one (N, T, 8) stack, or a list of several lengths) against the docstring's
    definition written out: np.interp per coordinate, the nearest waypoint's gripper, a loop over pairs."""
    from reranker.consensus import CONSENSUS_WAYPOINTS, GRIPPER_DISTANCE_M

    rng = np.random.default_rng(3)

    def traj(T):
        x = np.zeros((T, 8))
        x[:, :3] = np.cumsum(rng.normal(0, 0.02, (T, 3)), 0) + [0.5, 0.0, 0.2]
        x[:, 6], x[:, 7] = 1.0, (np.arange(T) >= rng.integers(1, T)).astype(float)
        return x

    def reference(cands):
        K = CONSENSUS_WAYPOINTS
        PG = []
        for c in cands:
            s = np.linspace(0, len(c) - 1, K)
            PG.append((np.stack([np.interp(s, np.arange(len(c)), c[:, k]) for k in range(3)], 1),
                       c[np.rint(s).astype(int), 7]))
        return np.array([[np.mean(np.linalg.norm(pi - pj, axis=1)) + GRIPPER_DISTANCE_M * np.mean(np.abs(gi - gj))
                          for pj, gj in PG] for pi, gi in PG])

    same = np.stack([traj(40) for _ in range(9)])
    np.testing.assert_allclose(consensus_distances(same), reference(same), rtol=0, atol=1e-12)
    mixed = [traj(T) for T in (5, 17, 40, 64, 2, 33)]
    np.testing.assert_allclose(consensus_distances(mixed), reference(mixed), rtol=0, atol=1e-12)
    np.testing.assert_allclose(consensus_distances(mixed, np.array([4, 1])), reference(mixed)[:, [4, 1]], atol=1e-12)
    assert np.all(np.diag(consensus_distances(same)) == 0.0)


@pytest.mark.slow
def test_select_with_a_config_keeps_the_checkpoints_calibration(scene):
    """Issue 17.4: overriding one field of SelectConfig keeps the shipped temperature (the one build-model fitted
    and recorded in the model's metrics.json); temperature=1.0 in the config replaces it, which moves every p away
    from 0.5 when the fitted T > 1 and towards it when T < 1."""
    import json

    from reranker.decision import DEFAULT_CHECKPOINT

    image, text, cands, q0 = scene
    default = Reranker.from_pretrained()
    fitted = json.loads((DEFAULT_CHECKPOINT / "metrics.json").read_text())["calibration"]["temperature"]
    assert default.temperature == pytest.approx(fitted, abs=1e-9) and abs(fitted - 1.0) > 0.01
    ref = default.select(image, text, cands, q_start=q0)
    res = reranker.select(image, text, cands, q_start=q0, config=SelectConfig(threshold=0.3))
    np.testing.assert_allclose([s.p_aligned for s in res.scores], [s.p_aligned for s in ref.scores], rtol=1e-9)
    hot = reranker.select(image, text, cands, q_start=q0, config=SelectConfig(temperature=1.0))
    sharper, softer = (hot, ref) if fitted > 1.0 else (ref, hot)
    assert all(abs(h.p_aligned - 0.5) >= abs(s.p_aligned - 0.5) - 1e-12
               for h, s in zip(sharper.scores, softer.scores, strict=True))
    assert max(abs(h.p_aligned - s.p_aligned) for h, s in zip(hot.scores, ref.scores, strict=True)) > 1e-4
