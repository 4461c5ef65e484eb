"""benchmarks/bench_lerobot.py counts a success when LeRobot's ``rollout`` sees one.

LeRobot's ``rollout`` reads success only from ``info["final_info"]["is_success"]``, which a Gymnasium
>= 1.0 vector env writes only with ``autoreset_mode=SAME_STEP`` (what ``lerobot.envs.factory.make_env``
uses). The benchmark built its ``SyncVectorEnv`` with the default (NEXT_STEP), so every episode read
as a failure, even one the env ended by succeeding: the expert's own waypoints replayed through the
``reranked`` plugin "succeeded 0/2" on its training seeds while ending at step ~190 of 400.
"""

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_lerobot  # noqa: E402


class _HoldStill(nn.Module):
    """Commands the measured joints, gripper open: a stand-in policy for ``rollout``."""

    def reset(self):
        pass

    def select_action(self, batch):
        state = batch["observation.state"]
        return torch.cat([state[:, :7], torch.zeros_like(state[:, :1])], dim=1)


def _rollout(vec_env, succeed_at: int) -> dict:
    from lerobot.scripts.lerobot_eval import rollout

    from envs.tabletop.tasks import FailureReason

    env = vec_env.envs[0].unwrapped
    reason = next(iter(FailureReason))  # any: reported only when an episode times out
    env._evaluate = lambda timed_out=False: (env._steps >= succeed_at, reason)  # the task "succeeds" at that step
    same = lambda x: x  # noqa: E731
    return rollout(vec_env, _HoldStill(), same, same, same, same, seeds=[0])


def test_an_episode_ending_success_is_counted():
    from envs.lerobot_env import TabletopEnvConfig

    cfg = TabletopEnvConfig(episode_length=20, image_height=32, image_width=32)
    vec = bench_lerobot.make_vector_env(cfg)
    try:
        data = _rollout(vec, succeed_at=3)
    finally:
        vec.close()
    assert data["done"].shape[1] == 3  # terminated on success
    assert bool(data["success"][0].any())

    # what the benchmark did before: the same episode ends at step 3 and reads as a failure
    plain = gym.vector.SyncVectorEnv([lambda: gym.make(cfg.gym_id, disable_env_checker=True, **cfg.gym_kwargs)])
    try:
        data = _rollout(plain, succeed_at=3)
    finally:
        plain.close()
    assert data["done"].shape[1] == 3 and not bool(np.asarray(data["success"]).any())


def test_picked_objects_names_what_the_gripper_lifted():
    """The bench's 'picked any object' column: empty at reset, the target after the expert's pick-up, and
    recorded by the wrapper at the episode's end (before the vector env resets it)."""
    from envs.lerobot_env import TabletopEnvConfig
    from policies.scripted_expert import ScriptedExpert
    from reranker.executor import Executor

    env = gym.make("TabletopPanda-PickUp-v0")
    env.reset(seed=3)
    u = env.unwrapped
    assert bench_lerobot.picked_objects(env) == []
    report = Executor().execute(env, ScriptedExpert().plan(env).data)
    assert report.success
    assert bench_lerobot.picked_objects(env) == [u.objects[u.current_task.target].spec.name]
    env.close()

    vec = bench_lerobot.make_vector_env(TabletopEnvConfig(episode_length=3, image_height=32, image_width=32))
    try:
        _rollout(vec, succeed_at=99)  # times out at step 3 with nothing lifted
        assert vec.envs[0].picked == [] and vec.envs[0].task == vec.envs[0].unwrapped.task
        assert len(vec.envs[0].episodes) == 1 and vec.envs[0].episodes[0][0] == []  # read before the autoreset
    finally:
        vec.close()


def test_the_bench_env_is_lerobots_make_env_plus_a_recorder():
    """The benchmark's vector env is the one ``lerobot.envs.factory.make_env`` builds (what lerobot-eval runs),
    with only the recording wrapper added: same autoreset mode, same env, same observations and outcomes."""
    from lerobot.envs.factory import make_env

    from envs.lerobot_env import TabletopEnvConfig

    cfg = TabletopEnvConfig(episode_length=5, image_height=32, image_width=32)
    ours, theirs = bench_lerobot.make_vector_env(cfg), make_env(cfg, n_envs=1)[cfg.type][0]
    try:
        assert ours.autoreset_mode == theirs.autoreset_mode == gym.vector.AutoresetMode.SAME_STEP
        assert ours.envs[0].unwrapped.spec.id == theirs.envs[0].unwrapped.spec.id == cfg.gym_id
        a, b = ours.reset(seed=[4])[0], theirs.reset(seed=[4])[0]
        assert all(np.array_equal(a[k], b[k]) for k in a) and a.keys() == b.keys()
        hold = np.append(a["agent_pos"][0, :7], 0.0)[None]
        for _ in range(5):
            x, y = ours.step(hold), theirs.step(hold)
            assert all(np.array_equal(x[0][k], y[0][k]) for k in x[0]) and np.array_equal(x[2:4], y[2:4])
        assert len(ours.envs[0].episodes) == 1  # the truncated episode was recorded
    finally:
        ours.close()
        theirs.close()


def test_the_report_with_and_without_the_base_condition(tmp_path):
    """``--skip-base`` leaves the base alone out of the report (no "extra time" line); with it, the extra time is
    the reranked decision's minus the base's."""
    import argparse

    def run(n, successes, total, label=None):
        return {"n": n, "consensus_weight": 1.0, "abstain": False, "args": [f"--policy.num_candidates={n}"],
                "successes": successes, "picked": successes, "on_target": [True, False], "decisions": 2,
                "abstentions": 0, "reasons": [], "label": label,
                "seconds": {"total": total, "sample": 0.1, "feasibility": 0.01, "scoring": 0.02, "timing": 0.005}}

    common = dict(task="TabletopPanda-PickUp-v0", seed=0, episodes=4, episode_length=400, base="b", scorer="s",
                  hold_steps=25)
    both = tmp_path / "both.md"
    bench_lerobot.write(argparse.Namespace(**common, skip_base=False, report=both),
                        [run(1, [0, 0, 0, 1], 0.07, "base policy alone (N = 1)"), run(16, [1, 1, 0, 1], 0.25)])
    text = both.read_text()
    assert "| base policy alone (N = 1) | 25 % (1/4;" in text and "| reranked (N = 16," in text
    assert "(reranked - base): **180.0 ms**; the reranked decision takes **3.57x**" in text
    assert "| 250.0 (100.0 / 10.0 / 20.0 / 5.0) |" in text
    only = tmp_path / "only.md"
    bench_lerobot.write(argparse.Namespace(**common, skip_base=True, report=only), [run(16, [1, 1, 0, 1], 0.25)])
    text = only.read_text()
    assert "base policy alone" not in text and "75 % (3/4;" in text and "not run (`--skip-base`)" in text
    # with the decisions recorded: the winners on target at the first decision and at later ones, apart
    rec = [{"step": 0, "winner": 0, "objects": [1, 2], "target": 1}, {"step": 0, "winner": 1, "objects": [1, 2],
            "target": 1}, {"step": 240, "winner": 1, "objects": [1, 2], "target": 2}]
    bench_lerobot.write(argparse.Namespace(**common, skip_base=True, report=only),
                        [{**run(16, [1, 1, 0, 1], 0.25), "records": rec}])
    text = only.read_text()
    assert "first decision 50 % (1/2;" in text and "later one (after the first motion did not succeed) 100 % (1/1;" \
        in text


def test_a_decision_record_keeps_every_candidate_in_order():
    """``--decisions``: one plain-JSON record per decision, the candidates' objects, verdicts (with an infeasible
    one's reasons) and scores in candidate order, so that a wrong-object winner can be traced to what was proposed
    and how it scored."""
    import json

    from lerobot_policy_reranker.modeling_reranked import Decision
    from reranker.decision import CandidateScore

    scores = tuple(CandidateScore(index=i, p_aligned=p, p_raw=p, feasible=f, reasons=() if f else ("IK_FAILED",),
                                  margins={}, terms={"pmap": p}, total=p)
                   for i, (p, f) in enumerate([(0.9, False), (0.7, True), (0.2, True)]))
    x = Decision(env_index=0, step=40, abstained=False, reason=None, winner=1, n_feasible=2, duration=1.0,
                 objects=(2, 0, 2), scores=scores, seconds={"sample": 0.0312345678, "total": 0.05})
    r = bench_lerobot.decision_record(x, episode=3, target=2)
    assert r == {"episode": 3, "step": 40, "target": 2, "winner": 1, "abstained": False, "objects": [2, 0, 2],
                 "feasible": [False, True, True], "reasons": [["IK_FAILED"], [], []], "p_aligned": [0.9, 0.7, 0.2],
                 "total": [0.9, 0.7, 0.2], "seconds": {"sample": 0.03123, "total": 0.05}}
    assert json.loads(json.dumps(r)) == r


def test_the_consensus_sweep_recomputes_each_weights_winner_from_the_recorded_terms():
    """``lerobot_consensus_sweep``: at the recorded weight the recorded winner, at weight 0 the feasible candidate
    of highest p, never an infeasible one; first and later decisions counted apart."""
    import math

    import lerobot_consensus_sweep as sweep

    lp = [math.log(p) for p in (0.9, 0.5, 0.95)]
    cons = [-3.0, -0.2, 0.0]  # candidate 0 lies far from the others, 2 is infeasible
    first = {"step": 0, "winner": 1, "target": 0, "objects": [0, 1, 0], "feasible": [True, True, False],
             "p_aligned": [0.9, 0.5, 0.95], "total": [lp[0] + cons[0], lp[1] + cons[1], -math.inf]}
    later = {**first, "step": 120}
    assert sweep.winner(first, 1.0, 1.0) == 1 and sweep.winner(first, 0.0, 1.0) == 0
    assert sweep.winner(first, 0.1, 1.0) == 0 and sweep.winner(first, 0.5, 1.0) == 1
    counts = sweep.sweep([first, later], 1.0, (1.0, 0.0))
    assert counts[1.0] == {"first": [0, 1], "later": [0, 1]} and counts[0.0] == {"first": [1, 1], "later": [1, 1]}
    held = {**first, "winner": None}  # a decision that held still is not counted
    assert sweep.sweep([held], 1.0, (0.0,))[0.0] == {"first": [0, 0], "later": [0, 0]}
