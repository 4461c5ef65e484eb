"""Thresholds of the feasibility filter (one typed config, validated)."""

from __future__ import annotations

from dataclasses import dataclass, field

from reranker.errors import InvalidInputError
from reranker.ik import IKConfig


@dataclass(frozen=True)
class FeasibilityConfig:
    """What counts as feasible.

    The reported collision margin saturates at ``collision_horizon_m``: coal only runs where a
    capsule bound is below it.
    """

    # --- IK (a path stops being solved at its first unreachable keyframe: it is infeasible there, and the
    # configurations after it would mean nothing; its reasons are those found up to that waypoint)
    ik: IKConfig = field(default_factory=lambda: IKConfig(early_exit=True))
    # --- joint limits
    joint_limit_margin_rad: float = 0.02  # closer than this to a limit fails [rad]
    # --- collisions
    # exact distance below this is a collision [m]: above the executor's free-space tracking error (max 4.6 mm,
    # benchmarks/results/expert.md), so a plan that clears it cannot touch the table when executed (with
    # 2 mm, 4 of 2,200 dev candidates passed and touched the table in MuJoCo)
    collision_margin_m: float = 0.005
    collision_horizon_m: float = 0.02  # distances are exact below this, reported as this above [m]
    swept_resolution_m: float = 0.01  # no robot point moves more than this between checked configurations [m]
    # --- singularity
    # Yoshikawa sqrt(det(J J^T)) of the ee frame; on the dev train split, every executed plan that dipped below
    # 0.006 failed, while 4 successful plans lay in [0.006, 0.01) (the former default 0.01 rejected them)
    min_manipulability: float = 0.006
    # --- timing
    max_duration_s: float | None = None  # the timed path must not last longer [s]; None = no cap
    exact_timing: bool = False  # run Ruckig on every candidate (else only where the bounds cannot decide)
    timing_dt_s: float = 0.02  # sample period of the exact timing [s]

    def __post_init__(self) -> None:
        for key in ("joint_limit_margin_rad", "collision_margin_m", "min_manipulability"):
            if getattr(self, key) < 0:
                raise InvalidInputError(f"FeasibilityConfig.{key} must be >= 0; got {getattr(self, key)}")
        for key in ("swept_resolution_m", "timing_dt_s"):
            if not getattr(self, key) > 0:
                raise InvalidInputError(f"FeasibilityConfig.{key} must be positive; got {getattr(self, key)}")
        if self.collision_horizon_m <= self.collision_margin_m:
            raise InvalidInputError(
                f"FeasibilityConfig.collision_horizon_m ({self.collision_horizon_m}) must exceed "
                f"collision_margin_m ({self.collision_margin_m})"
            )
        if self.max_duration_s is not None and not self.max_duration_s > 0:
            raise InvalidInputError("FeasibilityConfig.max_duration_s must be positive or None; got "
                                    f"{self.max_duration_s}")
