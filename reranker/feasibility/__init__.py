"""Kinematic feasibility of candidate trajectories: IK, joint limits, collisions, singularity, timing."""

from reranker.feasibility.checker import FeasibilityChecker
from reranker.feasibility.config import FeasibilityConfig
from reranker.feasibility.reference import ReferenceChecker, check_one_reference
from reranker.feasibility.report import FeasibilityReport, Margins, PathReport, Reason
from reranker.feasibility.scene import Obstacle, StaticScene, TableConfig

__all__ = [
    "FeasibilityChecker", "FeasibilityConfig", "FeasibilityReport", "Margins", "Obstacle", "PathReport", "Reason",
    "ReferenceChecker", "StaticScene", "TableConfig", "check_one_reference",
]
