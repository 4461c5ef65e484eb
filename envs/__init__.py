"""Gymnasium environments of this project.

Importing this package registers ``TabletopPanda-v0`` (any task family) and one id per family,
e.g. ``TabletopPanda-PickPlace-v0``, so that ``gymnasium.make(id)`` builds them. MuJoCo is
imported only when an environment is made
(``envs.tabletop``, which also chooses MuJoCo's rendering backend).
"""

import gymnasium

_ENTRY = "envs.tabletop.env:TabletopEnv"
_MAX_STEPS = 600  # = envs.tabletop.env.MAX_EPISODE_STEPS (kept literal so registering imports no MuJoCo)
FAMILY_IDS = {
    None: "TabletopPanda-v0",
    "pick_place": "TabletopPanda-PickPlace-v0",
    "move_near": "TabletopPanda-MoveNear-v0",
    "pick_up": "TabletopPanda-PickUp-v0",
    "push": "TabletopPanda-Push-v0",
}

for _family, _id in FAMILY_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_ENTRY, max_episode_steps=_MAX_STEPS,
                           kwargs={"task_family": _family})
