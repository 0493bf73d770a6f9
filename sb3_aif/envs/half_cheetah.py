"""Half-Cheetah run and flip tasks (thesis §3.4.7) on gymnasium's MuJoCo ``HalfCheetah-v5``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.utils import EzPickle

from sb3_aif.envs.wrappers import apply_episode_wrappers

#: Index of the torso's pitch joint (``rooty``) in ``data.qvel``.
ROOTY_QVEL_INDEX = 2


class HalfCheetahFlip(HalfCheetahEnv):
    """``HalfCheetah-v5`` rewarded for spinning its torso instead of running.

    ``reward = flip_reward_weight * qvel[2] - ctrl_cost_weight * ||a||^2`` with ``qvel[2]`` the torso's
    angular velocity about the ``rooty`` hinge, read after the step. Observation, dynamics and ``info``
    entries are v5's; ``info["reward_flip"]`` holds the weighted angular-velocity term.

    Sign convention: ``rooty`` rotates about +y in MuJoCo's right-handed frame (x forward, z up), so a
    positive angular velocity lowers the head and lifts the tail, i.e. a *front* flip. The default
    weight +1.0 keeps the thesis' formula ("torso angular velocity") literally; pass
    ``flip_reward_weight=-1.0`` to reward a back-flip (head up and over backwards).

    :param flip_reward_weight: weight of the torso angular velocity in the reward (sign picks the
        flip direction).
    :param ctrl_cost_weight: weight of the squared-action cost (v5's default, 0.1).
    :param kwargs: further ``HalfCheetahEnv`` arguments (``render_mode``, ``reset_noise_scale``, ...).
    """

    def __init__(self, flip_reward_weight: float = 1.0, ctrl_cost_weight: float = 0.1, **kwargs: Any) -> None:
        super().__init__(ctrl_cost_weight=ctrl_cost_weight, **kwargs)
        # Re-record the constructor arguments: the parent's are positional for HalfCheetahEnv and would
        # rebuild this class wrongly on pickling / deepcopy.
        EzPickle.__init__(self, flip_reward_weight, ctrl_cost_weight, **kwargs)
        self._flip_reward_weight = flip_reward_weight

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Simulate one step (``frame_skip`` MuJoCo steps) and score the rotation.

        :param action: joint torques, shape (6,).
        :return: observation, flip reward, terminated (False), truncated (False), info.
        """
        obs, _, terminated, truncated, info = super().step(action)
        reward_flip = self._flip_reward_weight * float(self.data.qvel[ROOTY_QVEL_INDEX])
        info["reward_flip"] = reward_flip
        # v5 already reports the (negative) control cost as reward_ctrl.
        return obs, reward_flip + float(info["reward_ctrl"]), terminated, truncated, info


def make_half_cheetah_flip(
    episode_steps: int | None = 1000,
    action_repeat: int = 1,
    render_mode: str | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Build Half-Cheetah flip with a raw-step time limit and action repeat.

    The original code used 100 raw steps with action repeat 2 (``episode_steps=100, action_repeat=2``).

    :param episode_steps: raw environment steps per episode (``None``: unlimited).
    :param action_repeat: raw steps per agent decision; rewards are summed over them.
    :param render_mode: gymnasium render mode.
    :param kwargs: forwarded to :class:`HalfCheetahFlip`.
    :return: the wrapped environment.
    """
    env = HalfCheetahFlip(render_mode=render_mode, **kwargs)
    return apply_episode_wrappers(env, episode_steps, action_repeat)


def make_half_cheetah_run(
    episode_steps: int | None = 1000,
    action_repeat: int = 1,
    render_mode: str | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Build ``HalfCheetah-v5`` (whose default reward is the thesis' run reward) like the flip task.

    The reward is forward velocity - 0.1 ||a||^2. The original code used 100 raw steps with action
    repeat 2 (``episode_steps=100, action_repeat=2``).

    :param episode_steps: raw environment steps per episode (``None``: unlimited).
    :param action_repeat: raw steps per agent decision; rewards are summed over them.
    :param render_mode: gymnasium render mode.
    :param kwargs: forwarded to ``HalfCheetahEnv``.
    :return: the wrapped environment.
    """
    env = HalfCheetahEnv(render_mode=render_mode, **kwargs)
    return apply_episode_wrappers(env, episode_steps, action_repeat)
