"""The MuJoCo tabletop environment: a Franka Panda, a table, named objects and language tasks."""

from envs.tabletop.env import MAX_EPISODE_STEPS, Outcome, TabletopEnv

__all__ = ["MAX_EPISODE_STEPS", "Outcome", "TabletopEnv"]
