"""Benchmark-only environments built from third-party suites, with the ``episode_steps`` /
``action_repeat`` factory signature of the ``sb3_aif/...`` tasks (thesis §3.4.7, §6.2.5).

- ``benchmarks/CupCatch-v0``: dm_control ``ball_in_cup`` / ``catch`` through shimmy, the Dict observation
  (position, velocity) flattened to 8 float32 values and the action space float32 (dm_control's are
  float64, which SB3's checker warns about); reward 1 while the ball is in the cup (dm_control's);
  ``info["is_success"]`` is whether the ball is in the cup at that step.
- ``benchmarks/DMC-cheetah-run-v0``, ``benchmarks/DMC-walker-walk-v0``: dm_control's ``cheetah`` / ``run``
  and ``walker`` / ``walk`` through shimmy, state observations flattened to float32 as Cup Catch's (17 and
  24 values), dm_control's own 1000-step episodes (time limit, truncation) and rewards.
- ``benchmarks/DMC-cartpole-swingup_sparse-v0``, ``benchmarks/DMC-reacher-hard-v0``: the same for two
  sparse dm_control tasks (reward 1 inside a target region, else 0), with ``info["is_success"]`` on the
  rewarded steps.
- ``benchmarks/HalfCheetah-v5``: gymnasium's ``HalfCheetah-v5`` (MuJoCo, 17 values, forward-velocity
  reward minus a control cost), with the raw-step time limit and action repeat of the other tasks.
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
#: Gymnasium ids of the flattened dm_control tasks -> (domain, task).
DMC_TASKS = {
    "benchmarks/DMC-cheetah-run-v0": ("cheetah", "run"),
    "benchmarks/DMC-walker-walk-v0": ("walker", "walk"),
}
#: The same for dm_control's sparse tasks, whose reward is 1 inside a target region and 0 elsewhere: the
#: validation suite's tasks, beside Mountain Car, for exploration that the thesis does not test.
SPARSE_DMC_TASKS = {
    "benchmarks/DMC-cartpole-swingup_sparse-v0": ("cartpole", "swingup_sparse"),
    "benchmarks/DMC-reacher-hard-v0": ("reacher", "hard"),
}
HALF_CHEETAH_ID = "benchmarks/HalfCheetah-v5"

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


class RewardedSuccess(gym.Wrapper):
    """``info["is_success"]``: the step was rewarded, for tasks whose reward is an indicator (Cup Catch:
    the ball is in the cup; cartpole swingup_sparse: the pole is up and the cart centred; reacher hard:
    the finger is in the target)."""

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
    env = TimeLimit(
        RewardedSuccess(flat_dmc("ball_in_cup", "catch", render_mode)), max_episode_steps=episode_steps
    )
    return ActionRepeat(env, action_repeat)


def flat_dmc(domain: str, task: str, render_mode: str | None = None) -> gym.Env:
    """A dm_control task through shimmy with float32 Box observations (the Dict flattened) and actions.

    :param domain: dm_control domain (``"cheetah"``).
    :param task: its task (``"run"``).
    :param render_mode: gymnasium render mode (shimmy's).
    """
    import shimmy  # noqa: F401  (registers dm_control/...)

    gym.register_envs(shimmy)
    env = gym.make(f"dm_control/{domain}-{task}-v0", render_mode=render_mode)
    return Float32Action(Float32Observation(gym.wrappers.FlattenObservation(env)))


def make_dmc(
    domain: str, task: str, episode_steps: int = 1000, action_repeat: int = 2, render_mode: str | None = None
) -> gym.Env:
    """A flattened dm_control task; dm_control's own 1000-step limit ends longer episodes.

    :param domain: dm_control domain.
    :param task: its task.
    :param episode_steps: raw environment steps per episode.
    :param action_repeat: raw steps per agent decision.
    :param render_mode: gymnasium render mode (shimmy's).
    """
    return ActionRepeat(TimeLimit(flat_dmc(domain, task, render_mode), episode_steps), action_repeat)


def make_sparse_dmc(
    domain: str, task: str, episode_steps: int = 1000, action_repeat: int = 4, render_mode: str | None = None
) -> gym.Env:
    """:func:`make_dmc` of a task whose reward is an indicator, with ``info["is_success"]`` on the rewarded
    steps (:class:`RewardedSuccess`).

    :param domain: dm_control domain.
    :param task: its task.
    :param episode_steps: raw environment steps per episode.
    :param action_repeat: raw steps per agent decision.
    :param render_mode: gymnasium render mode (shimmy's).
    """
    env = RewardedSuccess(flat_dmc(domain, task, render_mode))
    return ActionRepeat(TimeLimit(env, episode_steps), action_repeat)


def make_half_cheetah(
    episode_steps: int = 1000, action_repeat: int = 1, render_mode: str | None = None
) -> gym.Env:
    """Gymnasium's ``HalfCheetah-v5`` with ``episode_steps`` raw steps per episode and the action repeat.

    :param episode_steps: raw environment steps per episode.
    :param action_repeat: raw steps per agent decision.
    :param render_mode: gymnasium render mode.
    """
    env = gym.make("HalfCheetah-v5", max_episode_steps=episode_steps, render_mode=render_mode)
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
    factories = [(CUP_CATCH_ID, make_cup_catch, {}), (ANT_MAZE_ID, make_ant_maze, {})]
    factories.append((HALF_CHEETAH_ID, make_half_cheetah, {}))
    factories += [(i, make_dmc, dict(domain=d, task=t)) for i, (d, t) in DMC_TASKS.items()]
    factories += [(i, make_sparse_dmc, dict(domain=d, task=t)) for i, (d, t) in SPARSE_DMC_TASKS.items()]
    for env_id, factory, kwargs in factories:
        if env_id not in gym.envs.registry:
            entry_point = f"{__name__}:{factory.__name__}"
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=None, kwargs=kwargs)
