"""The candidate overlay a person reads: the instruction above, paths on the image, the p(aligned) colour bar,
the legend and the outcome below."""

import gymnasium as gym
import numpy as np

import envs  # noqa: F401
from reranker import viz


def test_the_overlay_carries_instruction_colour_bar_legend_and_outcome():
    from policies.scripted_expert import ScriptedExpert

    env = gym.make("TabletopPanda-PickUp-v0")
    obs, info = env.reset(seed=2)
    plan = ScriptedExpert().plan(env).data
    other = plan.copy()
    other[:, 1] += 0.15
    args = (obs["pixels"], env, [plan, other], [0.9, 0.2], [True, False], 0)
    bare = viz.draw_candidates(*args)
    full = viz.draw_candidates(*args, instruction=info["task"], outcome="success")
    env.close()
    H, W = 2 * obs["pixels"].shape[0], 2 * obs["pixels"].shape[1]
    assert bare.shape == (H + viz.FOOTER_PX, W, 3)
    top = full.shape[0] - H - viz.FOOTER_PX
    assert top >= viz.LINE_PX and full.shape[1] == W  # a band for the instruction
    header = full[:top]
    assert (np.abs(header.astype(int) - viz.BACKGROUND).sum(-1) > 200).any()  # text drawn in it
    np.testing.assert_array_equal(full[top:top + H], bare[:H])  # the same picture under it
    bar = full[top + H + viz.PAD + viz.BAR_PX // 2]  # the colour bar's middle row: red -> yellow -> green
    left, right = bar[viz.PAD + 1].astype(int), bar[viz.PAD + 200].astype(int)
    assert left[0] > 200 and left[1] < 60 and right[1] > 200 and right[0] < 60
    assert (full[top + H:] != bare[H:]).any()  # the outcome is written in the footer
    # the winner's path is outlined in white on the image, the infeasible one is drawn too
    assert (bare[:H] == viz.WINNER_OUTLINE).all(-1).sum() > 50
    assert (bare[:H] != viz.draw_candidates(obs["pixels"], env, [], [], [], None)[:H]).any()
