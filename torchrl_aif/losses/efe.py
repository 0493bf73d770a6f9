"""Amortised active inference: an actor trained to minimise expected free energy on imagined rollouts.

The score of the actor's policy from a start state is the objective of eq. 3.13-3.18, summed over H
imagined steps, with the actor acting at every imagined state. Each step is :func:`aif_core.imagine_step`
(the particle's next state is a reparameterised draw from the members' mixture, so the score is
differentiable in the actions); the world model is held out of the graph, so only the actor learns.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch as th
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.utils import ValueEstimators, hold_out_net

from aif_core import Objective, imagine_step
from aif_core.validation import check_int, warn_pointless
from torchrl_aif.losses._keyed import KeyedLoss
from torchrl_aif.world_model import EnsembleWorldModel


class EFELoss(KeyedLoss):
    """Expected-free-energy loss of an actor on imagined rollouts through the learned world model.

    From each start observation of the batch, ``n_particles`` particles are rolled for ``horizon`` steps:
    the actor writes an action at every imagined state (sampled with ``rsample`` under
    ``ExplorationType.RANDOM``, so stochastic actors are reparameterised; deterministic actors work too),
    and :func:`aif_core.imagine_step` returns the next state and the step's extrinsic and epistemic values
    of the :class:`aif_core.Objective`. ``loss_actor`` is minus the mean score
    ``Objective.combine(sum extrinsic, sum epistemic)``, i.e. the expected free energy to minimise.
    ``extrinsic_value`` and ``epistemic_value`` (the horizon sums, particle-averaged, detached; epistemic is
    the information gain for ``"feef"``, ``"efe"`` and ``"info"``) are logged as non-loss entries; with
    ``objective="reward"``, ``extrinsic_value`` is the imagined return.

    The actor must read the observation key and write the action key, in the env's action units and within
    the world model's action bounds (e.g. a TanhNormal ``ProbabilisticActor``).

    **The world model is frozen here**, as TorchRL's ``DreamerActorLoss`` treats its value model: it is
    kept out of the loss' submodules, so ``loss.parameters()`` (hence ``Adam(loss.parameters())``) and
    ``loss.state_dict()`` hold the actor's alone, and it is held out of the graph during the rollout
    (``hold_out_net``), so ``loss_actor`` gives it no gradient. Train it with
    :class:`~torchrl_aif.EnsembleModelLoss`, and move and save it on its own (``loss.to(device)`` moves
    only the actor).

    **No value estimator**: the score is the undiscounted sum of the objective over ``horizon`` imagined
    steps, with no critic to bootstrap from, so :meth:`make_value_estimator` raises
    ``NotImplementedError``. Set ``horizon`` for how far the actor looks; for a return beyond it, train a
    critic with a TorchRL value loss (e.g. ``SACLoss`` on the replay buffer) and plan with
    :class:`~torchrl_aif.EFEPlanner` (``policy_prior=actor, value_network=critic, gamma=...``), which adds
    the critic's value of the imagined final state, as SB3's ``CHI(terminal_value=True)`` does.

    Args:
        actor_network (TensorDictModuleBase): the actor.
        world_model (EnsembleWorldModel): the learned model to imagine with.
        objective (str or Objective): objective name or instance. Defaults to ``"feef"``.
        horizon (int): imagined steps H. Defaults to 15.
        n_particles (int): particles per start state. Defaults to 1.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from aif_core import GaussianEnsemble, RewardModel
        >>> from torchrl_aif import EFELoss, EnsembleWorldModel
        >>> world_model = EnsembleWorldModel(
        ...     GaussianEnsemble(3, 1, ensemble_size=4, hidden_sizes=(16,)),
        ...     RewardModel(3, 1, hidden_sizes=(16,)),
        ... )
        >>> actor = TensorDictModule(
        ...     torch.nn.Sequential(torch.nn.Linear(3, 1), torch.nn.Tanh()), ["observation"], ["action"]
        ... )
        >>> loss = EFELoss(actor, world_model, objective="feef", horizon=5)
        >>> [name for name, _ in loss.named_parameters()]  # the actor's only: Adam(loss.parameters()) is safe
        ['actor_network.module.0.weight', 'actor_network.module.0.bias']
        >>> out = loss(TensorDict({"observation": torch.randn(16, 3)}, [16]))
        >>> sorted(out.keys())
        ['epistemic_value', 'extrinsic_value', 'loss_actor']
        >>> out["loss_actor"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``.set_keys(name=key)``).

        Attributes:
            observation (NestedKey): the start state, and the actor's input at imagined states.
                Defaults to ``"observation"``.
            action (NestedKey): the actor's output. Defaults to ``"action"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_actor", "extrinsic_value", "epistemic_value"]

    actor_network: TensorDictModuleBase
    world_model: EnsembleWorldModel

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        world_model: EnsembleWorldModel,
        *,
        objective: str | Objective = "feef",
        horizon: int = 15,
        n_particles: int = 1,
    ) -> None:
        super().__init__()
        if not isinstance(world_model, EnsembleWorldModel):
            raise TypeError(f"world_model must be an EnsembleWorldModel, got {type(world_model).__name__}")
        objective = Objective(objective) if isinstance(objective, str) else objective
        if not objective.plans:
            raise ValueError(f"objective {objective.name!r} scores no rollouts; choose another")
        check_int("horizon", horizon)
        check_int("n_particles", n_particles)
        warn_pointless(objective, world_model.ensemble.ensemble_size)
        self.actor_network = actor_network
        # Not a submodule (DreamerActorLoss' convention for its frozen value model): the loss' parameters,
        # state dict and device moves are the actor's alone.
        self.__dict__["world_model"] = world_model
        self.objective = objective
        self.horizon = horizon
        self.n_particles = n_particles
        self.set_keys(observation=world_model.observation_key)

    def _set_in_keys(self) -> None:
        self._in_keys = [self.tensor_keys.observation]

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> None:
        """Not supported: the loss sums the objective over ``horizon`` imagined steps and has no critic.

        Raises:
            NotImplementedError: always; the message says what to use instead (see the class docstring).
        """
        raise NotImplementedError(
            "EFELoss has no value estimator: its score is the sum of the objective over `horizon` imagined "
            "steps, with no critic. Set `horizon` for how far the actor looks; for returns beyond it, train "
            "a critic with a TorchRL value loss (e.g. SACLoss) and plan with EFEPlanner(policy_prior=actor, "
            "value_network=critic, gamma=...), which adds its value of the imagined final state."
        )

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        wm = self.world_model
        ensemble = wm.ensemble
        obs = tensordict.get(keys.observation).reshape(-1, ensemble.state_dim)
        states = obs.repeat_interleave(self.n_particles, 0)
        extrinsic = th.zeros(states.shape[0], device=states.device, dtype=states.dtype)
        epistemic = th.zeros_like(extrinsic)
        # The model held out: the score is differentiable in the actions (and so in the actor's parameters)
        # through the model, but never trains the model.
        with hold_out_net(wm), set_exploration_type(ExplorationType.RANDOM):
            for _ in range(self.horizon):
                td = TensorDict({keys.observation: states}, batch_size=states.shape[:1])
                action = self.actor_network(td).get(keys.action)
                states, ext, epi = imagine_step(
                    ensemble, wm.core_reward_fn, self.objective, states, wm.scale_action(action)
                )
                extrinsic = extrinsic + ext
                epistemic = epistemic + epi
        score = self.objective.combine(extrinsic, epistemic)
        td_out = TensorDict(
            {
                "loss_actor": -score.mean(),
                "extrinsic_value": extrinsic.detach().mean(),
                "epistemic_value": epistemic.detach().mean(),
            },
            [],
        )
        self._clear_weakrefs(tensordict, td_out)
        return td_out
