"""The static scene the robot must not touch: coal geometry fixed in the robot base frame.

Only fixed furniture belongs here (the table, shelves...); the manipulated objects are left
out, since grasping touches them. The default is the table the robot stands on: its top surface
is the plane z = ``top_z`` of the base frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from reranker.errors import InvalidInputError


@dataclass(frozen=True)
class TableConfig:
    """An axis-aligned table box in the base frame [m]."""

    x_range: tuple[float, float] = (-0.3, 1.0)
    y_range: tuple[float, float] = (-0.8, 0.8)
    top_z: float = 0.0
    thickness: float = 0.05

    def __post_init__(self) -> None:
        if not (self.x_range[1] > self.x_range[0] and self.y_range[1] > self.y_range[0] and self.thickness > 0):
            raise InvalidInputError(
                f"TableConfig needs x_range and y_range as (low, high) with low < high and thickness > 0; "
                f"got x_range={self.x_range}, y_range={self.y_range}, thickness={self.thickness}"
            )


@dataclass(frozen=True)
class Obstacle:
    """One fixed obstacle: coal geometry ``geometry`` at ``T_base_obstacle``."""

    name: str
    geometry: coal.CollisionGeometry
    T_base_obstacle: pin.SE3


@dataclass(frozen=True)
class StaticScene:
    """Fixed obstacles in the robot base frame."""

    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)

    @classmethod
    def table(cls, config: TableConfig = TableConfig()) -> StaticScene:
        """The default scene: one table box whose top is the plane z = ``config.top_z``."""
        size = np.array([np.ptp(config.x_range), np.ptp(config.y_range), config.thickness])  # (3,) [m]
        centre = np.array([np.mean(config.x_range), np.mean(config.y_range), config.top_z - 0.5 * config.thickness])
        return cls((Obstacle("table", coal.Box(*size), pin.SE3(np.eye(3), centre)),))

    @classmethod
    def empty(cls) -> StaticScene:
        return cls(())

    def with_obstacle(self, name: str, geometry: coal.CollisionGeometry, T_base_obstacle: pin.SE3) -> StaticScene:
        """A copy with one more fixed obstacle (e.g. a shelf given as a ``coal.Box``)."""
        if name in {o.name for o in self.obstacles}:
            raise InvalidInputError(f"scene already has an obstacle named '{name}'")
        return StaticScene((*self.obstacles, Obstacle(name, geometry, T_base_obstacle)))
