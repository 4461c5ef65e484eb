"""The fuzz cases of the input classes: malformed ``select`` and checker inputs, valid decisions, configs, env.

Every case starts from a valid input (a real scene: its egocentric image, instruction, the arm's joint
positions and VLA-sampler candidates) and applies one mutation drawn with an explicit generator. Each
mutation states whether its result is still valid (a ``img[::-1]`` image, ``Candidate`` objects, torch
tensors with grad, nested lists: accepted) or not (everything else: a typed error is required).
File-based classes (checkpoints, calibration, encoder folders, worker faults, dataset resume) live in
``reranker.robustness.faults``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from policies.candidates import Candidate, Observation
from reranker.decision import SelectConfig, SelectionResult
from reranker.robustness.harness import Case
from reranker.trajectory import MAX_BATCH_WAYPOINTS, MAX_CANDIDATES, MAX_WAYPOINTS, EETrajectory, resample


@dataclass
class Scene:
    image: np.ndarray  # (H, W, 3) uint8
    text: str
    q0: np.ndarray  # (7,) [rad]
    cands: list[np.ndarray]  # N (T, 8)


def make_scene(seed: int, n: int = 8) -> Scene:
    """A real pick-place scene and ``n`` VLA-sampler candidates (generator seeded by ``seed``)."""
    # the simulation (gymnasium, MuJoCo) is imported when a scene is made: the input cases need none
    import gymnasium as gym

    import envs  # noqa: F401 - registers the ids
    from policies.vla_sampler import VLALikeSampler

    env = gym.make("TabletopPanda-v0")
    obs, info = env.reset(seed=seed)
    u = env.unwrapped
    cands = VLALikeSampler().sample(Observation.from_env(u, obs["pixels"]), n, np.random.default_rng(seed))
    scene = Scene(obs["pixels"], info["task"], u.joint_positions(), [c.trajectory for c in cands])
    env.close()
    return scene


# --- mutations: (name, valid, f(rng, scene) -> (image, text, candidates, q_start)) -----------------------

def _torch(x, grad=False):
    import torch  # imported on use: the other cases need no torch

    return torch.tensor(np.asarray(x), requires_grad=grad) if grad else torch.from_numpy(np.ascontiguousarray(x))


def _cand_at(rng, s: Scene, edit: Callable[[np.ndarray, int, int], np.ndarray]):
    """The scene's candidates with one of them edited at a random waypoint ``t`` (``edit(x, t, j)``)."""
    cands = [c.copy() for c in s.cands]
    k = int(rng.integers(len(cands)))
    t = int(rng.integers(len(cands[k])))
    j = int(rng.integers(8))
    cands[k] = edit(cands[k], t, j)
    return cands


def _set(x, t, j, v):
    x = x.copy()
    x[t, j] = v
    return x


def _quat_scale(x, t, f):
    x = x.copy()
    x[t, 3:7] *= f
    return x


class _NoTrajectory:
    def __len__(self):
        return 8


IMAGE = [
    ("image: float32 in [0, 255]", False, lambda r, s: s.image.astype(np.float32)),
    ("image: float in [0, 1]", False, lambda r, s: s.image / 255.0),
    ("image: int64", False, lambda r, s: s.image.astype(np.int64)),
    ("image: bool", False, lambda r, s: s.image > 127),
    ("image: grayscale (H, W)", False, lambda r, s: s.image[..., 0]),
    ("image: RGBA", False, lambda r, s: np.concatenate([s.image, s.image[..., :1]], -1)),
    ("image: CHW", False, lambda r, s: np.ascontiguousarray(s.image.transpose(2, 0, 1))),
    ("image: 4 x 4", False, lambda r, s: s.image[:4, :4]),
    ("image: empty", False, lambda r, s: s.image[:0]),
    ("image: 4097 pixels wide", False, lambda r, s: np.zeros((16, 4097, 3), np.uint8)),
    ("image: None", False, lambda r, s: None),
    ("image: nested list", False, lambda r, s: s.image[:8, :8].tolist()),
    ("image: str", False, lambda r, s: "image.png"),
    ("image: negative strides img[::-1]", True, lambda r, s: s.image[::-1]),
    ("image: flipped columns", True, lambda r, s: s.image[:, ::-1]),
    ("image: strided crop", True, lambda r, s: s.image[::2, ::2]),
    ("image: torch uint8 HWC", True, lambda r, s: _torch(s.image)),
]
TEXT = [
    ("text: None", False, lambda r, s: None),
    ("text: bytes", False, lambda r, s: s.text.encode()),
    ("text: int", False, lambda r, s: 3),
    ("text: list of str", False, lambda r, s: [s.text]),
    ("text: empty", False, lambda r, s: ""),
    ("text: spaces", False, lambda r, s: "   \t\n"),
    ("text: control characters only", False, lambda r, s: "\x00\x01\x07\x1b"),
    ("text: zero-width characters only", False, lambda r, s: "\u200b\u200c\u200d\ufeff"),
    ("text: lone surrogate", False, lambda r, s: "pick up \ud800 the can"),
    ("text: 1001 characters", False, lambda r, s: "x" * 1001),
    ("text: accents and emoji", True, lambda r, s: "pick up the café can 🥤"),
    ("text: random printable", True,
     lambda r, s: "".join(chr(int(c)) for c in r.integers(33, 127, int(r.integers(1, 200))))),
    ("text: right-to-left script", True, lambda r, s: "\u05d4\u05e8\u05dd \u05d0\u05ea \u05d4\u05e4\u05d7\u05d9\u05ea"),
]
CANDIDATES = [
    ("candidates: empty list", False, lambda r, s: []),
    (f"candidates: N = {MAX_CANDIDATES + 1}", False, lambda r, s: [s.cands[0][:2]] * (MAX_CANDIDATES + 1)),
    (f"candidates: N x T > {MAX_BATCH_WAYPOINTS}", False,
     lambda r, s: [np.repeat(s.cands[0][:1], MAX_WAYPOINTS, 0)] * (MAX_BATCH_WAYPOINTS // MAX_WAYPOINTS + 1)),
    ("candidates: T = 1", False, lambda r, s: [c[:1] for c in s.cands]),
    (f"candidates: T = {MAX_WAYPOINTS + 1}", False, lambda r, s: [np.repeat(s.cands[0][:1], MAX_WAYPOINTS + 1, 0)]),
    ("candidates: (T, 7)", False, lambda r, s: [c[:, :7] for c in s.cands]),
    ("candidates: (T, 9)", False, lambda r, s: [np.c_[c, c[:, :1]] for c in s.cands]),
    ("candidates: 1-D", False, lambda r, s: [c.ravel() for c in s.cands]),
    ("candidates: (1, N, T, 8)", False, lambda r, s: np.stack(s.cands)[None] if _same_T(s) else np.zeros((1, 2, 4, 8))),
    ("candidates: NaN", False, lambda r, s: _cand_at(r, s, lambda x, t, j: _set(x, t, j, float("nan")))),
    ("candidates: inf", False, lambda r, s: _cand_at(r, s, lambda x, t, j: _set(x, t, j, float("inf")))),
    ("candidates: complex", False, lambda r, s: _cand_at(r, s, lambda x, t, j: x + 0j)),
    ("candidates: complex, imaginary part", False, lambda r, s: _cand_at(r, s, lambda x, t, j: _set(x + 0j, t, j, 1j))),
    ("candidates: strings", False, lambda r, s: _cand_at(r, s, lambda x, t, j: x.astype(str))),
    ("candidates: numeric strings (lists)", False,
     lambda r, s: [[[str(v) for v in row] for row in c] for c in s.cands]),
    ("candidates: object array with None", False,
     lambda r, s: _cand_at(r, s, lambda x, t, j: _set(x.astype(object), t, j, None))),
    ("candidates: bool", False, lambda r, s: _cand_at(r, s, lambda x, t, j: x > 0)),
    ("candidates: dict", False, lambda r, s: {"trajectory": s.cands[0]}),
    ("candidates: None", False, lambda r, s: None),
    ("candidates: str", False, lambda r, s: "candidates.npy"),
    ("candidates: one trajectory (T, 8), not a batch", False, lambda r, s: _one_candidate_object(s)),
    ("candidates: an object that is not a trajectory", False, lambda r, s: [_NoTrajectory()]),
    ("candidates: quaternion norm 1.01", False, lambda r, s: _cand_at(r, s, lambda x, t, j: _quat_scale(x, t, 1.01))),
    ("candidates: zero quaternion", False, lambda r, s: _cand_at(r, s, lambda x, t, j: _quat_scale(x, t, 0.0))),
    ("candidates: gripper -0.1", False, lambda r, s: _cand_at(r, s, lambda x, t, j: _set(x, t, 7, -0.1))),
    ("candidates: gripper 1.5", False, lambda r, s: _cand_at(r, s, lambda x, t, j: _set(x, t, 7, 1.5))),
    ("candidates: position 1e300 m", False, lambda r, s: _cand_at(r, s, lambda x, t, j: _set(x, t, j % 3, 1e300))),
    ("candidates: millimetres", False, lambda r, s: [np.c_[c[:, :3] * 1000, c[:, 3:]] for c in s.cands]),
    ("candidates: ragged nesting", False, lambda r, s: [[[0.0] * 8, [0.0] * 3]]),
    ("candidates: generator", False, lambda r, s: (c for c in s.cands)),
    ("candidates: Candidate objects", True, lambda r, s: _candidate_objects(s)),
    ("candidates: EETrajectory objects", True, lambda r, s: _ee_trajectories(s)),
    ("candidates: torch, requires_grad", True, lambda r, s: [_torch(c, grad=True) for c in s.cands]),
    ("candidates: nested Python lists", True, lambda r, s: [c.tolist() for c in s.cands]),
    ("candidates: float32", True, lambda r, s: [c.astype(np.float32) for c in s.cands]),
    ("candidates: mixed lengths", True, lambda r, s: [c[: max(2, len(c) - k)] for k, c in enumerate(s.cands)]),
    ("candidates: shifted 0.5 m (infeasible, a hint)", True,
     lambda r, s: [np.c_[c[:, :3] + 0.5, c[:, 3:]] for c in s.cands]),
]
Q_START = [
    ("q_start: missing", False, lambda r, s: None),
    ("q_start: 'home'", False, lambda r, s: "home"),
    ("q_start: dict", False, lambda r, s: {"panda_joint1": 0.0}),
    ("q_start: complex", False, lambda r, s: s.q0 + 1j),
    ("q_start: 6 values", False, lambda r, s: s.q0[:6]),
    ("q_start: 8 values", False, lambda r, s: np.r_[s.q0, 0.0]),
    ("q_start: NaN", False, lambda r, s: np.r_[s.q0[:6], np.nan]),
    ("q_start: inf", False, lambda r, s: np.r_[np.inf, s.q0[1:]]),
    ("q_start: bool", False, lambda r, s: s.q0 > 0),
    ("q_start: numeric strings", False, lambda r, s: [str(v) for v in s.q0]),
    ("q_start: list of floats", True, lambda r, s: s.q0.tolist()),
    ("q_start: float32", True, lambda r, s: s.q0.astype(np.float32)),
    ("q_start: torch", True, lambda r, s: _torch(s.q0)),
    ("q_start: near the start, inside the limits", True, lambda r, s: s.q0 + r.uniform(-0.02, 0.02, 7)),
]
# q_start outside the joint limits: refused by Robot.validate_q_start
Q_START_LIMITS = [
    ("q_start: 1e4 rad", False, lambda r, s: np.full(7, 1e4)),
    ("q_start: degrees", False, lambda r, s: np.degrees(s.q0)),
    ("q_start: 0.2 rad past a limit", False, lambda r, s: np.r_[2.8973 + 0.2, s.q0[1:]]),
]


def _same_T(s: Scene) -> bool:
    return len({len(c) for c in s.cands}) == 1


def _candidate_objects(s: Scene):
    return [Candidate(c, "correct") for c in s.cands]


def _one_candidate_object(s: Scene):
    return Candidate(s.cands[0], "correct")


def _ee_trajectories(s: Scene):
    return [EETrajectory(c) for c in s.cands]


def check_decision(res) -> str | None:
    """What is wrong with a returned decision, or None: totals add up, probabilities in [0, 1], an
    executable winner (feasible, a plan within the limits), a short repr."""
    if not isinstance(res, SelectionResult):
        return f"returned {type(res).__name__}, not a SelectionResult"
    for s in res.scores:
        if not 0.0 <= s.p_aligned <= 1.0 or not math.isfinite(s.p_aligned):
            return f"candidate {s.index}: p_aligned {s.p_aligned}"
        if s.feasible and not math.isclose(s.total, sum(s.terms.values()), rel_tol=1e-9, abs_tol=1e-9):
            return f"candidate {s.index}: total {s.total} != sum(terms) {sum(s.terms.values())}"
    if not res.abstained:
        w = res.scores[res.index]
        if not w.feasible or res.trajectory is None or res.plan is None or not res.plan.limits_ok:
            return f"winner {res.index} is not executable (feasible {w.feasible}, plan {res.plan is not None})"
    if len(repr(res)) > 1000:
        return f"repr is {len(repr(res))} characters long"
    return None


def select_cases(rr, scene: Scene, rng: np.random.Generator, n: int, *, limits: bool = True) -> list[Case]:
    """``n`` cases of ``rr.select``: one mutation each (every mutation at least once when ``n`` allows)."""
    table = [("image", m) for m in IMAGE] + [("text", m) for m in TEXT] + [("candidates", m) for m in CANDIDATES] \
        + [("q_start", m) for m in Q_START + (Q_START_LIMITS if limits else [])]
    order = list(range(len(table))) * (n // len(table)) + list(rng.permutation(len(table))[: n % len(table)])
    cases = []
    for i in order:
        slot, (name, valid, f) = table[i]
        sub = np.random.default_rng([int(rng.integers(2**31)), i])
        args = {"image": scene.image, "text": scene.text, "candidates": scene.cands, "q_start": scene.q0}
        args[slot] = f(sub, scene)

        def call(a=args):
            return rr.select(a["image"], a["text"], a["candidates"], q_start=a["q_start"])

        cases.append(Case("select inputs", name, call, valid, check_decision if valid else None))
    return cases


def checker_cases(checker, scene: Scene, rng: np.random.Generator, n: int) -> list[Case]:
    """``n`` cases of ``FeasibilityChecker.check`` with the candidate and q_start mutations."""
    table = [("candidates", m) for m in CANDIDATES] + [("q_start", m) for m in Q_START if m[0] != "q_start: missing"]
    order = list(range(len(table))) * (n // len(table)) + list(rng.permutation(len(table))[: n % len(table)])
    cases = []
    for i in order:
        slot, (name, valid, f) = table[i]
        sub = np.random.default_rng([int(rng.integers(2**31)), i])
        args = {"candidates": scene.cands, "q_start": scene.q0}
        args[slot] = f(sub, scene)

        def call(a=args):
            return checker.check(a["candidates"], a["q_start"])

        def check(reports, a=args):
            return None if isinstance(reports, list) and reports else f"returned {reports!r}"

        cases.append(Case("checker inputs", name, call, valid, check if valid else None))
    return cases


def decision_cases(rr, scenes: list[Scene], rng: np.random.Generator, n: int) -> list[Case]:
    """``n`` valid decisions: random subsets of each scene's candidates (N in 1..len), resampled to a
    random T in [2, 128], from the scene's start configuration."""
    cases = []
    for i in range(n):
        s = scenes[i % len(scenes)]
        k = int(rng.integers(1, len(s.cands) + 1))
        T = int(rng.integers(2, 129))
        picks = rng.choice(len(s.cands), size=k, replace=False)
        cands = [resample(s.cands[j], T) for j in picks]

        def call(s=s, cands=cands):
            return rr.select(s.image, s.text, cands, q_start=s.q0)

        cases.append(Case("valid decisions", f"N={k} T={T}", call, True, check_decision))
    return cases


CONFIG_BAD = [
    {"threshold": float("nan")}, {"threshold": "0.5"}, {"threshold": 1.5}, {"threshold": -0.1},
    {"temperature": 0.0}, {"temperature": -1.0}, {"temperature": float("inf")}, {"temperature": float("nan")},
    {"temperature": "3.7"}, {"tie_tolerance": float("nan")}, {"tie_tolerance": -1e-6},
    {"consensus_weight": float("nan")}, {"consensus_weight": -1.0}, {"consensus_weight": "1"},
    {"consensus_bandwidth_m": 0.0}, {"consensus_bandwidth_m": float("inf")}, {"abstain": "false"},
    {"feasibility": None}, {"scorer_process": 1}, {"scorer_retries": -1}, {"scorer_retries": 1.5},
    {"scorer_retries": True}, {"scorer_timeout_s": 0.0}, {"scorer_timeout_s": float("inf")},
    {"scorer_start_timeout_s": float("nan")},
]
CONFIG_GOOD = [{"threshold": 0.3}, {"temperature": 2.0}, {"abstain": False}, {"consensus_weight": 0.0},
               {"scorer_retries": 0}, {"threshold": np.float32(0.7)}, {"tie_tolerance": 0}]


def config_cases() -> list[Case]:
    return ([Case("SelectConfig", f"{kw}", lambda kw=kw: SelectConfig(**kw), False) for kw in CONFIG_BAD]
            + [Case("SelectConfig", f"{kw}", lambda kw=kw: SelectConfig(**kw), True) for kw in CONFIG_GOOD])


# --- the env ------------------------------------------------------------------------------------------------

def env_cases(rng: np.random.Generator, n: int) -> list[Case]:
    """``n`` cases of ``TabletopEnv.step`` (bad actions, order of calls) and a few valid steps."""
    # the simulation (gymnasium, MuJoCo) is imported when its cases are built
    import gymnasium as gym

    from envs.tabletop.env import TabletopEnv
    from envs.tabletop.episode import EpisodeEnd

    steps = 3
    env = EpisodeEnd(gym.wrappers.TimeLimit(TabletopEnv(), steps))  # what gym.make(id, max_episode_steps=3) builds
    lo, hi = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)

    def fresh():
        env.reset(seed=int(rng.integers(2**31)))
        return env

    def out_of_box(r):  # one component 1 mm/mrad to 1 unit beyond a bound
        a = r.uniform(lo, hi)
        k = int(r.integers(8))
        a[k] = hi[k] + r.uniform(1e-3, 1.0) if r.random() < 0.5 else lo[k] - r.uniform(1e-3, 1.0)
        return a

    bad = [
        ("action: outside the Box", out_of_box),
        ("action: NaN", lambda r: np.r_[r.uniform(lo, hi)[:7], np.nan]),
        ("action: inf", lambda r: np.r_[np.inf, r.uniform(lo, hi)[1:]]),
        ("action: str", lambda r: "open"),
        ("action: numeric strings", lambda r: [str(v) for v in r.uniform(lo, hi)]),
        ("action: dict", lambda r: {"q": r.uniform(lo, hi)}),
        ("action: None", lambda r: None),
        ("action: complex", lambda r: r.uniform(lo, hi) + 1j),
        ("action: 7 values", lambda r: r.uniform(lo, hi)[:7]),
        ("action: (1, 8)", lambda r: r.uniform(lo, hi)[None]),
        ("action: bool", lambda r: np.ones(8, bool)),
    ]
    good = [("action: in the Box", lambda r: r.uniform(lo, hi)),
            ("action: in the Box, float32 list", lambda r: r.uniform(lo, hi).astype(np.float32).tolist()),
            ("action: torch", lambda r: _torch(r.uniform(lo, hi)))]
    cases = []
    for i in range(n):
        j = i % (len(bad) + len(good) + 3)
        if j < len(bad):
            name, f = bad[j]
            cases.append(Case("env", name, lambda f=f: fresh().step(f(rng)), False))
        elif j < len(bad) + len(good):
            name, f = good[j - len(bad)]
            cases.append(Case("env", name, lambda f=f: fresh().step(f(rng)), True))
        elif j == len(bad) + len(good):
            cases.append(Case("env", "step before reset", lambda: TabletopEnv().step(np.zeros(8)),
                              False))
        elif j == len(bad) + len(good) + 1:
            def after_truncation():
                e = fresh()
                a = np.append(e.unwrapped.joint_positions(), 0.0)
                for _ in range(steps + 1):
                    e.step(a)
            cases.append(Case("env", "step after truncation", after_truncation, False))
        else:
            def apply_before_reset():
                TabletopEnv().apply_action(np.zeros(8))
            cases.append(Case("env", "apply_action before reset", apply_before_reset, False))
    return cases
