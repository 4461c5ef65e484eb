"""Installed as a wheel (not editable), from another directory, the project runs a decision and an env
episode: every file it reads at run time is package data.

The wheel is built from a copy of the working tree (its tracked and untracked, not ignored files), installed
with ``pip install --no-deps --target`` into a scratch venv whose dependencies come from this venv through a
``.pth`` file (platform notes: a minute instead of reinstalling torch), and run with no ``PYTHONPATH``, no
``MUJOCO_GL`` and a working directory outside the repository.
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

SCRIPT = r'''
import json, os, sys
assert "MUJOCO_GL" not in os.environ
import reranker, envs, policies, lerobot_policy_reranker
assert "MUJOCO_GL" not in os.environ, "importing the library changed MUJOCO_GL"
files = {m.__name__: m.__file__ for m in (reranker, envs, policies, lerobot_policy_reranker)}

import gymnasium as gym
import numpy as np
from policies.scripted_expert import ScriptedExpert
from reranker.executor import Executor
from reranker.robots import available_robots

env = gym.make("TabletopPanda-PickUp-v0")
obs, info = env.reset(seed=3)
plan = ScriptedExpert().plan(env).data  # (T, 8)
rng = np.random.default_rng(0)
far = plan.copy(); far[:, :3] += [0.0, 0.0, 2.0]  # 2 m above the plan: out of reach
res = reranker.select(obs["pixels"], info["task"], [far, plan], q_start=env.unwrapped.joint_positions(),
                      config=reranker.SelectConfig(abstain=False))
report = Executor().execute(env, res.trajectory)

from reranker.dataset.config import DatasetConfig
from reranker.scorer.config import load_config
shipped_configs = [load_config("configs/scorer/tiny.yaml").model.d_model,  # by name, from another directory
                   DatasetConfig.from_yaml("configs/dataset/default.yaml").workers > 0]

from lerobot.configs.policies import PreTrainedConfig
from lerobot.envs.configs import EnvConfig
from lerobot.utils.import_utils import register_third_party_plugins
register_third_party_plugins()
print(json.dumps({"files": files, "robots": available_robots(), "winner": res.index,
                  "feasible": [s.feasible for s in res.scores], "success": bool(report.success),
                  "mujoco_gl": os.environ.get("MUJOCO_GL"), "configs": shipped_configs,
                  "policies": "reranked" in PreTrainedConfig.get_known_choices(),
                  "envs": "tabletop" in EnvConfig.get_known_choices()}))
'''


def _tree_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, capture_output=True,
                         check=True).stdout.decode()
    return [f for f in out.split("\0") if f]


@pytest.mark.slow
@pytest.mark.skipif(not (REPO / ".git").exists(), reason="builds the wheel from the git working tree")
def test_the_wheel_runs_a_decision_and_an_episode_from_another_directory(tmp_path):
    src = tmp_path / "src"
    for rel in _tree_files():
        a, b = REPO / rel, src / rel
        if not a.exists() and not a.is_symlink():
            continue  # deleted in the working tree, not yet committed
        b.parent.mkdir(parents=True, exist_ok=True)
        if a.is_symlink():
            b.symlink_to(os.readlink(a))
        else:
            shutil.copy2(a, b)
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(wheels), str(src)], check=True, capture_output=True)
    (wheel,) = wheels.glob("lerobot_policy_reranker-*.whl")

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = Path(subprocess.run([str(venv / "bin" / "python"), "-c",
                                "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True)
    (site / "zz_deps.pth").write_text(f"import site; site.addsitedir({sysconfig.get_paths()['purelib']!r})\n")

    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    (run_dir / "check.py").write_text(SCRIPT)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MUJOCO_GL")}
    p = subprocess.run([str(venv / "bin" / "python"), "check.py"], cwd=run_dir, env=env, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-4000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert all(Path(f).is_relative_to(site) for f in out["files"].values()), out["files"]
    assert out["robots"] == ["panda", "ur5"]
    assert out["feasible"] == [False, True] and out["winner"] == 1  # the out-of-reach candidate is filtered
    assert out["success"]  # the expert's plan, executed in the env, picks the object up
    assert out["mujoco_gl"] == "egl"  # set where the env renders (envs.tabletop), not on import
    assert out["policies"] and out["envs"]  # LeRobot finds the plugin and the env config in the wheel
    assert out["configs"][0] > 0 and out["configs"][1]  # the shipped configs are package data too
