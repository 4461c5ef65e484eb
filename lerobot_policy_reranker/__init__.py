"""LeRobot plugin entry point.

LeRobot 0.4.4 imports every installed distribution whose name starts with
``lerobot_policy_`` by exactly that name. This module must therefore exist and
import cheaply; the ``reranked`` policy type is registered here by a later issue.
"""

__all__: list[str] = []
