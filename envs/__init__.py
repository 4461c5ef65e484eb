"""Gymnasium environments of this project.

Importing this package registers ``TabletopPanda-v0`` (any task family) and one id per family,
e.g. ``TabletopPanda-PickPlace-v0``, so that ``gymnasium.make(id)`` builds them. MuJoCo is
imported only when an environment is made.
"""

import os

# Headless rendering on the CPU (Mesa's software EGL). MuJoCo reads this when it is first imported,
# so it is set here, before any of this package's modules import mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium  # noqa: E402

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
