"""What both planning policies (AIF's and CHI's) do with their models, written once."""

from __future__ import annotations

import torch as th

from aif_core import GaussianEnsemble, Objective, RewardFn, RewardModel, score_sequences
from aif_core.rollout import SequenceScores
from aif_core.validation import check_planning

#: Seed of the generator behind ``predict(..., deterministic=True)``: the same observation and weights
#: always give the same action, also after save/load.
DETERMINISTIC_SEED = 0


class ModelScoring:
    """Mixin for a policy holding ``ensemble``, ``reward_model`` (or a ``reward_fn``), ``objective`` and
    ``n_particles``: the imagination reward, sequence scores and the planning generator."""

    ensemble: GaussianEnsemble
    reward_model: RewardModel | None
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
        reward_net_arch: list[int],
        reward_fn: RewardFn | None,
        n_particles: int,
    ) -> None:
        """Set ``ensemble``, ``reward_model`` (None when ``reward_fn`` is given), ``reward_fn`` and
        ``n_particles`` (``ValueError`` unless >= 1)."""
        check_planning(n_particles)
        self.n_particles = n_particles
        self.reward_fn = reward_fn
        self.ensemble = GaussianEnsemble(state_dim, action_dim, ensemble_size, net_arch, activation_fn)
        self.reward_model = (
            None if reward_fn is not None else RewardModel(state_dim, action_dim, reward_net_arch)
        )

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
