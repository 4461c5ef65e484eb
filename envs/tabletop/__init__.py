"""The MuJoCo tabletop environment: a Franka Panda, a table, named objects and language tasks.

Rendering backend: the env renders its camera images off-screen. MuJoCo picks its OpenGL backend from
``MUJOCO_GL`` when ``mujoco`` is first imported, so this package (the only place in the project that
imports mujoco: its ``scene`` and ``env`` modules, which load after this file) sets ``MUJOCO_GL=egl``
(Mesa's software EGL: headless, CPU only) before that import, and only if the variable is unset and
mujoco has not been imported yet. Set ``MUJOCO_GL`` yourself (``glfw``, ``osmesa``, ``egl``) to choose
another backend; nothing else in the project reads or changes the process environment.
"""

import os
import sys

if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules:
    os.environ["MUJOCO_GL"] = "egl"

from envs import MAX_EPISODE_STEPS  # noqa: E402
from envs.tabletop.env import Outcome, TabletopEnv  # noqa: E402

__all__ = ["MAX_EPISODE_STEPS", "Outcome", "TabletopEnv"]
