"""Free-energy minimisation over the model parameters: fitting the ensemble and the reward model (eq. 3.21).

In the fully observed case (§3.4.5) this is maximum likelihood: Gaussian NLL of the state delta for each
ensemble member on its own bootstrap of the batch, and squared error (NLL of N(f, 1)) for the reward model.
The losses themselves are :func:`aif_core.ensemble_loss` and :func:`aif_core.reward_loss`, the same ones
:func:`aif_core.fit_ensemble` and :func:`aif_core.fit_reward` minimise.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch as th
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.utils import ValueEstimators

from aif_core import bootstrap_indices, check_finite, ensemble_loss, reward_loss
from aif_core.training import LOGVAR_BOUND_WEIGHT
from torchrl_aif.losses._keyed import KeyedLoss
from torchrl_aif.world_model import EnsembleWorldModel


class EnsembleModelLoss(KeyedLoss):
    """Trains an :class:`~torchrl_aif.EnsembleWorldModel` on a batch of real transitions.

    Returns ``loss_dynamics`` (the members' summed Gaussian NLL of the normalised state delta, plus PETS'
    small log-variance bound penalty) and, when the world model's reward is a learned
    :class:`aif_core.RewardModel`, ``loss_reward`` (squared error on aligned (s_t, a_t) -> r_t, r_t being
    the ``("next", "reward")`` of the transition). ``dynamics_nll`` (the members' mean NLL, detached) is
    logged. Each loss reaches only its own model's parameters.

    **Bootstrap**: with ``bootstrap=True`` every member gets its own resample, with replacement, of the
    batch rows, drawn afresh for every batch (an online version of the per-member bootstrap of
    :func:`aif_core.fit_ensemble`); ``bootstrap=False`` gives every member the whole batch.

    **Normalisers**: the input and target statistics are fitted by :meth:`fit_normalizers` (call it on the
    whole replay buffer before each round of training, as PETS does); if they were never fitted, the first
    forward call fits them on its batch. Refitting changes what the weights mean, so do it between rounds.

    A model loss estimates no value: :meth:`make_value_estimator` raises ``NotImplementedError``.

    The keys (see ``_AcceptedKeys``) start as the world model's own and can be changed with ``set_keys``.
    Any NaN or inf in the observations, actions, next observations or rewards of a batch raises
    ``ValueError`` before any parameter is touched.

    Args:
        world_model (EnsembleWorldModel): the model to train.
        bootstrap (bool): per-member resampling of the batch rows. Defaults to ``True``.
        logvar_bound_weight (float): weight of the log-variance bound penalty. Defaults to 0.01.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from aif_core import GaussianEnsemble, RewardModel
        >>> from torchrl_aif import EnsembleModelLoss, EnsembleWorldModel
        >>> world_model = EnsembleWorldModel(
        ...     GaussianEnsemble(3, 1, ensemble_size=4, hidden_sizes=(16,)),
        ...     RewardModel(3, 1, hidden_sizes=(16,)),
        ... )
        >>> loss = EnsembleModelLoss(world_model)
        >>> batch = TensorDict(
        ...     {
        ...         "observation": torch.randn(32, 3),
        ...         "action": torch.rand(32, 1) * 2 - 1,
        ...         "next": {"observation": torch.randn(32, 3), "reward": torch.randn(32, 1)},
        ...     },
        ...     [32],
        ... )
        >>> loss.fit_normalizers(batch)
        >>> out = loss(batch)
        >>> sorted(out.keys())
        ['dynamics_nll', 'loss_dynamics', 'loss_reward']
        >>> (out["loss_dynamics"] + out["loss_reward"]).backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``.set_keys(name=key)``).

        Attributes:
            observation (NestedKey): the state s_t. Defaults to ``"observation"``.
            action (NestedKey): the action a_t in the env's units. Defaults to ``"action"``.
            next_observation (NestedKey): the state s_{t+1}. Defaults to ``("next", "observation")``.
            reward (NestedKey): the reward r_t of the transition. Defaults to ``("next", "reward")``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(
        self,
        world_model: EnsembleWorldModel,
        *,
        bootstrap: bool = True,
        logvar_bound_weight: float = LOGVAR_BOUND_WEIGHT,
    ) -> None:
        super().__init__()
        if not isinstance(world_model, EnsembleWorldModel):
            raise TypeError(f"world_model must be an EnsembleWorldModel, got {type(world_model).__name__}")
        self.world_model = world_model
        self.bootstrap = bootstrap
        self.logvar_bound_weight = logvar_bound_weight
        # The world model's keys are the data's keys unless set otherwise.
        self.set_keys(
            observation=world_model.observation_key,
            action=world_model.action_key,
            next_observation=world_model.next_observation_key,
            reward=world_model.reward_key,
        )

    def _set_in_keys(self) -> None:
        keys = self.tensor_keys
        self._in_keys = [keys.observation, keys.action, keys.next_observation, keys.reward]

    @property
    def out_keys(self) -> list[str]:
        keys = ["loss_dynamics", "dynamics_nll"]
        return [*keys, "loss_reward"] if self.world_model.reward_model is not None else keys

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> None:
        """Not supported: a model loss fits the world model by maximum likelihood and estimates no value.

        Raises:
            NotImplementedError: always; the message says what to use instead.
        """
        raise NotImplementedError(
            "EnsembleModelLoss fits the world model by maximum likelihood and has no value estimator; "
            "values belong to the actor's loss (EFELoss scores `horizon` imagined steps, a TorchRL value "
            "loss such as SACLoss trains a critic)."
        )

    def _transitions(
        self, tensordict: TensorDictBase
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor | None]:
        """Flat (N, .) transitions and, for a learned reward model, the (N,) rewards, checked to be finite."""
        keys = self.tensor_keys
        td = tensordict.reshape(-1)
        obs, action, next_obs = td.get(keys.observation), td.get(keys.action), td.get(keys.next_observation)
        check_finite("observations", obs, next_obs)
        check_finite("actions", action)
        reward = None
        if self.world_model.reward_model is not None:
            reward = td.get(keys.reward).reshape(-1)
            check_finite("rewards", reward)
        return obs, action, next_obs, reward

    @th.no_grad()
    def fit_normalizers(self, tensordict: TensorDictBase) -> None:
        """Fit the world model's input and target statistics (the rewards' too, for a learned reward model)
        to a data set, e.g. ``replay_buffer[:]``."""
        self.world_model.fit_normalizers(*self._transitions(tensordict))

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        wm = self.world_model
        obs, action, next_obs, reward = self._transitions(tensordict)
        if not wm.normalizers_fitted:
            wm.fit_normalizers(obs, action, next_obs, reward)
        ensemble = wm.ensemble
        actions = wm.scale_action(action)
        rows = th.arange(obs.shape[0], device=obs.device)
        index = (
            bootstrap_indices(rows, ensemble.ensemble_size)
            if self.bootstrap
            else rows.expand(ensemble.ensemble_size, -1)
        )
        targets = ensemble.delta_targets(obs, next_obs)
        loss_dynamics, member_nll = ensemble_loss(
            ensemble, obs[index], actions[index], targets[index], self.logvar_bound_weight
        )
        out = {"loss_dynamics": loss_dynamics, "dynamics_nll": member_nll.detach().mean()}
        if wm.reward_model is not None:
            out["loss_reward"] = reward_loss(wm.reward_model, obs, actions, reward, next_obs)
        td_out = TensorDict(out, [])
        self._clear_weakrefs(tensordict, td_out)
        return td_out
