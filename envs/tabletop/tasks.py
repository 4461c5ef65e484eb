"""Task families: instruction generators (templates + referring expressions) and success predicates.

Four families, each a small factory registered by name in ``FAMILIES``:

- ``pick_place``: pick X and place it in/on receptacle Y. Success: X rests inside Y's inner
  footprint, below Y's rim plus X's height, not touching the fingers.
- ``move_near``: move X near Y. Success: X moved at least ``MOVED`` and ends with a gap of at most
  ``NEAR_GAP`` = 0.06 m between the footprints of X and Y (discs seen from above), released, on the
  table (not on top of Y).
- ``pick_up``: pick X up. Success: X is at least ``LIFT_HEIGHT`` = 0.08 m above its start and
  held between both fingers.
- ``push``: push X left/right/forward/back. Success: X's displacement along the direction is at
  least ``PUSH_DISTANCE`` = 0.06 m, its sideways drift at most half of that, and X never left the table.

For every family, moving any object other than X (and, for ``pick_place``, moving Y more than
``RECEPTACLE_MOVED``) fails with ``WRONG_OBJECT_MOVED``, and any contact of the robot with the
table fails with ``COLLISION``.

Directions are in the robot base frame: "left" is +y, "right" is -y, "forward" (away from the
robot) is +x, "back" (towards the robot) is -x.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from envs.tabletop.catalogue import Category, ObjectSpec, Shape
from reranker.errors import UnknownNameError

MOVED = 0.03  # [m] displacement above which an object counts as moved
RECEPTACLE_MOVED = 0.05  # [m]
NEAR_GAP = 0.06  # [m] max gap between footprints for "near"
LIFT_HEIGHT = 0.08  # [m]
PUSH_DISTANCE = 0.06  # [m]
ON_TABLE_RISE = 0.02  # [m] max rise of a pushed object's centre
AT_REST_SPEED = 0.05  # [m/s]

DIRECTIONS = {"left": (0.0, 1.0), "right": (0.0, -1.0), "forward": (1.0, 0.0), "back": (-1.0, 0.0)}
DIRECTION_WORDS = {"left": "to the left", "right": "to the right", "forward": "forward", "back": "back towards you"}


class FailureReason(str, Enum):
    NONE = "none"
    COLLISION = "collision"
    WRONG_OBJECT_MOVED = "wrong_object_moved"
    OBJECT_DROPPED = "object_dropped"
    NO_GRASP = "no_grasp"
    TARGET_MISSED = "target_missed"
    TIMEOUT = "timeout"


@dataclass(frozen=True)
class Template:
    """An instruction template; ``group`` lets a split hold some templates out ("A" seen, "B" held out). "C" holds
    more paraphrases for training data only (``DatasetConfig.train_template_groups``), written without the
    held-out group's verbs and phrasings; the env's default groups ("A", "B") leave them out."""

    template_id: str
    text: str
    group: str


TEMPLATES: dict[str, tuple[Template, ...]] = {
    "pick_place": (
        Template("pick_place/0", "put the {obj} {prep} the {dest}", "A"),
        Template("pick_place/1", "place the {obj} {prep} the {dest}", "A"),
        Template("pick_place/2", "pick up the {obj} and put it {prep} the {dest}", "A"),
        Template("pick_place/3", "move the {obj} {prep} the {dest}", "A"),
        Template("pick_place/4", "drop the {obj} {prep} the {dest}", "B"),
        Template("pick_place/5", "take the {obj} and set it {prep} the {dest}", "B"),
        Template("pick_place/6", "transfer the {obj} {prep} the {dest}", "C"),
        Template("pick_place/7", "grab the {obj} and place it {prep} the {dest}", "C"),
        Template("pick_place/8", "carry the {obj} over and leave it {prep} the {dest}", "C"),
        Template("pick_place/9", "the {obj} goes {prep} the {dest}", "C"),
    ),
    "move_near": (
        Template("move_near/0", "move the {obj} near the {ref}", "A"),
        Template("move_near/1", "put the {obj} next to the {ref}", "A"),
        Template("move_near/2", "bring the {obj} close to the {ref}", "A"),
        Template("move_near/3", "place the {obj} beside the {ref}", "B"),
        Template("move_near/4", "set the {obj} down by the {ref}", "B"),
        Template("move_near/5", "move the {obj} toward the {ref}", "C"),
        Template("move_near/6", "bring the {obj} over to the {ref}", "C"),
        Template("move_near/7", "get the {obj} close to the {ref}", "C"),
        Template("move_near/8", "position the {obj} near the {ref}", "C"),
    ),
    "pick_up": (
        Template("pick_up/0", "pick up the {obj}", "A"),
        Template("pick_up/1", "lift the {obj}", "A"),
        Template("pick_up/2", "grab the {obj} and hold it up", "A"),
        Template("pick_up/3", "raise the {obj} off the table", "B"),
        Template("pick_up/4", "pick the {obj} up and keep holding it", "B"),
        Template("pick_up/5", "pick up the {obj} and hold it in the air", "C"),
        Template("pick_up/6", "lift the {obj} up high", "C"),
        Template("pick_up/7", "get hold of the {obj} and lift it", "C"),
        Template("pick_up/8", "get the {obj} up into the air", "C"),
    ),
    "push": (
        Template("push/0", "push the {obj} {dir}", "A"),
        Template("push/1", "slide the {obj} {dir}", "A"),
        Template("push/2", "nudge the {obj} {dir}", "A"),
        Template("push/3", "shove the {obj} {dir}", "B"),
        Template("push/4", "without lifting it, push the {obj} {dir}", "B"),
        Template("push/5", "give the {obj} a push {dir}", "C"),
        Template("push/6", "slide the {obj} {dir} a little", "C"),
        Template("push/7", "move the {obj} {dir} with a push", "C"),
        Template("push/8", "gently push the {obj} {dir}", "C"),
    ),
}


@dataclass(frozen=True)
class Task:
    """One episode's task. ``target`` and ``reference`` index into the scene's object list.

    ``expressions``: how the instruction refers to the target and (if any) the reference, each one of
    ``EXPRESSION_KINDS``; ``noun``, ``name`` and ``size`` pick an object by what it is, ``landmark`` and
    ``side`` by where it is (``refers_by_identity``)."""

    family: str
    target: int
    reference: int | None
    direction: str | None
    instruction: str
    template_id: str
    template_group: str
    expressions: tuple[str, ...] = ()

    @property
    def refers_by_identity(self) -> bool:
        """True when every object of the instruction is named by what it is, not by where it is: then the
        instruction keeps its meaning if objects trade places (the image twins of ``reranker.dataset``)."""
        return bool(self.expressions) and all(k in IDENTITY_EXPRESSIONS for k in self.expressions)


EXPRESSION_KINDS = ("noun", "name", "size", "landmark", "side")
IDENTITY_EXPRESSIONS = ("noun", "name", "size")


@dataclass
class SceneObject:
    spec: ObjectSpec
    init_pos: np.ndarray  # (3,) [m] in the base frame
    init_yaw: float  # [rad]


@dataclass
class EpisodeTracker:
    """Events accumulated while the episode runs, used by the success predicates."""

    robot_table_contact: bool = False
    target_ever_held: bool = False
    target_dropped: bool = False  # held, then lost while the gripper command stayed closed
    target_max_rise: float = 0.0  # [m]
    _held_prev: bool = False
    extras: dict = field(default_factory=dict)

    def update(self, *, robot_table_contact: bool, target_held: bool, gripper_cmd: float, target_rise: float):
        self.robot_table_contact |= robot_table_contact
        self.target_ever_held |= target_held
        if self._held_prev and not target_held and gripper_cmd > 0.5:
            self.target_dropped = True
        self._held_prev = target_held
        self.target_max_rise = max(self.target_max_rise, target_rise)


@dataclass(frozen=True)
class SceneState:
    """What the predicates read from the simulator at one instant."""

    positions: np.ndarray  # (K, 3) [m] object centres
    speeds: np.ndarray  # (K,) [m/s]
    target_held: bool  # the target touches both fingers and is off the table
    target_touch_fingers: bool


def _noun_phrase(objects: list[SceneObject], i: int, rng: np.random.Generator) -> tuple[str, str]:
    """A referring expression that singles out object ``i`` among ``objects``, and its kind.

    The bare noun when it is unique in the scene ("the bowl", ``noun``); otherwise one of the expressions
    that are unambiguous here: the full name ("the coke can", ``name``), size + noun ("the large block",
    ``size``), a relation to the nearest distinct landmark ("the can next to the bowl", ``landmark``), or a
    side ("the block on the left", ``side``).
    """
    me = objects[i]
    same = [k for k, o in enumerate(objects) if o.spec.noun == me.spec.noun]
    if len(same) == 1:
        return (me.spec.noun, "noun") if rng.random() < 0.7 else (me.spec.name, "name")
    options = [(me.spec.name, "name")]
    if sum(objects[k].spec.size_word == me.spec.size_word for k in same) == 1:
        options.append((f"{me.spec.size_word} {me.spec.noun}", "size"))
    landmarks = [k for k, o in enumerate(objects) if o.spec.noun != me.spec.noun
                 and sum(p.spec.noun == o.spec.noun for p in objects) == 1]
    if landmarks:
        d = {k: np.linalg.norm(objects[k].init_pos[:2] - me.init_pos[:2]) for k in landmarks}
        lm = min(d, key=d.get)
        closest_same = min(same, key=lambda k: np.linalg.norm(objects[k].init_pos[:2] - objects[lm].init_pos[:2]))
        others = [np.linalg.norm(objects[k].init_pos[:2] - objects[lm].init_pos[:2]) for k in same if k != i]
        if closest_same == i and min(others) - d[lm] > 0.06:
            options.append((f"{me.spec.noun} next to the {objects[lm].spec.noun}", "landmark"))
    ys = sorted((objects[k].init_pos[1], k) for k in same)
    if ys[-1][1] == i and ys[-1][0] - ys[-2][0] > 0.08:
        options.append((f"{me.spec.noun} on the left", "side"))
    if ys[0][1] == i and ys[1][0] - ys[0][0] > 0.08:
        options.append((f"{me.spec.noun} on the right", "side"))
    return options[int(rng.integers(len(options)))]


PUSH_REACH = 0.12  # [m] how far a pushed object's centre may travel when checking the bounds
PUSH_BOUNDS_X = (0.38, 0.72)  # [m] the pushed object must stay in this region
PUSH_BOUNDS_Y = (-0.32, 0.32)  # [m]


def _inside_push_bounds(xy: np.ndarray) -> bool:
    return PUSH_BOUNDS_X[0] <= xy[0] <= PUSH_BOUNDS_X[1] and PUSH_BOUNDS_Y[0] <= xy[1] <= PUSH_BOUNDS_Y[1]


HAND_HALF_WIDTH = 0.11  # [m] the Panda hand spans about 0.2 m along its finger axis, plus margin


def _segment_distance(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance [m] from point ``c`` to the segment ``a``-``b`` (2-D)."""
    ab = b - a
    s = np.clip((c - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(c - (a + s * ab)))


def _push_corridor_clear(objects: list[SceneObject], k: int, u: np.ndarray) -> bool:
    """No other object within the hand's sweep from behind object ``k`` to the end of the push."""
    p = objects[k].init_pos[:2]
    r = objects[k].spec.footprint_radius
    a, b = p - u * (r + 0.06), p + u * (PUSH_REACH + r)
    return all(_segment_distance(o.init_pos[:2], a, b) > HAND_HALF_WIDTH + o.spec.footprint_radius
               for j, o in enumerate(objects) if j != k)


def _gap(a: SceneObject, pa: np.ndarray, b: SceneObject, pb: np.ndarray) -> float:
    """Gap [m] between the footprint discs of objects ``a`` at ``pa`` and ``b`` at ``pb``."""
    return float(np.linalg.norm(pa[:2] - pb[:2]) - a.spec.footprint_radius - b.spec.footprint_radius)


def _prep(dest: ObjectSpec) -> str:
    return "on" if dest.shape is Shape.PLATE else "in"


def task_options(family: str, objects: list[SceneObject]) -> list[tuple[int, int | None, str | None]]:
    """Every ``(target, reference, direction)`` that ``family`` can be instantiated with in this scene."""
    if family not in TEMPLATES:
        raise UnknownNameError(f"unknown task family '{family}'; valid: {sorted(TEMPLATES)}")
    graspable = [k for k, o in enumerate(objects) if o.spec.graspable]
    receptacles = [k for k, o in enumerate(objects) if o.spec.category is Category.RECEPTACLE]
    pushable = [k for k, o in enumerate(objects) if o.spec.category in (Category.BLOCK, Category.CAN)]
    if family == "pick_place":
        return [(a, b, None) for a in graspable for b in receptacles]
    if family == "move_near":
        return [(a, b, None) for a in graspable for b in range(len(objects)) if a != b
                and _gap(objects[a], objects[a].init_pos, objects[b], objects[b].init_pos) > NEAR_GAP + 0.08]
    if family == "pick_up":
        return [(k, None, None) for k in graspable]
    # push: only directions that keep the pushed object inside the workspace (a push towards the robot
    # from the front edge would drive the hand into the base).
    return [(k, None, d) for k in pushable for d in sorted(DIRECTIONS)
            if _inside_push_bounds(objects[k].init_pos[:2] + PUSH_REACH * np.array(DIRECTIONS[d]))
            and _push_corridor_clear(objects, k, np.array(DIRECTIONS[d]))]


def make_task(family: str, objects: list[SceneObject], rng: np.random.Generator,
              template_groups: tuple[str, ...] = ("A", "B")) -> Task | None:
    """Draw a task of ``family`` for this scene, or ``None`` if the scene cannot host one."""
    options = task_options(family, objects)
    if not options:
        return None
    if family == "pick_place":  # two independent draws (the generator stream of the shipped datasets)
        graspable = sorted({a for a, _, _ in options})
        receptacles = sorted({b for _, b, _ in options})
        target, reference = int(rng.choice(graspable)), int(rng.choice(receptacles))
        option = (target, reference, None)
    elif family == "pick_up":
        option = (int(rng.choice([a for a, _, _ in options])), None, None)
    else:
        option = options[int(rng.integers(len(options)))]
    return realise_task(family, option, objects, rng, template_groups)


def realise_task(family: str, option: tuple[int, int | None, str | None], objects: list[SceneObject],
                 rng: np.random.Generator, template_groups: tuple[str, ...] = ("A", "B")) -> Task:
    """The ``Task`` of ``family`` on ``option`` = (target, reference, direction), with a template drawn
    from ``template_groups`` and referring expressions drawn with ``rng``."""
    target, reference, direction = option
    templates = [t for t in TEMPLATES[family] if t.group in template_groups]
    if not templates:
        groups = sorted({t.group for t in TEMPLATES[family]})
        raise UnknownNameError(f"no template of '{family}' in groups {template_groups}; groups are {groups}")
    tpl = templates[int(rng.integers(len(templates)))]
    words, kinds = {}, []
    words["obj"], kind = _noun_phrase(objects, target, rng)
    kinds.append(kind)
    if reference is not None:
        key = "dest" if family == "pick_place" else "ref"
        words[key], kind = _noun_phrase(objects, reference, rng)
        kinds.append(kind)
        words["prep"] = _prep(objects[reference].spec)
    if direction is not None:
        words["dir"] = DIRECTION_WORDS[direction]
    return Task(family, target, reference, direction, tpl.text.format(**words), tpl.template_id, tpl.group,
                tuple(kinds))


def swap_partners(objects: list[SceneObject], k: int) -> list[int]:
    """The objects that object ``k`` can trade places with in an image twin: the other objects of its
    category (another can for a can, another fruit for a fruit, any other receptacle for a receptacle)."""
    cat = objects[k].spec.category
    return [j for j, o in enumerate(objects) if j != k and o.spec.category is cat]


def all_tasks(objects: list[SceneObject], rng: np.random.Generator,
              template_groups: tuple[str, ...] = ("A", "B")) -> list[Task]:
    """One realised task for every (family, target, reference, direction) this scene can host, in a
    fixed order (families as in ``FAMILIES``, then options): the instructions that hindsight
    relabelling evaluates on an executed candidate."""
    return [realise_task(f, o, objects, rng, template_groups) for f in TEMPLATES for o in task_options(f, objects)]


def evaluate(task: Task, objects: list[SceneObject], state: SceneState, tracker: EpisodeTracker,
             *, timed_out: bool = False) -> tuple[bool, FailureReason]:
    """Success predicate of ``task`` on ``state``; on failure, the most specific reason."""
    disp = state.positions - np.stack([o.init_pos for o in objects])  # (K, 3)
    moved = np.linalg.norm(disp, axis=1) > MOVED
    X = task.target
    others = [k for k in range(len(objects)) if k != X and k != task.reference]
    if tracker.robot_table_contact:
        return False, FailureReason.COLLISION
    if any(moved[k] for k in others) or (
        task.reference is not None and np.linalg.norm(disp[task.reference]) > RECEPTACLE_MOVED
    ):
        return False, FailureReason.WRONG_OBJECT_MOVED
    ok = _achieved(task, objects, state, tracker, disp, moved)
    if ok:
        return True, FailureReason.NONE
    if task.family != "push":
        if tracker.target_dropped:
            return False, FailureReason.OBJECT_DROPPED
        if not tracker.target_ever_held:
            return False, FailureReason.NO_GRASP
    return False, FailureReason.TIMEOUT if timed_out and not moved[X] else FailureReason.TARGET_MISSED


def _achieved(task, objects, state, tracker, disp, moved) -> bool:
    X = task.target
    pX = state.positions[X]
    if task.family == "pick_up":
        return bool(disp[X, 2] >= LIFT_HEIGHT and state.target_held)
    if task.family == "push":
        u = np.array(DIRECTIONS[task.direction])
        along = float(disp[X, :2] @ u)
        side = abs(float(disp[X, 0] * u[1] - disp[X, 1] * u[0]))
        return along >= PUSH_DISTANCE and side <= 0.5 * along and tracker.target_max_rise <= ON_TABLE_RISE \
            and not tracker.target_ever_held
    released = not state.target_touch_fingers and state.speeds[X] < AT_REST_SPEED
    if task.family == "move_near":
        gap = _gap(objects[X], pX, objects[task.reference], state.positions[task.reference])
        return bool(moved[X] and gap <= NEAR_GAP and released and pX[2] < objects[X].init_pos[2] + 0.02)
    # pick_place
    Y = objects[task.reference].spec
    pY = state.positions[task.reference]
    inside = np.linalg.norm(pX[:2] - pY[:2]) <= Y.inner_radius
    if Y.shape is Shape.TRAY:  # axis-aligned in the receptacle's frame: approximate with its yaw at start
        c, s = np.cos(-objects[task.reference].init_yaw), np.sin(-objects[task.reference].init_yaw)
        dx, dy = pX[0] - pY[0], pX[1] - pY[1]
        lx, ly = c * dx - s * dy, s * dx + c * dy
        inside = abs(lx) <= Y.size[0] - 0.008 and abs(ly) <= Y.size[1] - 0.008
    low_enough = pX[2] <= pY[2] + Y.half_height + 2 * objects[X].spec.half_height + 0.01
    return bool(inside and low_enough and released)


FAMILIES = tuple(TEMPLATES)
