"""Candidate-trajectory reranker for VLA pipelines (PMAP: MTF + TCI).

Import is cheap: heavy submodules (torch, MuJoCo, Pinocchio) load on first use.
"""

from reranker.trajectory import EETrajectory, validate_trajectory

__all__ = ["EETrajectory", "validate_trajectory"]
__version__ = "0.1.0"
