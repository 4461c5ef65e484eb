"""The end of a tabletop episode, as the wrappers outside the env see it.

Episodes are truncated by Gymnasium's ``TimeLimit``, as Gymnasium's MuJoCo envs are: the ids in ``envs`` are
registered with ``max_episode_steps`` (``envs.MAX_EPISODE_STEPS`` by default; ``gym.make(id,
max_episode_steps=n)`` for another limit), so ``TabletopEnv`` counts no steps toward a limit. ``EpisodeEnd``,
registered as the outermost wrapper (``additional_wrappers``), adds what the tabletop reports at the end:

- the step that ends an episode without success carries ``info["failure_reason"]``
  (``TabletopEnv.failure_reason``; ``"timeout"`` when it was truncated and the target was never moved);
- ``step()`` after the episode ended (terminated or truncated) raises ``EnvStateError`` until ``reset()``;
- the instruction as ``task`` / ``task_description``, which LeRobot reads with ``hasattr`` on the env it
  made (Gymnasium >= 1.0 wrappers forward no attributes).

A ``TabletopEnv`` built directly has neither limit nor these reports: wrap it as
``EpisodeEnd(TimeLimit(env, n))``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from reranker.errors import EnvStateError


class EpisodeEnd(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Failure reason at the end of an episode, no step after it, the instruction as attributes."""

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self._over = False

    @property
    def task(self) -> str:
        return self.env.unwrapped.task  # type: ignore[attr-defined]

    @property
    def task_description(self) -> str:
        return self.env.unwrapped.task_description  # type: ignore[attr-defined]

    def reset(self, **kwargs: Any):
        out = self.env.reset(**kwargs)
        self._over = False
        return out

    def step(self, action):
        if self._over:
            raise EnvStateError("step() after the episode ended (terminated or truncated); call reset() to start a "
                                "new episode")
        obs, reward, terminated, truncated, info = self.env.step(action)
        if (terminated or truncated) and not info["is_success"]:
            info["failure_reason"] = self.env.unwrapped.failure_reason(timed_out=bool(truncated))  # type: ignore[attr-defined]
        self._over = bool(terminated or truncated)
        return obs, reward, terminated, truncated, info
