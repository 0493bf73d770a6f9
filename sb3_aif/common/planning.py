"""What both planning policies (AIF's and CHI's) do with their models, written once."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch as th

from aif_core import GaussianEnsemble, Objective, RewardFn, RewardModel, score_sequences
from aif_core.rollout import SequenceScores

#: Seed of the generator behind ``predict(..., deterministic=True)``: the same observation and weights
#: always give the same action, also after save/load.
DETERMINISTIC_SEED = 0


def hidden_sizes(value: Any, default: list[int], meaning: str) -> list[int]:
    """``value`` (None: ``default``) as a list of hidden-layer sizes; ``ValueError`` with ``meaning``,
    what the argument sets in this policy, for anything else (e.g. SB3's ``dict(pi=..., qf=...)``)."""
    if value is None:
        return list(default)
    if isinstance(value, (list, tuple)) and all(isinstance(n, int) and n > 0 for n in value):
        return list(value)
    raise ValueError(f"{meaning}: a list of positive ints such as {default}, got {value!r}")


class ModelScoring:
    """Mixin for a policy holding ``ensemble``, ``reward_model`` (or a ``reward_fn``), ``objective`` and
    ``n_particles``: the imagination reward, sequence scores, the planning generator and the models'
    optimizer."""

    ensemble: GaussianEnsemble
    reward_model: RewardModel | None
    reward_net_arch: list[int]
    model_optimizer_class: type[th.optim.Optimizer]
    model_optimizer_kwargs: dict[str, Any]
    reward_fn: RewardFn | None
    objective: Objective
    n_particles: int

    def _build_models(
        self,
        state_dim: int,
        action_dim: int,
        ensemble_size: int,
        net_arch: list[int],
        activation_fn: type[th.nn.Module],
        reward_net_arch: list[int] | None,
        reward_fn: RewardFn | None,
        n_particles: int,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        """Set ``ensemble``, ``reward_model`` (None when ``reward_fn`` is given), ``reward_net_arch`` (None:
        two layers of 200), ``reward_fn``, ``n_particles`` (``ValueError`` unless >= 1), and
        ``model_optimizer_class`` and ``model_optimizer_kwargs``, the model fits' optimizer and its keyword
        arguments but the learning rate (SB3's meaning of ``optimizer_kwargs``)."""
        if n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {n_particles}")
        self.n_particles = n_particles
        self.reward_net_arch = hidden_sizes(
            reward_net_arch, [200, 200], "reward_net_arch is the reward model's"
        )
        self.reward_fn = reward_fn
        self.ensemble = GaussianEnsemble(state_dim, action_dim, ensemble_size, net_arch, activation_fn)
        self.reward_model = (
            None if reward_fn is not None else RewardModel(state_dim, action_dim, self.reward_net_arch)
        )
        self.model_optimizer_class = optimizer_class
        self.model_optimizer_kwargs = dict(optimizer_kwargs or {})

    def make_model_optimizer(
        self, params: Iterator[th.nn.Parameter], learning_rate: float
    ) -> th.optim.Optimizer:
        """The optimizer of one model fit, built as SB3 builds a policy's:
        ``model_optimizer_class(params, lr=learning_rate, **model_optimizer_kwargs)``."""
        return self.model_optimizer_class(params, lr=learning_rate, **self.model_optimizer_kwargs)

    @property
    def reward(self) -> RewardFn:
        """The reward function used in imagination: the user's, or the learned model's mean."""
        return self.reward_fn if self.reward_fn is not None else self.reward_model

    def score_sequences(
        self, states: th.Tensor, actions: th.Tensor, generator: th.Generator | None = None
    ) -> SequenceScores:
        """Score (B, N, H, A) scaled action sequences from (B, S) states with this policy's models."""
        return score_sequences(
            self.ensemble, self.reward, self.objective, states, actions, self.n_particles, generator
        )

    @staticmethod
    def planning_generator(deterministic: bool, device: th.device) -> th.Generator | None:
        """A fixed-seed generator for deterministic plans; None (torch's global, SB3-seeded) otherwise."""
        return th.Generator(device=device).manual_seed(DETERMINISTIC_SEED) if deterministic else None
