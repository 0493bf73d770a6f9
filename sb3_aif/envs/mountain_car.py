"""Sparse Mountain Car (thesis §3.4.7): reward only on reaching the hill top."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv

from sb3_aif.envs.wrappers import apply_episode_wrappers


class SparseMountainCar(Continuous_MountainCarEnv):
    """Continuous Mountain Car with a sparse reward and no action cost.

    The dynamics, observation ``(position, velocity)``, start state and action space ``[-1, 1]`` are
    gymnasium's ``MountainCarContinuous``. The reward is 1.0 on the step that reaches the goal
    (``position >= 0.45``) and 0.0 otherwise; the episode terminates there. Without an action cost a
    random agent sees nothing but zeros, which is what makes the task a test of directed exploration.
    ``info["is_success"]`` is True on the goal step (read by SB3's ``EvalCallback``).

    :param render_mode: gymnasium render mode (``"human"``, ``"rgb_array"`` or ``None``).
    """

    #: The task's maximum (per-step) reward, used as the mean of the preference prior.
    max_reward: float = 1.0
    reward_range: tuple[float, float] = (0.0, 1.0)

    def __init__(self, render_mode: str | None = None) -> None:
        # goal_velocity 0: reaching the goal position implies positive velocity, so only position counts.
        super().__init__(render_mode=render_mode, goal_velocity=0.0)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance the car one step.

        :param action: force, shape (1,), clipped to [-1, 1] by the parent dynamics.
        :return: observation, reward (1.0 at the goal else 0.0), terminated, truncated (always False;
            time limits come from wrappers), info with ``is_success``.
        """
        obs, _, _, truncated, info = super().step(action)
        terminated = bool(obs[0] >= self.goal_position)
        info["is_success"] = terminated
        return obs, float(terminated) * self.max_reward, terminated, truncated, info


def make_sparse_mountain_car(
    episode_steps: int | None = 200, action_repeat: int = 1, render_mode: str | None = None
) -> gym.Env:
    """Build the sparse Mountain Car with a raw-step time limit and action repeat.

    The thesis text uses episodes of at most 200 steps; the original code used 500 raw steps with
    action repeat 3 (``episode_steps=500, action_repeat=3``: 167 decisions).

    Registered as ``sb3_aif/SparseMountainCar-v0`` without a spec-level ``max_episode_steps``, so the
    episode length is set with ``gym.make(id, episode_steps=..., action_repeat=...)``. ``gym.make``'s own
    ``max_episode_steps`` keyword still works but adds an *extra* limit counted in decisions
    (agent steps) outside the action repeat.

    :param episode_steps: raw environment steps per episode (``None``: unlimited).
    :param action_repeat: raw steps per agent decision; rewards are summed over them.
    :param render_mode: gymnasium render mode.
    :return: the wrapped environment (``TimeLimit`` over raw steps, then ``ActionRepeat``).
    """
    return apply_episode_wrappers(SparseMountainCar(render_mode=render_mode), episode_steps, action_repeat)
