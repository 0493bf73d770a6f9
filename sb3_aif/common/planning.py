"""What both planning policies (AIF's and CHI's) do with their models, written once."""

from __future__ import annotations

import torch as th

from aif_core import GaussianEnsemble, Objective, RewardFn, RewardModel, score_sequences
from aif_core.rollout import SequenceScores, ValueFn, resolve_particles

#: Seed of the generator behind ``predict(..., deterministic=True)``: the same observation and weights
#: always give the same action, also after save/load.
DETERMINISTIC_SEED = 0


class ModelScoring:
    """Mixin for a policy holding ``ensemble``, ``reward_model`` (or a ``reward_fn``), ``objective``,
    ``n_particles`` and ``propagation``: the imagination reward, sequence scores and the planning
    generator."""

    ensemble: GaussianEnsemble
    reward_model: RewardModel | None
    reward_fn: RewardFn | None
    objective: Objective
    n_particles: int
    propagation: str

    def _build_models(
        self,
        state_dim: int,
        action_dim: int,
        ensemble_size: int,
        net_arch: list[int],
        activation_fn: type[th.nn.Module],
        reward_net_arch: list[int],
        reward_fn: RewardFn | None,
        n_particles: int | None,
        propagation: str = "mixture",
        reward_next_state: bool = False,
        n_elites: int | None = None,
    ) -> None:
        """Set ``ensemble``, ``reward_model`` (None when ``reward_fn`` is given; a model of the state
        reached with ``reward_next_state``), ``reward_fn``, ``n_particles`` (None: one per predicting
        member, or 1 for the mixture) and ``propagation`` (``ValueError`` unless they fit the ensemble,
        :func:`aif_core.rollout.resolve_particles`); ``n_elites`` members of ``ensemble_size`` predict."""
        self.ensemble = GaussianEnsemble(
            state_dim, action_dim, ensemble_size, net_arch, activation_fn, n_elites=n_elites
        )
        self.n_particles = resolve_particles(n_particles, propagation, self.ensemble.n_members)
        self.propagation = propagation
        self.reward_fn = reward_fn
        self.reward_model = (
            None
            if reward_fn is not None
            else RewardModel(state_dim, action_dim, reward_net_arch, next_state=reward_next_state)
        )

    @property
    def reward(self) -> RewardFn:
        """The reward function used in imagination: the user's, or the learned model's mean."""
        return self.reward_fn if self.reward_fn is not None else self.reward_model

    @property
    def reward_next_state(self) -> bool:
        """Whether the learned reward model scores the state reached (False with a known reward)."""
        return self.reward_model is not None and self.reward_model.next_state

    def score_sequences(
        self,
        states: th.Tensor,
        actions: th.Tensor,
        generator: th.Generator | None = None,
        discount: float = 1.0,
        terminal_value: ValueFn | None = None,
    ) -> SequenceScores:
        """Score (B, N, H, A) scaled action sequences from (B, S) states with this policy's models
        (``discount`` and ``terminal_value`` as in :func:`aif_core.score_sequences`)."""
        return score_sequences(
            self.ensemble, self.reward, self.objective, states, actions, self.n_particles, generator,
            self.propagation, discount, terminal_value,
        )  # fmt: skip

    @staticmethod
    def planning_generator(deterministic: bool, device: th.device) -> th.Generator | None:
        """A fixed-seed generator for deterministic plans; None (torch's global, SB3-seeded) otherwise."""
        return th.Generator(device=device).manual_seed(DETERMINISTIC_SEED) if deterministic else None
