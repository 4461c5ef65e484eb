"""Candidate-trajectory reranker for VLA pipelines (PMAP: MTF + TCI).

Import is cheap: heavy submodules (torch, MuJoCo, Pinocchio) load on first use. Importing it changes
nothing in the process environment (MuJoCo's rendering backend: ``envs.tabletop``).
"""

from reranker.decision import Reranker, SelectConfig, SelectionResult, select
from reranker.trajectory import EETrajectory, validate_trajectory

__all__ = ["EETrajectory", "Reranker", "SelectConfig", "SelectionResult", "select", "validate_trajectory"]
__version__ = "0.1.0"
