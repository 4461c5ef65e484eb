"""Candidate-trajectory reranker for VLA pipelines (PMAP: MTF + TCI).

Import is cheap: heavy submodules (torch, MuJoCo, Pinocchio) load on first use.
"""

import os

# Headless MuJoCo rendering on the CPU (Mesa's software EGL). MuJoCo reads this when it is first
# imported, so every package of the project sets it before any of its modules imports mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")

from reranker.decision import Reranker, SelectConfig, SelectionResult, select  # noqa: E402
from reranker.trajectory import EETrajectory, validate_trajectory  # noqa: E402

__all__ = ["EETrajectory", "Reranker", "SelectConfig", "SelectionResult", "select", "validate_trajectory"]
__version__ = "0.1.0"
