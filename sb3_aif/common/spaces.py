"""The spaces a model-based planner over state vectors accepts, checked with errors that say what to do."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space, algorithm: str) -> None:
    """Raise ``ValueError`` for spaces a model-based planner over state vectors cannot handle."""
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"{algorithm} plans continuous actions and needs a Box action space, got {action_space}; "
            "discrete tasks are not supported"
        )
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(
            f"{algorithm} needs a bounded action space (finite low and high) to scale actions into [-1, 1], "
            f"got {action_space}; wrap the env with gymnasium.wrappers.ClipAction or RescaleAction"
        )
    if isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"{algorithm} models state vectors, got a Dict observation space {observation_space}; "
            "wrap the env with gymnasium.wrappers.FlattenObservation"
        )
    if not isinstance(observation_space, spaces.Box) or is_image_space(
        observation_space, check_channels=False
    ):
        raise ValueError(
            f"{algorithm} models low-dimensional state vectors, got {observation_space}; image or non-Box "
            "observations need a wrapper that turns them into a flat float vector"
        )
    if len(observation_space.shape) != 1:
        raise ValueError(
            f"{algorithm} needs 1-D observations, got shape {observation_space.shape}; "
            "wrap the env with gymnasium.wrappers.FlattenObservation"
        )
