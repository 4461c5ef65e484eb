"""LeRobot plugin: the ``reranked`` policy type (a saved LeRobot policy + the trajectory reranker) and the
``tabletop`` env config.

LeRobot 0.4.4's ``register_third_party_plugins()`` (run by ``lerobot-eval``, ``lerobot-train`` and the
other CLIs before they parse their flags) imports every installed distribution whose name starts with
``lerobot_policy_`` by exactly that name. Importing this package registers

- the policy type ``reranked`` (the decorator on ``RerankedConfig``); LeRobot then finds
  ``RerankedPolicy`` in ``modeling_reranked`` and ``make_reranked_pre_post_processors`` in
  ``processor_reranked`` by name; those modules (Pinocchio, the scorer) load only when a ``reranked``
  policy is made;
- the env config ``tabletop`` (``envs.lerobot_env``): 0.4.4 has no env plugin prefix, so the policy
  plugin brings it, and ``--env.type=tabletop`` works without ``--env.discover_packages_path``.

Neither import loads MuJoCo, torch models or Pinocchio, nor changes the process environment.
"""

from envs.lerobot_env import TabletopEnvConfig
from lerobot_policy_reranker.configuration_reranked import RerankedConfig

__all__ = ["RerankedConfig", "TabletopEnvConfig"]
