"""Didactic 2D point mass with a wall (thesis §6.2.5, the CHI task)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_aif.envs.wrappers import apply_episode_wrappers

#: x coordinate of the (zero-thickness) wall.
WALL_X = 0.5


def crosses_wall(start: np.ndarray, end: np.ndarray, hole_low: float, hole_high: float) -> bool:
    """Whether the straight segment ``start -> end`` passes through the wall outside the hole.

    The wall is the line ``x = WALL_X``; a point with ``x < WALL_X`` is on the left side, any other
    point on the right side, so a point exactly on the line belongs to the right. The segment is
    blocked when it changes side and meets the line at a ``y`` outside ``[hole_low, hole_high]``.

    :param start: position before the move, shape (2,).
    :param end: proposed position after the move, shape (2,).
    :param hole_low: lowest y of the hole.
    :param hole_high: highest y of the hole.
    :return: True if the move is blocked by the wall.
    """
    if (start[0] < WALL_X) == (end[0] < WALL_X):
        return False
    # Sides differ, so end[0] != start[0] and the crossing point is well defined.
    t = (WALL_X - start[0]) / (end[0] - start[0])
    y_cross = start[1] + t * (end[1] - start[1])
    return not hole_low <= y_cross <= hole_high


class PointMassWall(gym.Env):
    """A point in the unit square that must reach the top-right corner through a hole in a wall.

    The agent starts near the bottom-left corner (``start`` plus uniform noise of half-width
    ``start_noise``) and moves by ``max_speed * action`` per step, ``action`` in ``[-1, 1]^2``. A vertical
    wall at ``x = 0.5`` blocks every crossing except through a hole of width ``hole_width`` centred at
    ``y = hole_center``. A blocked move cancels its x component (the point slides along its side of the
    wall); positions are clipped to the arena.

    The reward is dense: minus the Euclidean distance to the goal after the move. ``info["is_success"]``
    is True while the point is within ``goal_radius`` of the goal. The episode never terminates (time
    limits come from wrappers), so learning curves from fixed-length episodes stay comparable.

    The observation is the position only: the goal is not observed, so changing it (thesis Fig. 6.9C)
    is a change of the reward function. With ``observe_goal=True`` it is (x, y, goal x, goal y), so that
    the rows of a replay buffer from before and after a change no longer contradict each other. From
    episode ``goal_change_episode`` on (episodes counted by
    resets of this instance, the first being 0) the goal is ``new_goal``.

    ``reset(options={"position": (x, y)})`` starts from an exact position instead.

    :param goal: goal position, default the top-right corner.
    :param goal_radius: distance to the goal that counts as success.
    :param hole_center: y coordinate of the hole's centre.
    :param hole_width: height of the hole in the wall.
    :param max_speed: largest displacement per axis per step.
    :param start: nominal start position.
    :param start_noise: half-width of the uniform noise added to the start position.
    :param goal_change_episode: first episode with ``new_goal`` (``None``: the goal never changes).
    :param new_goal: the goal from ``goal_change_episode`` on.
    :param observe_goal: append the goal's position to the observation.
    :param render_mode: ``"rgb_array"`` or ``None``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        goal: Sequence[float] = (0.95, 0.95),
        goal_radius: float = 0.05,
        hole_center: float = 0.5,
        hole_width: float = 0.2,
        max_speed: float = 0.05,
        start: Sequence[float] = (0.05, 0.05),
        start_noise: float = 0.02,
        goal_change_episode: int | None = None,
        new_goal: Sequence[float] = (0.95, 0.05),
        observe_goal: bool = False,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Unsupported render_mode {render_mode!r}")
        if hole_width <= 0 or not 0.0 <= hole_center <= 1.0:
            raise ValueError("hole_width must be > 0 and hole_center in [0, 1]")
        self.initial_goal = np.asarray(goal, dtype=np.float64)
        self.new_goal = np.asarray(new_goal, dtype=np.float64)
        self.goal_radius = float(goal_radius)
        self.hole_low = hole_center - hole_width / 2
        self.hole_high = hole_center + hole_width / 2
        self.max_speed = float(max_speed)
        self.start = np.asarray(start, dtype=np.float64)
        self.start_noise = float(start_noise)
        self.goal_change_episode = goal_change_episode
        self.render_mode = render_mode

        self.observe_goal = observe_goal
        self.observation_space = spaces.Box(0.0, 1.0, shape=(4 if observe_goal else 2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

        self.episode = -1  # incremented by every reset, so the first episode is 0
        self.position = self.start.copy()
        self.goal = self.initial_goal.copy()

    def _obs(self) -> np.ndarray:
        if self.observe_goal:
            return np.concatenate([self.position, self.goal]).astype(np.float32)
        return self.position.astype(np.float32)

    def _info(self) -> dict[str, Any]:
        distance = float(np.linalg.norm(self.position - self.goal))
        return {"is_success": distance <= self.goal_radius, "distance": distance, "goal": self.goal.copy()}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode.

        :param seed: seed for the environment's random generator.
        :param options: optional ``{"position": (x, y)}`` to start from an exact position.
        :return: observation and info.
        """
        super().reset(seed=seed)
        self.episode += 1
        changed = self.goal_change_episode is not None and self.episode >= self.goal_change_episode
        self.goal = (self.new_goal if changed else self.initial_goal).copy()
        if options is not None and "position" in options:
            self.position = np.asarray(options["position"], dtype=np.float64).copy()
        else:
            noise = self.np_random.uniform(-self.start_noise, self.start_noise, size=2)
            self.position = self.start + noise
        self.position = np.clip(self.position, 0.0, 1.0)
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the point.

        :param action: velocity command in ``[-1, 1]^2`` (clipped), scaled by ``max_speed``.
        :return: observation, reward (minus the distance to the goal), terminated (always False),
            truncated (always False), info.
        """
        delta = self.max_speed * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        proposed = np.clip(self.position + delta, 0.0, 1.0)
        if crosses_wall(self.position, proposed, self.hole_low, self.hole_high):
            # x stays on its side; the vertical move alone never crosses the wall.
            proposed[0] = self.position[0]
        self.position = proposed
        info = self._info()
        return self._obs(), -info["distance"], False, False, info

    def render(self) -> np.ndarray | None:
        """Draw the arena (wall black, goal green, point red) as an RGB array, y pointing up."""
        if self.render_mode != "rgb_array":
            return None
        size = 128
        img = np.full((size, size, 3), 255, dtype=np.uint8)
        ys, xs = np.mgrid[0:size, 0:size]
        # Pixel centres in arena coordinates; row 0 is the top (y = 1).
        px, py = (xs + 0.5) / size, 1.0 - (ys + 0.5) / size
        wall = (np.abs(px - WALL_X) < 1.0 / size) & ((py < self.hole_low) | (py > self.hole_high))
        img[wall] = (0, 0, 0)
        img[np.hypot(px - self.goal[0], py - self.goal[1]) <= self.goal_radius] = (0, 170, 0)
        img[np.hypot(px - self.position[0], py - self.position[1]) <= 0.02] = (220, 0, 0)
        return img


def make_point_mass_wall(
    episode_steps: int | None = 100,
    action_repeat: int = 1,
    render_mode: str | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Build the point mass with a wall, with a raw-step time limit and optional action repeat.

    :param episode_steps: raw environment steps per episode (``None``: unlimited).
    :param action_repeat: raw steps per agent decision; rewards are summed over them.
    :param render_mode: ``"rgb_array"`` or ``None``.
    :param kwargs: forwarded to :class:`PointMassWall` (goal, hole, goal change, ...).
    :return: the wrapped environment.
    """
    env = PointMassWall(render_mode=render_mode, **kwargs)
    return apply_episode_wrappers(env, episode_steps, action_repeat)
