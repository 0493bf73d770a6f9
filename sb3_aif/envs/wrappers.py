"""Wrappers shared by the task environments."""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec


class ActionRepeat(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Repeat every action for a fixed number of environment steps.

    Rewards of the repeated steps are summed; the repetition stops early as soon as the inner
    environment terminates or truncates, so an episode never runs past its end. The observation and
    ``info`` of the last executed inner step are returned unchanged.

    Any ``TimeLimit`` inside this wrapper counts raw (inner) steps, so an episode of ``n`` raw steps
    lasts ``ceil(n / repeat)`` decisions; :attr:`spec` reports that decision count as
    ``max_episode_steps``.

    :param env: environment to wrap.
    :param repeat: number of inner steps per action, an integer >= 1.
    """

    def __init__(self, env: gym.Env, repeat: int) -> None:
        if isinstance(repeat, bool) or int(repeat) != repeat or repeat < 1:
            raise ValueError(f"repeat must be an integer >= 1, got {repeat!r}")
        gym.utils.RecordConstructorArgs.__init__(self, repeat=int(repeat))
        gym.Wrapper.__init__(self, env)
        self.repeat = int(repeat)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply ``action`` up to ``repeat`` times.

        :param action: action of the wrapped environment's action space.
        :return: last observation, summed reward, terminated, truncated, last info.
        """
        total_reward = 0.0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total_reward += float(reward)
            if terminated or truncated:
                break
        return obs, total_reward, terminated, truncated, info

    @property
    def spec(self) -> EnvSpec | None:
        """The inner spec with ``max_episode_steps`` converted from raw steps to decisions."""
        if self._cached_spec is not None:
            return self._cached_spec
        env_spec = super().spec
        if env_spec is not None and env_spec.max_episode_steps is not None:
            # Recreating from this spec then adds a decision-level TimeLimit equal to the raw one.
            env_spec.max_episode_steps = math.ceil(env_spec.max_episode_steps / self.repeat)
        self._cached_spec = env_spec
        return env_spec


def apply_episode_wrappers(env: gym.Env, episode_steps: int | None, action_repeat: int) -> gym.Env:
    """Limit an episode to ``episode_steps`` raw steps, then repeat actions.

    :param env: unwrapped task environment.
    :param episode_steps: raw steps per episode (``None``: no limit).
    :param action_repeat: inner steps per decision (1: no repetition, no wrapper).
    :return: the wrapped environment; the agent sees ``ceil(episode_steps / action_repeat)`` decisions.
    """
    if episode_steps is not None:
        if episode_steps < 1:
            raise ValueError(f"episode_steps must be >= 1 or None, got {episode_steps!r}")
        env = gym.wrappers.TimeLimit(env, max_episode_steps=int(episode_steps))
    if action_repeat != 1:
        env = ActionRepeat(env, action_repeat)
    elif isinstance(action_repeat, bool) or int(action_repeat) != action_repeat:
        raise ValueError(f"action_repeat must be an integer >= 1, got {action_repeat!r}")
    return env
