"""``reranker.select`` / ``reranker.decision``: feasibility + PMAP scoring + Ruckig timing of the winner, abstention,
bad input."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from policies.scripted_expert import ScriptedExpert, topdown_quat
from reranker.decision import AbstainReason, Reranker, SelectConfig, calibrate
from reranker.errors import CheckpointError, InvalidInputError, InvalidTrajectoryError, RerankerWarning


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoint):
    return tiny_checkpoint


@pytest.fixture(scope="module")
def decision():
    env = gym.make("TabletopPanda-PickPlace-v0")
    obs, info = env.reset(seed=3)
    good = ScriptedExpert().plan(env).data
    far = np.tile(np.r_[2.0, 0.0, 0.3, topdown_quat(0.0), 0.0], (good.shape[0], 1))  # out of reach
    through_table = good.copy()
    through_table[:, 2] -= 0.08  # the grasp goes 8 cm into the table
    q0 = env.unwrapped.joint_positions()
    env.close()
    return obs["pixels"], info["task"], [far, good, through_table, good.copy()], q0


def test_select_picks_a_feasible_candidate_and_times_it(checkpoint, decision):
    image, text, cands, q0 = decision
    rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0, temperature=2.0))
    res = rr.select(image, text, cands, q_start=q0)
    assert not res.abstained and res.index in (1, 3)
    assert res.n_infeasible == 2
    assert not res.scores[0].feasible and "IK_FAILED" in res.scores[0].reasons
    assert not res.scores[2].feasible and "SCENE_COLLISION" in res.scores[2].reasons
    np.testing.assert_array_equal(res.trajectory, cands[res.index])
    assert res.plan is not None and res.plan.limits_ok and res.plan.duration > 1.0
    # identical candidates 1 and 3 tie: the lower index wins
    assert res.index == 1
    p_raw = rr.scorer.score(rr._resize(image), text, cands)  # the scorer on the image it was given
    for s in res.scores:
        assert s.total == pytest.approx(sum(s.terms.values())) or (s.total == -np.inf and not s.feasible)
        assert s.p_raw == pytest.approx(p_raw[s.index], abs=1e-6)
        assert s.p_aligned == pytest.approx(calibrate(p_raw[s.index], 2.0), abs=1e-9)
        assert abs(s.p_aligned - 0.5) < abs(s.p_raw - 0.5) or s.p_raw == pytest.approx(0.5)  # T = 2 pulls to 0.5
    assert set(res.timings) >= {"feasibility", "scoring", "timing"}


def test_abstains_when_nothing_is_feasible(checkpoint, decision):
    image, text, cands, q0 = decision
    rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0))
    res = rr.select(image, text, [cands[0], cands[2]], q_start=q0)
    assert res.abstained and res.abstain_reason is AbstainReason.NO_FEASIBLE
    assert res.index is None and res.trajectory is None and res.plan is None


def test_abstains_below_threshold_and_not_when_abstention_is_off(checkpoint, decision):
    image, text, cands, q0 = decision
    res = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=1.0)).select(image, text, cands,
                                                                                          q_start=q0)
    assert res.abstained and res.abstain_reason is AbstainReason.BELOW_THRESHOLD
    res = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=1.0, abstain=False)).select(
        image, text, cands, q_start=q0)
    assert not res.abstained and res.scores[res.index].feasible


def test_calibration_is_monotone_temperature_scaling():
    p = np.array([0.1, 0.5, 0.9])
    np.testing.assert_allclose(calibrate(p, 1.0), p)
    hot = calibrate(p, 2.0)
    assert hot[1] == pytest.approx(0.5) and 0.1 < hot[0] < 0.5 < hot[2] < 0.9


def test_bad_inputs_get_clear_errors(checkpoint, decision):
    image, text, cands, q0 = decision
    rr = Reranker.from_pretrained(checkpoint)
    with pytest.raises(InvalidInputError, match=r"shape \(H, W, 3\)"):
        rr.select(image[..., 0], text, cands, q_start=q0)
    with pytest.raises(InvalidInputError, match="uint8"):
        rr.select(image.astype(np.float32), text, cands, q_start=q0)
    with pytest.raises(InvalidInputError, match="text is empty"):
        rr.select(image, "  ", cands, q_start=q0)
    with pytest.raises(InvalidInputError, match="at most 1000"):
        rr.select(image, "x" * 1001, cands, q_start=q0)
    with pytest.raises(InvalidTrajectoryError, match="empty"):
        rr.select(image, text, [], q_start=q0)
    with pytest.raises(InvalidTrajectoryError, match=r"candidates\[1\]"):
        rr.select(image, text, [cands[1], cands[1][:, :7]], q_start=q0)
    bad = cands[1].copy()
    bad[3, 2] = np.nan
    with pytest.raises(InvalidTrajectoryError, match="non-finite"):
        rr.select(image, text, [bad], q_start=q0)
    with pytest.raises(InvalidInputError, match="q_start"):
        rr.select(image, text, cands, q_start=np.zeros(6))
    with pytest.raises(CheckpointError, match="no scorer checkpoint"):
        Reranker.from_pretrained(checkpoint.parent / "missing")
    with pytest.raises(InvalidInputError, match="threshold"):
        SelectConfig(threshold=1.5)


def test_concurrent_scoring_gives_the_same_decision_as_serial(checkpoint, decision):
    image, text, cands, q0 = decision
    out = {}
    for concurrent in (True, False):
        rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0, concurrent=concurrent))
        out[concurrent] = rr.select(image, text, cands, q_start=q0)
    a, b = out[True], out[False]
    assert a.index == b.index and a.abstain_reason == b.abstain_reason
    np.testing.assert_allclose([s.p_aligned for s in a.scores], [s.p_aligned for s in b.scores], rtol=1e-6)
    assert [s.feasible for s in a.scores] == [s.feasible for s in b.scores]
    assert a.timings["feasibility_and_scoring"] <= a.timings["feasibility"] + a.timings["scoring"] + 0.05


def test_scorer_process_gives_the_same_decision_and_reports_its_errors(checkpoint, decision, tmp_path):
    """``scorer_process``: the scorer in a spawned worker; the same decision as in-process scoring, a clear
    error for a scorer without a checkpoint on disk or a corrupt one, and the worker stops on close()."""
    from reranker.scorer.service import ScorerProcess

    image, text, cands, q0 = decision
    rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0, concurrent=False))
    ref = rr.select(image, text, cands, q_start=q0)
    rr.config = SelectConfig(threshold=0.0, scorer_process=True)
    a = rr.select(image, text, cands, q_start=q0)
    b = rr.select(image, text, cands, q_start=q0)  # the same worker, a second request
    service = rr.scorer_worker
    assert service.alive and a.index == b.index == ref.index and a.timings["scoring"] > 0
    np.testing.assert_allclose([s.p_aligned for s in a.scores], [s.p_aligned for s in ref.scores], rtol=1e-6)
    # the consensus term from the distances the worker computed equals the one computed here
    assert [s.terms.get("consensus") for s in a.scores] == [s.terms.get("consensus") for s in ref.scores]
    rr.close()
    assert not service.alive
    bare = Reranker(rr.scorer, config=SelectConfig(scorer_process=True))
    with pytest.raises(InvalidInputError, match="from_pretrained"):
        bare.select(image, text, cands, q_start=q0)
    (tmp_path / "model.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="could not load"):
        ScorerProcess(tmp_path)


def test_a_script_without_a_main_guard_can_use_the_scorer_process(checkpoint, tmp_path):
    """The worker is a fresh interpreter that imports only the package, never the caller's ``__main__``: a script
    whose top level starts it runs once and exits 0 (a ``multiprocessing`` spawn would import the script again
    in the child and fail there). Its probabilities are the in-process scorer's, and close() leaves no process."""
    import subprocess
    import sys

    script = tmp_path / "no_guard.py"
    script.write_text(
        "import os\n"
        "import numpy as np\n"
        "from reranker.scorer.model import PMAPScorer\n"
        "from reranker.scorer.service import ScorerProcess\n"
        f"CKPT = {str(checkpoint)!r}\n"
        "print('top level ran', flush=True)\n"
        "rng = np.random.default_rng(0)\n"
        "size = PMAPScorer.from_checkpoint(CKPT).image_size\n"
        "image = rng.integers(0, 255, (*size, 3), dtype=np.uint8)\n"
        "cands = [np.c_[rng.normal(0.4, 0.1, (16, 3)), np.tile([0, 1, 0, 0, 0.0], (16, 1))] for _ in range(3)]\n"
        f"w = ScorerProcess({str(checkpoint)!r})\n"
        "w.submit(image, 'pick up the coke can', cands)\n"
        "p = w.result()\n"
        f"ref = PMAPScorer.from_checkpoint({str(checkpoint)!r}).score(image, 'pick up the coke can', cands)\n"
        "np.testing.assert_allclose(p, ref, rtol=1e-5, atol=1e-6)\n"
        "pid = w.pid\n"
        "w.close()\n"
        "try:\n"
        "    os.kill(pid, 0)\n"
        "    print('worker still running')\n"
        "except ProcessLookupError:\n"
        "    print('worker gone')\n")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("top level ran") == 1 and "worker gone" in out.stdout, out.stdout


def test_consensus_term_prefers_the_mode_and_adds_up(checkpoint, decision):
    from reranker.consensus import consensus_log_density

    image, text, cands, q0 = decision
    good = cands[1]
    mode = [good + np.r_[0.002 * k, 0, 0, 0, 0, 0, 0, 0] for k in range(4)]  # 4 plans within 6 mm
    outlier = good.copy()
    outlier[:, 1] += 0.08  # the same plan 8 cm to the side
    batch = mode + [outlier]
    ld = consensus_log_density(batch, np.ones(5, bool), 0.03)
    assert ld[:4].min() > -0.3 and ld[4] == pytest.approx(-0.5 * (0.08 / 0.03) ** 2, rel=0.02)  # Gaussian kernel
    assert np.all(consensus_log_density(batch, np.eye(5, dtype=bool)[0], 0.03) == 0)  # one feasible: no term
    rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0, consensus_weight=1.0))
    res = rr.select(image, text, batch, q_start=q0)
    for s in res.scores:
        assert "consensus" in s.terms and s.total == pytest.approx(sum(s.terms.values()))
    assert res.index != 4
    with pytest.raises(InvalidInputError, match="consensus_weight"):
        SelectConfig(consensus_weight=-1.0)


def test_ties_go_to_the_larger_collision_margin(checkpoint, decision):
    """Totals within ``tie_tolerance`` tie (here every total, with a tolerance of 100); the candidate that keeps
    more clearance wins, whatever its index."""
    image, text, cands, q0 = decision
    higher = cands[1].copy()
    higher[:, 2] += 0.005  # the same plan 5 mm higher: more clearance over the table at the grasp
    rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0, tie_tolerance=100.0,
                                                                  consensus_weight=0.0))
    res = rr.select(image, text, [cands[1], higher], q_start=q0)
    margins = [s.margins["collision_distance"] for s in res.scores]
    assert all(s.feasible for s in res.scores) and margins[1] > margins[0] + 1e-3, margins
    assert res.index == 1


@pytest.mark.parametrize("field, bad, good", [
    ("threshold", -0.01, 0.0), ("threshold", 1.01, 1.0), ("tie_tolerance", -1e-9, 0.0),
    ("consensus_weight", -0.1, 0.0), ("consensus_bandwidth_m", 0.0, 1e-3), ("scorer_timeout_s", 0.0, 0.5),
    ("scorer_start_timeout_s", 0.0, 1.0), ("temperature", 0.0, 0.1), ("threshold", float("nan"), 0.5),
    ("scorer_retries", 11, 10), ("scorer_retries", -1, 0), ("scorer_retries", True, 1), ("abstain", 1, True),
])
def test_select_config_bounds_are_exact(field, bad, good):
    """Each bound of SelectConfig, just outside (refused, naming the field) and on it (accepted)."""
    with pytest.raises(InvalidInputError, match=field):
        SelectConfig(**{field: bad})
    assert getattr(SelectConfig(**{field: good}), field) == good


def test_an_untimed_decision_has_no_plan_and_is_not_retimed(checkpoint, decision):
    image, text, cands, q0 = decision
    rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0))
    res = rr.select(image, text, cands, q_start=q0, time_winner=False)
    assert not res.abstained and res.index == 1 and res.plan is None and res.retimed is False
    assert res.dropped == {}


def test_calibration_keeps_certain_scores_finite_and_inside_zero_one():
    """p = 0 or 1 from the scorer: clipped before the logit, so the calibrated p stays strictly inside (0, 1)
    (log p is a term of the total: -inf there would make a sure candidate look infeasible)."""
    with np.errstate(all="raise"):
        hot = calibrate(np.array([0.0, 1.0]), 2.0)
    assert 0.0 < hot[0] < 1e-5 and 1 - 1e-5 < hot[1] < 1.0


def test_an_uncalibrated_checkpoint_uses_temperature_one(checkpoint, decision):
    image, text, cands, q0 = decision
    rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0))
    assert rr.calibration is None and rr.temperature == 1.0
    res = rr.select(image, text, cands, q_start=q0)
    assert all(s.p_aligned == pytest.approx(s.p_raw, abs=1e-9) for s in res.scores)


def test_the_calibration_warning_points_at_the_callers_line(checkpoint):
    with pytest.warns(RerankerWarning, match="no calibration") as record:
        Reranker.from_pretrained(checkpoint)
    assert record[0].filename == __file__


def test_select_config_is_immutable():
    """A Reranker and its copies (``select(config=...)``) share configs: none can change under another."""
    import dataclasses

    cfg = SelectConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.threshold = 0.9  # type: ignore[misc]
    assert dataclasses.replace(cfg, threshold=0.9).threshold == 0.9 and cfg.threshold == 0.5


def test_decision_timings_are_durations_within_the_call(checkpoint, decision):
    import time

    image, text, cands, q0 = decision
    rr = Reranker.from_pretrained(checkpoint, config=SelectConfig(threshold=0.0, temperature=1.0))
    t0 = time.perf_counter()
    res = rr.select(image, text, cands, q_start=q0)
    wall = time.perf_counter() - t0
    assert set(res.timings) >= {"feasibility", "scoring", "feasibility_and_scoring", "timing"}
    assert all(0.0 <= v <= wall for v in res.timings.values()), res.timings
    assert res.timings["feasibility"] <= res.timings["feasibility_and_scoring"]
