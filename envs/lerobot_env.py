"""``TabletopPanda`` for LeRobot: the ``EnvConfig`` type ``tabletop`` (``--env.type=tabletop``).

LeRobot 0.4.4 has no env plugin prefix; the policy plugin ``lerobot_policy_reranker``, which LeRobot's
CLIs import by its distribution name before they parse their flags, imports this module, which
registers this config (``--env.discover_packages_path=envs`` still works, and is no longer needed).
Importing this module registers, besides, one gym id per task family in the ``lerobot_tabletop`` namespace
(``lerobot_tabletop/TabletopPanda-PickUp-v0``), and does nothing else: no MuJoCo, no env is built.

Why a second gym id: LeRobot builds the env with ``gym.make(gym_id, **gym_kwargs)`` and runs no
``OrderEnforcing`` or env checker; these ids are registered without them, and, like the plain ids, with
Gymnasium's ``TimeLimit`` (``gym_kwargs`` passes ``max_episode_steps = episode_length``: LeRobot reads it as
``env.call("_max_episode_steps")``) and ``envs.tabletop.episode.EpisodeEnd`` outermost, which gives the
instruction as ``task`` / ``task_description`` (LeRobot reads them with ``hasattr`` on ``env.envs[0]``, and
Gymnasium >= 1.0 wrappers forward no attributes), the failure reason at the end and no step after it.

    lerobot-eval --env.type=tabletop --env.task=TabletopPanda-PickUp-v0 --env.episode_length=400 ...

Observation keys are the ones LeRobot's ``preprocess_observation`` converts: ``pixels`` ->
``observation.image``, ``agent_pos`` -> ``observation.state``, ``environment_state`` ->
``observation.environment_state``. The action is the env's: 7 joint targets [rad] + gripper [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from envs import ENTRY_POINT, EPISODE_END, FAMILY_IDS, MAX_EPISODE_STEPS
from reranker.errors import RerankerError, config_error

NAMESPACE = "lerobot_tabletop"

ACTION_DIM = 8  # 7 joint targets + gripper
STATE_DIM = 8  # 7 joints + gripper closedness (0 open, 1 closed)
ENV_STATE_DIM = 48  # = envs.tabletop.env.MAX_OBJECTS * SLOT (literal: importing the env would import MuJoCo)
EPISODE_LENGTH = 400  # the LeRobot evaluations' horizon (8 s; benchmarks/bench_lerobot.py, the README)
MAX_OBJECTS = 6

for _family, _id in FAMILY_IDS.items():
    if f"{NAMESPACE}/{_id}" not in gymnasium.registry:
        gymnasium.register(id=f"{NAMESPACE}/{_id}", entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS,
                           additional_wrappers=(EPISODE_END,), order_enforce=False, disable_env_checker=True,
                           kwargs={"task_family": _family})


class TabletopConfigError(RerankerError):
    """A bad ``tabletop`` env config; not a ``ValueError``, whose message draccus would drop."""


@EnvConfig.register_subclass("tabletop")
@dataclass
class TabletopEnvConfig(EnvConfig):
    """The MuJoCo tabletop: a Franka Panda, 3-6 objects, a language instruction (envs/tabletop). Observation:
    head-camera image, joints + gripper, object poses; action: 7 joint targets [rad] + gripper [0, 1] at 50 Hz."""

    task: str | None = "TabletopPanda-PickUp-v0"  # gym id: TabletopPanda-v0 (any family) or one family's id
    fps: int = 50  # [Hz] the env's control rate (fixed: 0.02 s control steps)
    episode_length: int = EPISODE_LENGTH  # env steps (50 Hz) before truncation, at most 600
    terminate_on_success: bool = True  # end the episode at the first success (LeRobot reads the final step)
    min_objects: int = 3  # fewest objects in a scene
    max_objects: int = 6  # most objects in a scene (at most 6)
    image_height: int = 224  # [px] of the head-camera image (observation.image)
    image_width: int = 224  # [px]
    render_mode: str = "rgb_array"  # what render() returns (LeRobot's videos): rgb_array
    features: dict[str, PolicyFeature] = field(default_factory=dict)  # set from the fields above
    features_map: dict[str, str] = field(default_factory=lambda: {  # env keys -> LeRobot keys
        "action": "action",
        "agent_pos": "observation.state",
        "environment_state": "observation.environment_state",
        "pixels": "observation.image",
    })

    def __post_init__(self):
        ids = sorted(FAMILY_IDS.values())
        if self.task not in ids:
            raise config_error(TabletopConfigError(f"tabletop: unknown task {self.task!r}; valid gym ids: {ids}"))
        if not 1 <= self.episode_length <= MAX_EPISODE_STEPS:
            raise config_error(TabletopConfigError(
                f"tabletop: episode_length must be in [1, {MAX_EPISODE_STEPS}]; got {self.episode_length}"))
        if not 2 <= self.min_objects <= self.max_objects <= MAX_OBJECTS:
            raise config_error(TabletopConfigError(f"tabletop: need 2 <= min_objects <= max_objects <= {MAX_OBJECTS}; "
                                                   f"got {self.min_objects}, {self.max_objects}"))
        if self.fps != 50:
            raise config_error(TabletopConfigError(
                f"tabletop: the env runs at 50 Hz (control_dt 0.02 s); got fps={self.fps}"))
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
            "pixels": PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_height, self.image_width, 3)),
        }

    @property
    def package_name(self) -> str:
        return "envs"  # imported by make_env if the gym id is not registered yet

    @property
    def gym_id(self) -> str:
        return f"{NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "max_episode_steps": self.episode_length,  # gym.make's TimeLimit truncates there
            "terminate_on_success": self.terminate_on_success,
            "n_objects": (self.min_objects, self.max_objects),
            "image_size": (self.image_height, self.image_width),
            "render_mode": self.render_mode,
        }
