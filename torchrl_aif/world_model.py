"""The learned generative model as a TensorDict module (thesis §3.4.5, eq. 3.19-3.21).

:class:`EnsembleWorldModel` wraps :class:`aif_core.GaussianEnsemble` (the transition model) and a reward
model (:class:`aif_core.RewardModel` or a known reward function). All mathematics is the core's; this file
only moves tensors between TensorDict keys and maps actions between the env's bounds and the core's
[-1, 1] (actions live in [-1, 1] throughout the planners).
"""

from __future__ import annotations

import torch as th
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import TensorSpec

from aif_core import GaussianEnsemble, RewardFn, RewardModel
from torchrl_aif._utils import action_bounds


class _WorldModelNet(nn.Module):
    """Plain-tensor step of the world model; ``EnsembleWorldModel`` maps it onto TensorDict keys."""

    def __init__(
        self, ensemble: GaussianEnsemble, reward: RewardModel | RewardFn, low: th.Tensor, high: th.Tensor
    ) -> None:
        super().__init__()
        self.ensemble = ensemble
        # Only a RewardModel is learned (by EnsembleModelLoss); any other callable, module or not, is a known
        # reward function in env units (a module is registered, so it follows .to(device)).
        self.reward_model = reward if isinstance(reward, RewardModel) else None
        self.reward_fn = None if isinstance(reward, RewardModel) else reward
        self.register_buffer("action_low", low.clone())
        self.register_buffer("action_high", high.clone())
        # Whether the input/target statistics were fitted (saved with the state dict).
        self.register_buffer("normalizers_fitted", th.zeros((), dtype=th.bool))

    def scale_action(self, action: th.Tensor) -> th.Tensor:
        """Env units [low, high] -> the core's [-1, 1]."""
        return 2.0 * (action - self.action_low) / (self.action_high - self.action_low) - 1.0

    def unscale_action(self, action: th.Tensor) -> th.Tensor:
        """The core's [-1, 1] -> env units [low, high]."""
        return self.action_low + 0.5 * (action + 1.0) * (self.action_high - self.action_low)

    def core_reward(self, states: th.Tensor, actions: th.Tensor, next_states: th.Tensor) -> th.Tensor:
        """``aif_core.RewardFn`` on core actions: the learned model as is, a user function in env units."""
        if self.reward_model is not None:
            return self.reward_model(states, actions, next_states)
        return self.reward_fn(states, self.unscale_action(actions), next_states)

    def forward(
        self, observation: th.Tensor, action: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        batch = observation.shape[:-1]
        n_members, state_dim = self.ensemble.n_members, self.ensemble.state_dim
        states = observation.reshape(-1, state_dim)
        actions = self.scale_action(action).reshape(-1, self.ensemble.action_dim)
        mean, logvar = self.ensemble(states, actions)
        next_states = self.ensemble.sample_next_state(states, mean, logvar)
        reward = self.core_reward(states, actions, next_states)
        # (E, B, S) -> (*batch, E, S): TensorDict batch dims lead.
        mean = mean.transpose(0, 1).reshape(*batch, n_members, state_dim)
        logvar = logvar.transpose(0, 1).reshape(*batch, n_members, state_dim)
        return next_states.reshape(*batch, state_dim), reward.reshape(*batch, 1), mean, logvar


class EnsembleWorldModel(TensorDictModule):
    """Ensemble transition model and reward model as one TensorDict module.

    Reads ``observation_key`` (*batch, S) and ``action_key`` (*batch, A) in the env's action units, and
    writes:

    - ``next_observation_key`` (default ``("next", "observation")``), (*batch, S): a draw of s_{t+1} from the
      members' mixture (a uniformly chosen member, then its Gaussian);
    - ``reward_key`` (default ``("next", "reward")``), (*batch, 1): the mean reward f(s_t, a_t), trailing
      dim 1 as TorchRL expects;
    - ``member_mean_key`` / ``member_logvar_key`` (defaults ``"member_mean"`` / ``"member_logvar"``),
      (*batch, E, S): each member's Gaussian over the state delta in the ensemble's normalised units, the
      moments :mod:`aif_core.objectives` (information gain, variance) take.

    Actions are mapped affinely from the bounds of ``action_spec`` (default [-1, 1]) to the core's [-1, 1]
    before they reach the ensemble or the learned reward model, so models trained through
    :class:`~torchrl_aif.EnsembleModelLoss` and plans made by :class:`~torchrl_aif.EFEPlanner` agree.

    Args:
        ensemble (GaussianEnsemble): the transition model.
        reward (RewardModel or callable): the learned reward model (fed actions in [-1, 1], the pairing
            it is trained on), or a known reward function ``fn(state, action, next_state) -> reward`` on
            (..., S), (..., A), (..., S) -> (...), called with actions in the env's units.
        action_spec (TensorSpec, optional): bounded continuous spec of the action (a Composite is read at
            ``action_key``); default: bounds [-1, 1].
        observation_key, action_key, next_observation_key, reward_key, member_mean_key, member_logvar_key
            (NestedKey, optional): the keys read and written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from aif_core import GaussianEnsemble, RewardModel
        >>> from torchrl_aif import EnsembleWorldModel
        >>> ensemble = GaussianEnsemble(3, 1, ensemble_size=4, hidden_sizes=(16, 16))
        >>> world_model = EnsembleWorldModel(
        ...     ensemble, RewardModel(3, 1, hidden_sizes=(16,)), action_spec=Bounded(-2.0, 2.0, (1,))
        ... )
        >>> td = TensorDict({"observation": torch.randn(8, 3), "action": torch.rand(8, 1)}, [8])
        >>> td = world_model(td)
        >>> td["next", "observation"].shape, td["next", "reward"].shape, td["member_mean"].shape
        (torch.Size([8, 3]), torch.Size([8, 1]), torch.Size([8, 4, 3]))
    """

    def __init__(
        self,
        ensemble: GaussianEnsemble,
        reward: RewardModel | RewardFn,
        action_spec: TensorSpec | None = None,
        *,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        next_observation_key: NestedKey = ("next", "observation"),
        reward_key: NestedKey = ("next", "reward"),
        member_mean_key: NestedKey = "member_mean",
        member_logvar_key: NestedKey = "member_logvar",
    ) -> None:
        if not isinstance(ensemble, GaussianEnsemble):
            raise TypeError(f"ensemble must be an aif_core.GaussianEnsemble, got {type(ensemble).__name__}")
        if not callable(reward):
            raise TypeError(f"reward must be a RewardModel or a callable, got {type(reward).__name__}")
        if action_spec is None:
            low = th.full((ensemble.action_dim,), -1.0)
            high = th.ones(ensemble.action_dim)
        else:
            low, high = action_bounds(action_spec, action_key, ensemble.action_dim)
        net = _WorldModelNet(ensemble, reward, low.float(), high.float())
        super().__init__(
            net,
            in_keys=[observation_key, action_key],
            out_keys=[next_observation_key, reward_key, member_mean_key, member_logvar_key],
        )
        self.observation_key = observation_key
        self.action_key = action_key
        self.next_observation_key = next_observation_key
        self.reward_key = reward_key
        self.member_mean_key = member_mean_key
        self.member_logvar_key = member_logvar_key

    # Plain-tensor interface used by the planner and the losses (no TensorDict per imagined step).

    @property
    def ensemble(self) -> GaussianEnsemble:
        """The core transition model."""
        return self.module.ensemble

    @property
    def reward_model(self) -> RewardModel | None:
        """The learned reward model, or None when a known reward function is used."""
        return self.module.reward_model

    @property
    def core_reward_fn(self) -> RewardFn:
        """The reward as an ``aif_core.RewardFn`` on core actions in [-1, 1]."""
        return self.module.core_reward

    @property
    def action_low(self) -> th.Tensor:
        return self.module.action_low

    @property
    def action_high(self) -> th.Tensor:
        return self.module.action_high

    @property
    def normalizers_fitted(self) -> bool:
        return bool(self.module.normalizers_fitted)

    def scale_action(self, action: th.Tensor) -> th.Tensor:
        """Env units -> the core's [-1, 1] (differentiable)."""
        return self.module.scale_action(action)

    def unscale_action(self, action: th.Tensor) -> th.Tensor:
        """The core's [-1, 1] -> env units (differentiable)."""
        return self.module.unscale_action(action)

    def sample_step(
        self, states: th.Tensor, actions: th.Tensor, generator: th.Generator | None = None
    ) -> th.Tensor:
        """s_{t+1} ~ mixture of the members, on (B, S) states and (B, A) core actions."""
        mean, logvar = self.ensemble(states, actions)
        return self.ensemble.sample_next_state(states, mean, logvar, generator)

    @th.no_grad()
    def fit_normalizers(
        self,
        observation: th.Tensor,
        action: th.Tensor,
        next_observation: th.Tensor,
        reward: th.Tensor | None = None,
    ) -> None:
        """Fit the ensemble's (and the learned reward model's) input and target statistics.

        :param observation: (N, S) states s_t.
        :param action: (N, A) actions in the env's units.
        :param next_observation: (N, S) states s_{t+1}.
        :param reward: (N,) or (N, 1) rewards r_t, required with a learned :class:`aif_core.RewardModel`
            (its target is normalised by their statistics: without them a reward scale far from 1 is
            learned as badly as unnormalised) and ignored with a known reward function.
        """
        actions = self.scale_action(action)
        if self.reward_model is not None and reward is None:
            raise ValueError("the world model learns its reward: pass the rewards to fit_normalizers")
        self.ensemble.fit_normalizers(observation, actions, next_observation)
        if self.reward_model is not None:
            self.reward_model.fit_normalizers(
                observation, actions, reward.reshape(-1), next_states=next_observation
            )
        self.module.normalizers_fitted.fill_(True)
