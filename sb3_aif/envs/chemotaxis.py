"""The chemotaxis world of thesis §4.3.1, batched in torch, and a gymnasium env around one agent of it.

A bacterium has a continuous 2-D position and an orientation; a chemical source sits at the origin with a
concentration that decreases with distance. The observation is the sign of the spatial gradient at the
current orientation (Thar & Kuhl 2003, as in the thesis): "positive" when the agent faces the source
(heading . (source - position) > 0), else "negative"; for any radially decreasing concentration this is the
sign of the directional derivative, so the concentration's shape never enters. Actions: *run* moves one
unit along the orientation, *tumble* samples a new orientation uniformly (Fig. 4.2B).

Where the thesis is silent we chose: the source at the origin, a disc of radius 25 that runs cannot enter
(the original code's source size; an agent at its rim that faces it keeps observing "positive" while
running, instead of crossing the source and seeing "negative" on every pass); no walls; every phase
(learning and testing) starts 400 units away at a uniform angle with a uniform orientation (the text gives
this for the test phase only); the gym episode lasts 1000 steps (the test phase) and its reward
is the decrease in distance to the source, so a return is "units moved towards the source".
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_aif.envs.wrappers import apply_episode_wrappers

#: Indices of the observations and actions (the thesis' order {pos, neg} and {run, tumble}).
POSITIVE, NEGATIVE = 0, 1
RUN, TUMBLE = 0, 1
#: Radius of the source (the thesis gives none; the original code's 25 units).
SOURCE_RADIUS = 25.0


def gradient_observation(position: th.Tensor, heading: th.Tensor) -> th.Tensor:
    """POSITIVE where the agent faces the source at the origin, else NEGATIVE.

    :param position: (N, 2) positions.
    :param heading: (N,) orientations in radians.
    :return: (N,) long observations.
    """
    facing = -(position[:, 0] * th.cos(heading) + position[:, 1] * th.sin(heading))
    return th.where(facing > 0, POSITIVE, NEGATIVE).long()


def move(
    position: th.Tensor,
    heading: th.Tensor,
    action: th.Tensor,
    new_heading: th.Tensor,
    step: float = 1.0,
    source_radius: float = SOURCE_RADIUS,
) -> tuple[th.Tensor, th.Tensor]:
    """One step of the world: run moves ``step`` units along the heading unless that would enter the
    source (a disc of ``source_radius``), tumble takes ``new_heading``.

    :param position: (N, 2) positions.
    :param heading: (N,) orientations.
    :param action: (N,) RUN or TUMBLE.
    :param new_heading: (N,) orientations a tumble takes (uniform draws, given so the caller owns the RNG).
    :param step: run length (thesis: one unit).
    :param source_radius: radius of the source, which runs cannot enter.
    :return: the new positions and orientations.
    """
    run = action == RUN
    moved = position + th.stack([th.cos(heading), th.sin(heading)], -1) * step
    run = run & (moved.norm(dim=-1) >= source_radius)
    return th.where(run[:, None], moved, position), th.where(action == RUN, heading, new_heading)


def start_states(
    n: int, distance: float, generator: th.Generator | None = None
) -> tuple[th.Tensor, th.Tensor]:
    """``n`` positions ``distance`` from the source at uniform angles, with uniform orientations."""
    angle, heading = th.rand(2, n, generator=generator, dtype=th.float64) * 2 * math.pi
    position = distance * th.stack([th.cos(angle), th.sin(angle)], -1)
    return position, heading


class Chemotaxis(gym.Env):
    """One chemotaxis agent (thesis §4.3.1): ``Discrete(2)`` observations (0 positive, 1 negative gradient)
    and actions (0 run, 1 tumble); reward = decrease in distance to the source. No time limit of its own:
    :func:`make_chemotaxis` adds it.

    :param start_distance: distance of the start from the source (thesis: 400).
    :param step: run length (thesis: 1).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, start_distance: float = 400.0, step: float = 1.0) -> None:
        self.observation_space = spaces.Discrete(2)
        self.action_space = spaces.Discrete(2)
        self.start_distance, self.step_size = start_distance, step
        self._position = th.zeros(1, 2, dtype=th.float64)
        self._heading = th.zeros(1, dtype=th.float64)

    def _observation(self) -> int:
        return int(gradient_observation(self._position, self._heading)[0])

    def _distance(self) -> float:
        return float(self._position.norm(dim=-1)[0])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        angle, heading = self.np_random.uniform(0, 2 * math.pi, 2)
        self._position = self.start_distance * th.tensor(
            [[math.cos(angle), math.sin(angle)]], dtype=th.float64
        )
        self._heading = th.tensor([heading], dtype=th.float64)
        return self._observation(), {"distance": self._distance()}

    def step(self, action: int | np.integer) -> tuple[int, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (run) or 1 (tumble), got {action!r}")
        before = self._distance()
        new_heading = th.tensor([self.np_random.uniform(0, 2 * math.pi)], dtype=th.float64)
        self._position, self._heading = move(
            self._position, self._heading, th.tensor([int(action)]), new_heading, self.step_size
        )
        after = self._distance()
        return self._observation(), before - after, False, False, {"distance": after}


def make_chemotaxis(episode_steps: int | None = 1000, action_repeat: int = 1, **kwargs: Any) -> gym.Env:
    """Factory for ``sb3_aif/Chemotaxis-v0``: the world with a raw-step time limit and optional action repeat.

    :param episode_steps: raw steps per episode (thesis test phase: 1000; None: unlimited).
    :param action_repeat: raw steps per decision (1 is the thesis'); rewards are summed over them.
    :param kwargs: :class:`Chemotaxis` arguments (``start_distance``, ``step``).
    :return: the wrapped environment.
    """
    return apply_episode_wrappers(Chemotaxis(**kwargs), episode_steps, action_repeat)
