"""Benchmark-only environments built from third-party suites, with the ``episode_steps`` /
``action_repeat`` factory signature of the ``sb3_aif/...`` tasks (thesis §3.4.7, §6.2.5).

- ``benchmarks/CupCatch-v0``: dm_control ``ball_in_cup`` / ``catch`` through shimmy, the Dict observation
  (position, velocity) flattened to 8 float32 values and the action space float32 (dm_control's are
  float64, which SB3's checker warns about); reward 1 while the ball is in the cup (dm_control's);
  ``info["is_success"]`` is whether the ball is in the cup at that step.
- ``benchmarks/AntMazeUMaze-v0``: gymnasium-robotics ``AntMaze_UMaze-v5`` without contact forces; the
  agent observes the torso's (x, y) followed by the ant's own state (the Dict's ``"observation"``: torso
  height, orientation, joint angles and all velocities), 29 values as in the thesis (S in R^29, §3.4.7):
  without x, y its model could not tell where in the maze it is, so information gain could not drive maze
  exploration. It gets no reward, always starts in the same cell, and ``info["torso_xy"]`` carries the
  torso position for the maze coverage (:mod:`benchmarks.suites.maze`). It is an env of its own that holds the
  maze env, not a wrapper of it: the maze env is goal-conditioned (``compute_reward``), this task is not,
  and checkers (SB3's ``check_env``) read the innermost env to decide which kind they check.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from sb3_aif.envs.wrappers import ActionRepeat

CUP_CATCH_ID = "benchmarks/CupCatch-v0"
ANT_MAZE_ID = "benchmarks/AntMazeUMaze-v0"

#: gymnasium-robotics' U-maze with a fixed start ("r") in the top-left corridor and the (unused) goal at
#: the end of the U ("g"); 1 = wall, 0 = free.
U_MAZE = [
    [1, 1, 1, 1, 1],
    [1, "r", 0, 0, 1],
    [1, 1, 1, 0, 1],
    [1, "g", 0, 0, 1],
    [1, 1, 1, 1, 1],
]


def float32_box(box: spaces.Box) -> spaces.Box:
    """The same Box in float32."""
    return spaces.Box(box.low.astype(np.float32), box.high.astype(np.float32), dtype=np.float32)


class Float32Observation(gym.ObservationWrapper):
    """Cast a Box observation to float32 (dm_control reports float64)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = float32_box(env.observation_space)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.asarray(observation, dtype=np.float32)


class Float32Action(gym.ActionWrapper):
    """Offer a float32 Box action space (dm_control's is float64); actions reach the env as float64."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = float32_box(env.action_space)

    def action(self, action: np.ndarray) -> np.ndarray:
        return np.asarray(action, dtype=self.env.action_space.dtype)


class CupSuccess(gym.Wrapper):
    """``info["is_success"]``: the ball is in the cup (dm_control's reward is exactly that indicator)."""

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["is_success"] = float(reward) > 0.0
        return obs, reward, terminated, truncated, info


def make_cup_catch(
    episode_steps: int = 1000, action_repeat: int = 4, render_mode: str | None = None
) -> gym.Env:
    """Cup Catch; dm_control's own 1000-step limit ends longer episodes.

    :param episode_steps: raw environment steps per episode.
    :param action_repeat: raw steps per agent decision.
    :param render_mode: gymnasium render mode (shimmy's: ``"rgb_array"``, ``"human"``, ...).
    """
    import shimmy  # noqa: F401  (registers dm_control/...)

    gym.register_envs(shimmy)
    env = gym.make("dm_control/ball_in_cup-catch-v0", render_mode=render_mode)
    env = Float32Action(Float32Observation(gym.wrappers.FlattenObservation(env)))
    env = TimeLimit(CupSuccess(env), max_episode_steps=episode_steps)
    return ActionRepeat(env, action_repeat)


class RewardFreeAntMaze(gym.Env):
    """Observation: torso (x, y), then the ant's own state; reward 0; ``info["torso_xy"]``: the (x, y).

    :param maze_env: gymnasium-robotics' ``AntMaze`` env (Dict observations), owned and closed by this env.
    """

    def __init__(self, maze_env: gym.Env) -> None:
        self.maze_env = maze_env
        xy, own = maze_env.observation_space["achieved_goal"], maze_env.observation_space["observation"]
        self.observation_space = spaces.Box(
            np.concatenate([xy.low, own.low]).astype(np.float32),
            np.concatenate([xy.high, own.high]).astype(np.float32),
            dtype=np.float32,
        )
        self.action_space = maze_env.action_space
        self.metadata = maze_env.metadata
        self.render_mode = maze_env.render_mode

    @property
    def maze(self) -> Any:
        """gymnasium-robotics' ``Maze`` (cells and scaling), read by
        :class:`benchmarks.suites.maze.MazeCoverage`."""
        return self.maze_env.get_wrapper_attr("maze")

    @staticmethod
    def _split(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        xy = np.asarray(obs["achieved_goal"], dtype=np.float64)
        return np.concatenate([xy, obs["observation"]]).astype(np.float32), xy

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, info = self.maze_env.reset(seed=seed, options=options)
        state, info["torso_xy"] = self._split(obs)
        return state, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.maze_env.step(action)
        state, info["torso_xy"] = self._split(obs)
        info.pop("success", None)  # reaching the unused goal is not a success of a reward-free task
        return state, 0.0, terminated, truncated, info

    def render(self) -> Any:
        return self.maze_env.render()

    def close(self) -> None:
        self.maze_env.close()


def make_ant_maze(
    episode_steps: int = 700, action_repeat: int = 4, render_mode: str | None = None
) -> gym.Env:
    """Reward-free Ant in the U-maze (see the module docstring).

    :param episode_steps: raw environment steps per episode.
    :param action_repeat: raw steps per agent decision.
    :param render_mode: gymnasium render mode (gymnasium-robotics': ``"rgb_array"``, ``"human"``, ...).
    """
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    env = gym.make(
        "AntMaze_UMaze-v5",
        maze_map=U_MAZE,
        include_cfrc_ext_in_observation=False,
        continuing_task=True,
        max_episode_steps=episode_steps,
        render_mode=render_mode,
    )
    return ActionRepeat(RewardFreeAntMaze(env), action_repeat)


def register_task_envs() -> None:
    """Register the ids above (idempotent)."""
    for env_id, factory in ((CUP_CATCH_ID, make_cup_catch), (ANT_MAZE_ID, make_ant_maze)):
        if env_id not in gym.envs.registry:
            gym.register(id=env_id, entry_point=f"{__name__}:{factory.__name__}", max_episode_steps=None)
