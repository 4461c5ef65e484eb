"""LeRobot plugin: the ``reranked`` policy type (a saved LeRobot policy + the trajectory reranker).

LeRobot 0.4.4's ``register_third_party_plugins()`` imports every installed distribution whose name
starts with ``lerobot_policy_`` by exactly that name; importing this package registers ``reranked``
(the decorator on ``RerankedConfig``). LeRobot then finds ``RerankedPolicy`` in
``modeling_reranked`` and ``make_reranked_pre_post_processors`` in ``processor_reranked`` by name;
those modules (Pinocchio, the scorer) load only when a ``reranked`` policy is made.
"""

from lerobot_policy_reranker.configuration_reranked import RerankedConfig

__all__ = ["RerankedConfig"]
