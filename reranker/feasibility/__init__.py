"""Kinematic feasibility of candidate trajectories: IK, joint limits, collisions, singularity, timing."""

from reranker.feasibility.checker import FeasibilityChecker
from reranker.feasibility.config import FeasibilityConfig
from reranker.feasibility.reference import check_one_reference
from reranker.feasibility.report import FeasibilityReport, Margins, Reason
from reranker.feasibility.scene import Obstacle, StaticScene, TableConfig

__all__ = [
    "FeasibilityChecker", "FeasibilityConfig", "FeasibilityReport", "Margins", "Obstacle", "Reason",
    "StaticScene", "TableConfig", "check_one_reference",
]
