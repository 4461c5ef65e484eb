"""The catalogue of named tabletop objects and their attributes.

Every object is a rigid body built from MuJoCo primitives (no meshes), so the scene
compiles fast and collides exactly. Sizes are in metres. ``category`` groups objects
the way instructions refer to them ("the can", "the fruit"); ``colour`` and ``size``
are the attributes referring expressions use to disambiguate.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from reranker.errors import UnknownNameError


class Category(str, Enum):
    BLOCK = "block"
    CAN = "can"
    BOTTLE = "bottle"
    FRUIT = "fruit"
    RECEPTACLE = "receptacle"


class Shape(str, Enum):
    BOX = "box"  # half-sizes (a, b, c)
    CYLINDER = "cylinder"  # (radius, half-height)
    SPHERE = "sphere"  # (radius,)
    BOWL = "bowl"  # (outer radius, wall half-height): a disc floor and a ring of wall boxes
    PLATE = "plate"  # (radius, half-thickness)
    TRAY = "tray"  # (half-length, half-width, wall half-height)


@dataclass(frozen=True)
class ObjectSpec:
    """One catalogue entry: ``name`` is how instructions call it ("7up can")."""

    name: str
    category: Category
    shape: Shape
    size: tuple[float, ...]  # [m], meaning per ``Shape``
    rgba: tuple[float, float, float, float]
    colour: str
    size_word: str  # "small" / "large": attribute for referring expressions
    mass: float  # [kg]
    noun: str  # the bare noun ("can", "block", "apple", "bowl")

    @property
    def graspable(self) -> bool:
        return self.category is not Category.RECEPTACLE

    @property
    def footprint_radius(self) -> float:
        """Radius [m] of a disc that covers the object seen from above (for non-overlap sampling)."""
        if self.shape in (Shape.BOX, Shape.TRAY):
            return float((self.size[0] ** 2 + self.size[1] ** 2) ** 0.5)
        return float(self.size[0])

    @property
    def half_height(self) -> float:
        """Half of the object's height [m] when resting upright: its centre's height above the table."""
        if self.shape is Shape.BOX:
            return self.size[2]
        if self.shape is Shape.CYLINDER:
            return self.size[1]
        if self.shape is Shape.SPHERE:
            return self.size[0]
        if self.shape is Shape.PLATE:
            return self.size[1]
        if self.shape is Shape.BOWL:
            return self.size[1]
        return self.size[2]  # tray

    @property
    def inner_radius(self) -> float:
        """For receptacles: radius [m] of the region an object must end in to count as in/on it."""
        if self.shape is Shape.TRAY:
            return min(self.size[0], self.size[1]) - RECEPTACLE_WALL
        return self.size[0] - RECEPTACLE_WALL


RECEPTACLE_WALL = 0.008  # wall thickness of bowls and trays [m]

_RED = (0.80, 0.10, 0.10, 1.0)
_GREEN = (0.10, 0.65, 0.15, 1.0)
_BLUE = (0.10, 0.25, 0.85, 1.0)
_YELLOW = (0.95, 0.80, 0.10, 1.0)
_ORANGE = (0.98, 0.50, 0.05, 1.0)
_WHITE = (0.92, 0.92, 0.90, 1.0)
_BROWN = (0.45, 0.30, 0.15, 1.0)
_CLEAR = (0.60, 0.80, 0.95, 1.0)

CATALOGUE: tuple[ObjectSpec, ...] = (
    ObjectSpec("red block", Category.BLOCK, Shape.BOX, (0.022, 0.022, 0.022), _RED, "red", "small", 0.08, "block"),
    ObjectSpec("blue block", Category.BLOCK, Shape.BOX, (0.022, 0.022, 0.022), _BLUE, "blue", "small", 0.08, "block"),
    ObjectSpec("green block", Category.BLOCK, Shape.BOX, (0.022, 0.022, 0.022), _GREEN, "green", "small", 0.08,
               "block"),
    ObjectSpec("yellow block", Category.BLOCK, Shape.BOX, (0.028, 0.028, 0.028), _YELLOW, "yellow", "large", 0.12,
               "block"),
    ObjectSpec("7up can", Category.CAN, Shape.CYLINDER, (0.030, 0.055), _GREEN, "green", "small", 0.15, "can"),
    ObjectSpec("coke can", Category.CAN, Shape.CYLINDER, (0.030, 0.055), _RED, "red", "small", 0.15, "can"),
    ObjectSpec("pepsi can", Category.CAN, Shape.CYLINDER, (0.030, 0.055), _BLUE, "blue", "small", 0.15, "can"),
    ObjectSpec("water bottle", Category.BOTTLE, Shape.CYLINDER, (0.030, 0.085), _CLEAR, "clear", "large", 0.18,
               "bottle"),
    ObjectSpec("apple", Category.FRUIT, Shape.SPHERE, (0.032,), _RED, "red", "small", 0.10, "apple"),
    ObjectSpec("orange", Category.FRUIT, Shape.SPHERE, (0.034,), _ORANGE, "orange", "small", 0.10, "orange"),
    ObjectSpec("lime", Category.FRUIT, Shape.SPHERE, (0.026,), _GREEN, "green", "small", 0.06, "lime"),
    ObjectSpec("white bowl", Category.RECEPTACLE, Shape.BOWL, (0.085, 0.025), _WHITE, "white", "large", 0.40, "bowl"),
    ObjectSpec("blue plate", Category.RECEPTACLE, Shape.PLATE, (0.090, 0.006), _BLUE, "blue", "large", 0.40, "plate"),
    ObjectSpec("brown tray", Category.RECEPTACLE, Shape.TRAY, (0.100, 0.080, 0.015), _BROWN, "brown", "large", 0.50,
               "tray"),
)

_BY_NAME = {o.name: o for o in CATALOGUE}


def get_object(name: str) -> ObjectSpec:
    """Return the catalogue entry called ``name``."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise UnknownNameError(f"unknown object '{name}'; catalogue: {sorted(_BY_NAME)}") from None


def body_name(spec: ObjectSpec) -> str:
    """MuJoCo body name of an object ("7up can" -> "obj_7up_can")."""
    return "obj_" + spec.name.replace(" ", "_")
