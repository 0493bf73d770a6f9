"""The policy prior trained toward the plans it initialised (thesis §6.1's amortised learning, for §6.2).

In hybrid predictive coding the amortised predictions learn from the beliefs that iterative inference
reached, so that they come to shortcut it (§6.1, Algorithm 2). For control as hybrid inference the amortised
half is the policy prior of :class:`~torchrl_aif.EFEPlanner` and iterative inference is the planner: this
loss regresses the prior toward the actions the planner executed, as SB3's ``CHI(distill_weight=...)``
does. Both forms, and the critic's scale that makes the weight a ratio, are :mod:`aif_core.distillation`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch as th
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.utils import ValueEstimators

from aif_core.distillation import plan_distillation_loss, plan_distillation_nll
from aif_core.validation import check_nonnegative
from torchrl_aif._utils import action_bounds
from torchrl_aif.losses._keyed import KeyedLoss

#: The forms of the loss: the likelihood of the plans under the prior's Gaussian, or the squared error of
#: its mean action (SB3's ``CHI`` names them alike, ``distill_loss``).
LOSS_TYPES = ("nll", "mse")


class PlanDistillationLoss(KeyedLoss):
    """Distillation of the planner's actions into its policy prior, to be added to the prior's own loss.

    The batch holds observations and the actions the planner executed there (e.g. the replay buffer of a
    ``Collector`` whose policy is an :class:`~torchrl_aif.EFEPlanner` with ``policy_prior=actor``). The
    actor is called under deterministic exploration on a TensorDict holding only the observations, as the
    planner calls it, and

    - ``loss_type="nll"``: its ``loc`` and ``scale`` entries are the pre-tanh Gaussian of a TanhNormal
      ``ProbabilisticActor`` whose low/high are the action spec's bounds. Its squashed Gaussian is moment
      matched, as the planner sees it (eq. 6.25), and the loss is the Gaussian negative log-likelihood of
      the planned actions (:func:`aif_core.distillation.plan_distillation_nll`): the prior's spread also
      learns how far the plans land from its mean.
    - ``loss_type="mse"``: its action entry (any deterministic or stochastic actor) is regressed toward the
      planned actions (:func:`aif_core.distillation.plan_distillation_loss`).

    Both compare actions in the planner's [-1, 1]^A, mapped from the action spec's bounds, and are
    multiplied by ``weight`` x the batch's mean |Q| of ``qvalue_network`` at the actor's action (without
    gradient), so that ``weight`` is the ratio of this term to a critic-driven actor loss such as
    ``SACLoss``'s ``loss_actor`` whatever the reward's units (TD3+BC's alpha = 2.5 is a weight of 0.4).

    **The critic is frozen here**, as :class:`~torchrl_aif.EFELoss` keeps its world model: it is not a
    submodule, so ``loss.parameters()`` are the actor's alone. ``loss_distill`` gives the actor its only
    gradient; ``action_error`` (logged, detached) is the mean squared distance of the actor's action from
    the plans in [-1, 1] units.

    Args:
        actor_network (TensorDictModuleBase): the policy prior, reading the observation key.
        qvalue_network (TensorDictModuleBase): the critic, reading the observation and action keys and
            writing ``state_action_value`` (e.g. the ``ValueOperator`` given to ``SACLoss``).
        action_spec (TensorSpec): the env's bounded continuous action spec (or a Composite holding it at
            the action key).
        weight (float): the ratio of this term to the critic's, >= 0. Defaults to 0.4.
        loss_type (str): ``"nll"`` or ``"mse"`` (see above). Defaults to ``"nll"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal
        >>> from torchrl.modules import ValueOperator
        >>> from torchrl_aif import PlanDistillationLoss
        >>> spec = Bounded(-2.0, 2.0, (1,))
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(
        ...         torch.nn.Sequential(MLP(in_features=3, out_features=2, num_cells=[16]),
        ...                             NormalParamExtractor()),
        ...         ["observation"], ["loc", "scale"],
        ...     ),
        ...     in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal,
        ...     distribution_kwargs={"low": -2.0, "high": 2.0},
        ... )
        >>> critic = ValueOperator(MLP(in_features=4, out_features=1, num_cells=[16]),
        ...                        ["observation", "action"])
        >>> loss = PlanDistillationLoss(actor, critic, spec, weight=0.4)
        >>> batch = TensorDict({"observation": torch.randn(8, 3), "action": torch.rand(8, 1) * 4 - 2}, [8])
        >>> out = loss(batch)
        >>> sorted(out.keys())
        ['action_error', 'loss_distill']
        >>> out["loss_distill"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``.set_keys(name=key)``).

        Attributes:
            observation (NestedKey): the states, the actor's and the critic's input.
                Defaults to ``"observation"``.
            action (NestedKey): the planned actions in the batch (env units), the actor's action output and
                the critic's action input. Defaults to ``"action"``.
            loc (NestedKey): the actor's pre-tanh mean (``loss_type="nll"``). Defaults to ``"loc"``.
            scale (NestedKey): the actor's pre-tanh standard deviation (``loss_type="nll"``).
                Defaults to ``"scale"``.
            state_action_value (NestedKey): the critic's output. Defaults to ``"state_action_value"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        loc: NestedKey = "loc"
        scale: NestedKey = "scale"
        state_action_value: NestedKey = "state_action_value"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_distill", "action_error"]

    actor_network: TensorDictModuleBase
    qvalue_network: TensorDictModuleBase

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        qvalue_network: TensorDictModuleBase,
        action_spec: TensorSpec,
        *,
        weight: float = 0.4,
        loss_type: str = "nll",
    ) -> None:
        super().__init__()
        if loss_type not in LOSS_TYPES:
            raise ValueError(f"unknown loss_type {loss_type!r}; choose one of {LOSS_TYPES}")
        self.weight = check_nonnegative("weight", weight)
        self.loss_type = loss_type
        self.actor_network = actor_network
        # Not a submodule (EFELoss' convention for its frozen world model): the loss' parameters are the
        # actor's alone.
        self.__dict__["qvalue_network"] = qvalue_network
        low, high = action_bounds(action_spec, self.tensor_keys.action)
        self.register_buffer("action_low", low.clone())
        self.register_buffer("action_high", high.clone())

    def _set_in_keys(self) -> None:
        self._in_keys = [self.tensor_keys.observation, self.tensor_keys.action]

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> None:
        """Not supported: the loss regresses the actor toward the batch's planned actions and estimates no
        value; the critic only sets its scale.

        Raises:
            NotImplementedError: always.
        """
        raise NotImplementedError(
            "PlanDistillationLoss has no value estimator: it regresses the actor toward the planned actions "
            "in the batch, and the critic only sets the term's scale. Train the critic with its own loss "
            "(e.g. SACLoss)."
        )

    def _unit(self, action: th.Tensor) -> th.Tensor:
        """Env-unit actions mapped onto the planner's [-1, 1]."""
        low, high = self.action_low.to(action), self.action_high.to(action)
        return 2.0 * (action - low) / (high - low) - 1.0

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        obs = tensordict.get(keys.observation)
        planned = self._unit(tensordict.get(keys.action))
        batch = obs.shape[:-1]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.actor_network(TensorDict({keys.observation: obs}, batch_size=batch))
        action = out.get(keys.action)
        with th.no_grad():
            critic_in = TensorDict({keys.observation: obs, keys.action: action.detach()}, batch_size=batch)
            q_values = self.qvalue_network(critic_in).get(keys.state_action_value).reshape(-1)
        unit_action = self._unit(action)
        action_dim = planned.shape[-1]
        if self.loss_type == "nll":
            loc, scale = out.get(keys.loc, None), out.get(keys.scale, None)
            if loc is None or scale is None:
                raise ValueError(
                    f"loss_type='nll' reads the actor's {keys.loc!r} and {keys.scale!r} entries (a "
                    "TanhNormal ProbabilisticActor's pre-tanh Gaussian); this actor wrote "
                    f"{list(out.keys(True, True))}. Use loss_type='mse' for an actor without them"
                )
            loss = plan_distillation_nll(
                loc.reshape(-1, action_dim), scale.reshape(-1, action_dim), planned.reshape(-1, action_dim),
                q_values, self.weight,
            )  # fmt: skip
        else:
            loss = plan_distillation_loss(
                unit_action.reshape(-1, action_dim), planned.reshape(-1, action_dim), q_values, self.weight
            )
        td_out = TensorDict(
            {"loss_distill": loss, "action_error": (unit_action.detach() - planned).square().mean()}, []
        )
        self._clear_weakrefs(tensordict, td_out)
        return td_out
