"""A VLA-like candidate source: the scripted expert's plan plus the failure modes real VLAs show.

Each candidate is drawn from a named *family* with probability proportional to its rate
(``SamplerConfig.rates``). The families follow the paper's error analysis (object grounding,
action comprehension, referring-expression comprehension) and the execution failures of
policies on real robots:

=================== ============================================================= ============
family              what the plan does                                            default rate
=================== ============================================================= ============
``correct``         the expert's plan + small smooth noise (3 mm, 0.03 rad)       0.40
``noisy``           the expert's plan + larger smooth noise (12 mm, 0.10 rad)      0.15
``wrong_object``    the same verb and destination, another object (grounding)      0.08
``wrong_destination`` another receptacle / "next to" for "in" / wrong push direction 0.07
``wrong_action``    the right object, another verb (pick up, push, place near)     0.07
``grasp_miss``      fingers close beside or above the object; push passes beside   0.05
``release_error``   opens during transport (or after lifting) or never opens       0.05
``rotated_grasp``   hand tilted 0.5-0.9 rad about its closing axis, yaw off        0.04
``through_table``   a smooth dip of the path 2-5 cm below the table top            0.03
``out_of_reach``    a smooth bulge of the path 0.15-0.4 m beyond the arm's reach    0.03
``too_fast``        a wrist half-turn between two waypoints (no timing follows it)  0.03
=================== ============================================================= ============

The default rates give about 45-50 % successful candidates before balancing (see
``benchmarks/results/dataset.md`` for the measured success rate of each family). Rates are
relative weights, normalised to probabilities. A family that does not apply to the scene
(e.g. ``release_error`` for push, ``wrong_object`` with a single object) is redrawn from the
applicable ones; the family actually used is recorded on the candidate. Every candidate except
``correct``/``noisy`` also gets the small noise, so edited plans are not exact copies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from policies import failure_modes
from policies.candidates import Candidate, Observation, check_n, rotate_waypoints, smooth_noise
from reranker.errors import InvalidInputError, UnknownNameError
from reranker.trajectory import POS, validate_trajectory

DEFAULT_RATES = {
    "correct": 0.40,
    "noisy": 0.15,
    "wrong_object": 0.08,
    "wrong_destination": 0.07,
    "wrong_action": 0.07,
    "grasp_miss": 0.05,
    "release_error": 0.05,
    "rotated_grasp": 0.04,
    "through_table": 0.03,
    "out_of_reach": 0.03,
    "too_fast": 0.03,
}
FAMILIES = tuple(DEFAULT_RATES)
REPLANNED = {"wrong_object": failure_modes.wrong_object_task, "wrong_destination": failure_modes.wrong_destination_task,
             "wrong_action": failure_modes.wrong_action_task}
EDITED = {"grasp_miss": failure_modes.grasp_miss, "release_error": failure_modes.release_error,
          "rotated_grasp": failure_modes.rotated_grasp,
          "through_table": failure_modes.through_table, "out_of_reach": failure_modes.out_of_reach,
          "too_fast": failure_modes.too_fast}
EXPECTED_OUTCOME = {f: ("success" if f in ("correct", "noisy") else "infeasible" if f in ("out_of_reach", "too_fast")
                        else "failure") for f in FAMILIES}


@dataclass(frozen=True)
class SamplerConfig:
    rates: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES))
    # --- noise: std of the smooth offsets [m] and yaw [rad]
    small_pos_sigma_m: float = 0.003
    small_yaw_sigma_rad: float = 0.03
    noisy_pos_sigma_m: float = 0.012
    noisy_yaw_sigma_rad: float = 0.10

    def __post_init__(self):
        if not isinstance(self.rates, dict) or not self.rates:
            raise InvalidInputError("SamplerConfig.rates must be a non-empty mapping family -> rate; got "
                                    f"{self.rates!r}")
        unknown = sorted(set(self.rates) - set(FAMILIES))
        if unknown:
            raise UnknownNameError(f"unknown candidate family {unknown}; valid: {list(FAMILIES)}")
        bad = {k: v for k, v in self.rates.items() if not (np.isfinite(v) and v >= 0)}
        if bad:
            raise InvalidInputError(f"SamplerConfig.rates must be finite and >= 0; got {bad}")
        if sum(self.rates.values()) <= 0:
            raise InvalidInputError(f"SamplerConfig.rates must not all be zero; got {self.rates}")
        for key in ("small_pos_sigma_m", "small_yaw_sigma_rad", "noisy_pos_sigma_m", "noisy_yaw_sigma_rad"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v >= 0):
                raise InvalidInputError(f"SamplerConfig.{key} must be finite and >= 0; got {v!r}")

    @property
    def probabilities(self) -> dict[str, float]:
        total = sum(self.rates.values())
        return {f: self.rates.get(f, 0.0) / total for f in FAMILIES if self.rates.get(f, 0.0) > 0}


class VLALikeSampler:
    """``CandidateSource`` over a ``TabletopEnv`` (needs ``observation.env``); see the module docstring."""

    def __init__(self, config: SamplerConfig = SamplerConfig(), expert=None):
        # the expert is imported on use: its IK brings Pinocchio, which importing the sampler's config
        # (reranker.dataset.config) does without
        from policies.scripted_expert import ScriptedExpert

        self.config = config
        self.expert = expert or ScriptedExpert()

    def sample(self, observation: Observation, n: int, rng: np.random.Generator) -> list[Candidate]:
        n = check_n(n)
        env = observation.env
        if env is None:
            raise InvalidInputError("VLALikeSampler needs observation.env (a TabletopEnv); got None")
        env = env.unwrapped
        nominal = self.expert.plan(env).data.copy()
        probs = self.config.probabilities
        out = []
        for _ in range(n):
            options = dict(probs)
            while True:
                names = list(options)
                p = np.array([options[k] for k in names])
                family = names[int(rng.choice(len(names), p=p / p.sum()))]
                made = self._make(family, nominal, env, rng)
                if made is not None or len(options) == 1:
                    break
                del options[family]
            if made is None:  # nothing else applies: fall back to the correct plan
                family, made = "correct", self._make("correct", nominal, env, rng)
            x, info = made
            out.append(Candidate(validate_trajectory(x, name=f"{family} candidate"), family, info))
        return out

    def sample_family(self, observation: Observation, family: str, rng: np.random.Generator) -> Candidate | None:
        """One candidate of ``family`` (None if it does not apply to this scene)."""
        if family not in FAMILIES:
            raise UnknownNameError(f"unknown candidate family '{family}'; valid: {list(FAMILIES)}")
        env = observation.env.unwrapped
        made = self._make(family, self.expert.plan(env).data.copy(), env, rng)
        return None if made is None else Candidate(validate_trajectory(made[0]), family, made[1])

    # ------------------------------------------------------------------ families
    def _noise(self, x: np.ndarray, rng: np.random.Generator, pos_sigma: float, yaw_sigma: float) -> np.ndarray:
        dp = smooth_noise(rng, len(x), 3, pos_sigma)  # (T, 3) [m]
        dyaw = smooth_noise(rng, len(x), 1, yaw_sigma)  # (T, 1) [rad]
        out = rotate_waypoints(x, rotvec_world=np.concatenate([np.zeros((len(x), 2)), dyaw], axis=1))
        out[:, POS] += dp
        return out

    def _make(self, family: str, nominal: np.ndarray, env, rng: np.random.Generator) -> tuple[np.ndarray, dict] | None:
        cfg = self.config
        small = (cfg.small_pos_sigma_m, cfg.small_yaw_sigma_rad)
        if family == "correct":
            return self._noise(nominal, rng, *small), {}
        if family == "noisy":
            return self._noise(nominal, rng, cfg.noisy_pos_sigma_m, cfg.noisy_yaw_sigma_rad), {}
        if family in REPLANNED:
            task = REPLANNED[family](env, rng)
            if task is None:
                return None
            x = failure_modes.plan_surrogate(self.expert, env, task)
            info = {"surrogate_family": task.family, "surrogate_target": env.objects[task.target].spec.name,
                    "surrogate_reference": None if task.reference is None else env.objects[task.reference].spec.name,
                    "surrogate_direction": task.direction}
            return self._noise(x, rng, *small), info
        made = EDITED[family](self._noise(nominal, rng, *small), env, rng)
        return made
