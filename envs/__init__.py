"""Gymnasium environments of this project.

Importing this package registers ``TabletopPanda-v0`` (any task family) and one id per family,
e.g. ``TabletopPanda-PickPlace-v0``, so that ``gymnasium.make(id)`` builds them. MuJoCo is
imported only when an environment is made
(``envs.tabletop``, which also chooses MuJoCo's rendering backend).

``gymnasium.make(id)`` truncates episodes after ``MAX_EPISODE_STEPS`` steps with Gymnasium's ``TimeLimit``
(``max_episode_steps=n`` for another limit); the outermost wrapper, ``envs.tabletop.episode.EpisodeEnd``,
reports the failure reason of an episode that ends without success and refuses a step after the end.
"""

import gymnasium
from gymnasium.envs.registration import WrapperSpec

ENTRY_POINT = "envs.tabletop.env:TabletopEnv"
MAX_EPISODE_STEPS = 600  # 12 s at 50 Hz: the scripted expert's longest plan takes about 8 s
# outermost wrapper of every id (envs.tabletop.episode): failure reason at the end, no step after it
EPISODE_END = WrapperSpec(name="EpisodeEnd", entry_point="envs.tabletop.episode:EpisodeEnd", kwargs={})
FAMILY_IDS = {
    None: "TabletopPanda-v0",
    "pick_place": "TabletopPanda-PickPlace-v0",
    "move_near": "TabletopPanda-MoveNear-v0",
    "pick_up": "TabletopPanda-PickUp-v0",
    "push": "TabletopPanda-Push-v0",
}

for _family, _id in FAMILY_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS,
                           additional_wrappers=(EPISODE_END,), kwargs={"task_family": _family})
