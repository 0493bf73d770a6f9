"""The active categorisation task of thesis ch. 5 (§5.2 "Stimuli", "Task") as a gymnasium env.

A stimulus of one of 4 categories shows a feature (one of 4) at each of 6 locations, all masked at the
start of a trial. Each fixation reveals one location: its feature, or a black box where the feature is
omitted on this trial. Omission probabilities are per location and constant across categories and trials
(two locations each at 0.2, 0.5 and 0.8), shuffled across participants. After three reveals the agent names
the category and is shown the true label (the feedback from which it learns, §5.2 "Task").

One episode is one trial; the category structure and the omission layout persist across episodes, so the
task is learned over episodes (the thesis: 15 blocks of 15 trials). A reset with a seed starts a new
"participant": it draws a new assignment of the omission probabilities to locations.

The layout of the categories is ours (the thesis shows it only as a picture, Fig. 5.2B). Every category
places a feature at all six locations (the thesis' stimuli had two blank locations, which its 24-pair
learner of eq. 5.1 cannot represent), and every location splits the four categories into two pairs that
share a feature, each of the three ways to pair four categories used by two locations:

| category | l0 | l1 | l2 | l3 | l4 | l5 |
|---|---|---|---|---|---|---|
| A | 0 | 2 | 1 | 3 | 0 | 1 |
| B | 0 | 3 | 2 | 3 | 2 | 3 |
| C | 1 | 2 | 2 | 0 | 0 | 3 |
| D | 1 | 3 | 1 | 0 | 2 | 1 |

So no single feature-location pair identifies a category (each belongs to exactly two), any two revealed
locations of different pairings identify it, and two of the same pairing are redundant: with omissions and
three reveals the choice of locations matters.

Spaces. Actions ``Discrete(6 + 4)``: 0-5 fixate a location, 6-9 answer category 0-3. Observations
``MultiDiscrete([6] * 6 + [4, 5])``: per location 0 masked, 1 + f feature f, 5 omitted; then the number of
reveals made (0-3); then the feedback, 0 before the answer and 1 + c the true category after it. Reward 1
for a correct answer, else 0. An answer ends the trial at any time; a fixation with no reveals left ends it
unanswered (reward 0). Fixating a revealed location again reveals it again (and uses a reveal).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_aif.envs.wrappers import apply_episode_wrappers

#: Feature at each location (columns) of each category (rows A-D); see the module docstring.
CATEGORIES = np.array(
    [[0, 2, 1, 3, 0, 1], [0, 3, 2, 3, 2, 3], [1, 2, 2, 0, 0, 3], [1, 3, 1, 0, 2, 1]], dtype=np.int64
)
#: Omission probabilities of the six locations before the per-participant shuffle (§5.2 "Stimuli").
OMISSION = (0.2, 0.2, 0.5, 0.5, 0.8, 0.8)
N_FEATURES, N_REVEALS = 4, 3
MASKED = 0


def check_categories(categories: np.ndarray, n_features: int) -> None:
    """Raise ValueError unless ``categories`` is a valid layout: ``(C, L)`` features in ``[0, F)``, rows
    distinct, and no feature-location pair that belongs to only one category.

    :param categories: ``(C, L)`` integer feature of each category at each location.
    :param n_features: number of features F.
    """
    categories = np.asarray(categories)
    if categories.ndim != 2 or not np.issubdtype(categories.dtype, np.integer):
        raise ValueError(f"categories must be a 2-d integer array (C, L), got {categories!r}")
    if categories.min() < 0 or categories.max() >= n_features:
        raise ValueError(f"category features must lie in [0, {n_features}), got {categories.tolist()}")
    if len({tuple(row) for row in categories}) != len(categories):
        raise ValueError(f"categories must be distinct, got {categories.tolist()}")
    for loc in range(categories.shape[1]):
        features, counts = np.unique(categories[:, loc], return_counts=True)
        if (counts == 1).any():
            raise ValueError(
                f"feature {features[counts == 1][0]} at location {loc} identifies a category on its own"
            )


def revealed_feature(observation: np.ndarray, location: int, n_features: int = N_FEATURES) -> int | None:
    """Decode a location of an observation: its feature, -1 for an omission, None while masked.

    :param observation: an observation of :class:`InformationSampling`.
    :param location: the location.
    :param n_features: features per location.
    """
    code = int(observation[location])
    return None if code == MASKED else -1 if code == n_features + 1 else code - 1


class InformationSampling(gym.Env):
    """The ch. 5 categorisation task: one trial per episode (see the module docstring for the spaces).

    :param categories: ``(C, L)`` feature of each category at each location (default :data:`CATEGORIES`).
    :param omission: omission probability of each location, before the shuffle (default :data:`OMISSION`).
    :param shuffle_omission: draw a new assignment of ``omission`` to locations at every seeded reset
        (and the first), as the thesis randomised it across participants; False keeps the given order.
    :param n_reveals: reveals per trial (thesis: 3).
    :param n_features: features per location (thesis: 4).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        categories: np.ndarray | Sequence[Sequence[int]] = CATEGORIES,
        omission: Sequence[float] = OMISSION,
        shuffle_omission: bool = True,
        n_reveals: int = N_REVEALS,
        n_features: int = N_FEATURES,
    ) -> None:
        self.categories = np.asarray(categories, dtype=np.int64)
        check_categories(self.categories, n_features)
        self.n_categories, self.n_locations = self.categories.shape
        self.base_omission = np.asarray(omission, dtype=np.float64)
        if (
            self.base_omission.shape != (self.n_locations,)
            or not ((self.base_omission >= 0) & (self.base_omission <= 1)).all()
        ):
            raise ValueError(f"omission must be {self.n_locations} probabilities, got {list(omission)}")
        if n_reveals < 1:
            raise ValueError(f"n_reveals must be >= 1, got {n_reveals}")
        self.shuffle_omission, self.n_reveals, self.n_features = shuffle_omission, n_reveals, n_features
        self.omission: np.ndarray | None = None if shuffle_omission else self.base_omission.copy()
        self.action_space = spaces.Discrete(self.n_locations + self.n_categories)
        self.observation_space = spaces.MultiDiscrete(
            [n_features + 2] * self.n_locations + [n_reveals + 1, self.n_categories + 1]
        )
        self.omitted_code = n_features + 1
        self._category, self._omitted, self._done = 0, np.zeros(self.n_locations, dtype=bool), True
        self._obs = np.zeros(self.n_locations + 2, dtype=np.int64)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        """Start a trial: a uniformly drawn category and this trial's omissions (§5.2 "Task")."""
        super().reset(seed=seed)
        if self.shuffle_omission and (seed is not None or self.omission is None):
            self.omission = self.np_random.permutation(self.base_omission)
        self._category = int(self.np_random.integers(self.n_categories))
        self._omitted = self.np_random.random(self.n_locations) < self.omission
        self._obs = np.zeros(self.n_locations + 2, dtype=np.int64)
        self._done = False
        return self._obs.copy(), {"omission": self.omission.copy()}

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in [0, {self.action_space.n}), got {action!r}")
        if self._done:
            raise ValueError("the trial has ended: call reset()")
        action, info = int(action), {}
        if action < self.n_locations and self._obs[-2] < self.n_reveals:
            shown = (
                self.omitted_code if self._omitted[action] else 1 + self.categories[self._category, action]
            )
            self._obs[action] = shown
            self._obs[-2] += 1
            return self._obs.copy(), 0.0, False, False, info
        answer = action - self.n_locations if action >= self.n_locations else None
        self._done = True
        self._obs[-1] = 1 + self._category
        info.update(category=self._category, answer=answer)
        return self._obs.copy(), float(answer == self._category), True, False, info


def make_information_sampling(
    episode_steps: int | None = None, action_repeat: int = 1, **kwargs: Any
) -> gym.Env:
    """Factory for ``sb3_aif/InformationSampling-v0``.

    :param episode_steps: raw steps per episode (None: a trial's own end, at most ``n_reveals + 1`` steps).
    :param action_repeat: raw steps per decision (1; a repeated fixation would waste reveals).
    :param kwargs: :class:`InformationSampling` arguments.
    :return: the wrapped environment.
    """
    return apply_episode_wrappers(InformationSampling(**kwargs), episode_steps, action_repeat)
