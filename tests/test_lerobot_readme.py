"""The README's LeRobot command is the benchmark's, and, run short with the shipped models, it moves the arm.

The command is read from the README itself. Run as written (``lerobot-eval``, a subprocess) for one episode of
60 steps, it must decide without abstaining (the issue: with abstention on by default every decision abstained
and the robot never moved) and the episode's video must show the scene change; run through the benchmark's code
(``benchmarks/bench_lerobot.py``: lerobot-eval's own functions) it must make the same decisions.
"""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_lerobot  # noqa: E402

SHORT = ["--eval.n_episodes=1", "--env.episode_length=60"]  # the last occurrence of a flag wins
DECISION = re.compile(r"reranked: env 0 step (\d+): (executing candidate (\d+) of \d+|abstained)")


def readme_command(needle: str) -> list[str]:
    """The arguments of the README's shell command containing ``needle`` (after the program)."""
    text = (REPO / "README.md").read_text()
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            if needle in line:
                args = shlex.split(line.split("#")[0])
                return args[1:]
    raise AssertionError(f"no README command with {needle!r}")


def test_the_readme_command_is_the_benchmarks_reranked_condition():
    assert readme_command("lerobot-eval --policy.type=reranked") == bench_lerobot.lerobot_eval_args()


def _decisions(log: str) -> list[tuple[int, int | None]]:
    return [(int(m[1]), None if m[2] == "abstained" else int(m[3])) for m in DECISION.finditer(log)]


@pytest.mark.slow
def test_the_readme_command_moves_the_arm_and_the_benchmark_decides_the_same(tmp_path):
    import imageio.v3 as iio
    import torch

    args = [*readme_command("lerobot-eval --policy.type=reranked"), *SHORT]
    env = {**{k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    p = subprocess.run([str(BIN / "lerobot-eval"), *args, f"--output_dir={tmp_path / 'eval'}"], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-5000:]
    cli = _decisions(p.stderr)
    assert cli and all(winner is not None for _, winner in cli), p.stderr[-3000:]  # decided, never abstained
    assert "do not apply here" in p.stderr  # LeRobot's "random weights" warning for --policy.type is explained
    (video,) = (tmp_path / "eval" / "videos").rglob("*.mp4")
    frames = iio.imread(video, plugin="pyav")  # (T, H, W, 3)
    assert len(frames) > 50
    moved = np.abs(frames[-1].astype(float) - frames[0].astype(float)).mean(-1) > 40  # pixels that changed a lot
    assert moved.mean() > 0.005, f"only {100 * moved.mean():.2f}% of the pixels changed: the arm did not move"

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as OMP_NUM_THREADS=1 in the command
    cwd = os.getcwd()
    try:
        os.chdir(REPO)  # the README's paths are relative to the repository
        run = bench_lerobot.run_condition(args)
    finally:
        os.chdir(cwd)
        torch.set_num_threads(threads)
    assert run["seeds"] == [0] and run["abstentions"] == 0
    assert run["trace"] == cli  # the same decisions at the same steps, the same candidates executed
