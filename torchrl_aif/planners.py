"""Model-predictive planning over expected free energy as a TorchRL planner (thesis §3.4.3, §6.2.2-6.2.3).

:class:`EFEPlanner` is a thin adapter: it pulls plain tensors out of the TensorDict once per call and hands
them to :class:`aif_core.SequencePlanner` (CEM or mirror-descent refits, eq. 6.21-6.23) with
:func:`aif_core.score_sequences` (particle propagation and the objective terms of eq. 3.13-3.18) as the score.
No imagined step creates a TensorDict, which is what makes it faster than rolling out a model env.
"""

from __future__ import annotations

import math
import warnings
from typing import Literal

import torch as th
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Unbounded
from torchrl.envs import EnvBase, TensorDictPrimer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.planners import MPCPlannerBase

from aif_core import (
    CompiledRollout,
    Objective,
    PlanResult,
    SequencePlanner,
    SequenceScores,
    check_matmul_dtype,
    matmul_precision,
    score_sequences,
    shift_plan,
)
from aif_core.priors import amortised_prior
from aif_core.rollout import resolve_particles
from aif_core.validation import (
    check_finite_observation,
    check_planning,
    warn_non_finite_scores,
    warn_pointless,
)
from torchrl_aif._utils import check_world_model_specs
from torchrl_aif.envs import AIFModelEnv
from torchrl_aif.world_model import EnsembleWorldModel


class EFEPlanner(MPCPlannerBase):
    """MPC planner that maximises an active-inference objective on imagined rollouts.

    Each call plans, for every start state in the batch, a diagonal Gaussian q(pi) over H-step action
    sequences with :class:`aif_core.SequencePlanner` (``update="cem"`` or ``"mirror"``); candidates are
    scored by :func:`aif_core.score_sequences` with the :class:`aif_core.Objective` (``"feef"``, ``"efe"``,
    ``"reward"``, ``"variance"`` or ``"info"``). The first step of the final mean is returned, mapped from
    the core's [-1, 1] onto the action spec's bounds. The last :class:`aif_core.PlanResult` is kept in
    ``last_plan`` (e.g. its ``kl_init_final``, the CHI diagnostic of Fig. 6.9).

    **Warm start**: each step's plan starts from the previous one, shifted by a step, as ``sb3_aif.AIF``'s
    do. By default planning is stateless, as TorchRL's own MPC planners are, so any batch shape can be
    planned for. With ``warm_start=True`` the planner carries its plan in the TensorDict as a recurrent
    TorchRL module carries its hidden state: it reads the previous plan, shifted by a step, from
    ``plan_key`` (*batch, H, A) in the planner's [-1, 1] units; starts from zeros where ``init_key``
    (:class:`~torchrl.envs.InitTracker`'s ``"is_init"``) marks a new episode or where the TensorDict holds
    no plan; and writes its own plan, shifted, to ``("next", plan_key)``. The env then needs
    ``InitTracker()`` and :meth:`make_tensordict_primer` (a ``Collector`` with
    ``auto_register_policy_transforms=True`` appends both). A few iterations from scratch at every step
    must find again what the warm start carries over, which can cost much return (the AIF docs measure it).

    **Policy prior** (control as hybrid inference, eq. 6.25): with ``policy_prior`` the initial q is
    :func:`aif_core.priors.amortised_prior`: the prior is rolled through the world model for H steps from
    the current state (each imagined state is the mean of the members' mixture prediction under the prior's
    mean action) and each step's squashed Gaussian is moment-matched to the planner's Gaussian. The prior is
    called under deterministic exploration on a TensorDict holding only the observation, and

    - if it writes ``prior_loc_key`` and ``prior_scale_key`` (a TanhNormal ``ProbabilisticActor``'s
      ``"loc"`` and ``"scale"``, with the action spec's bounds as its low/high), they are read as the
      pre-tanh Gaussian N(loc, scale^2) of an action tanh(u) in [-1, 1];
    - otherwise its ``prior_action_key`` entry (default: the planner's action key, env units) is the mean
      and ``init_std`` the spread.

    Args:
        env (EnvBase): an env that is not batch-locked, giving the observation and action specs (e.g. an
            :class:`~torchrl_aif.AIFModelEnv`). The action spec must be bounded and continuous.
        world_model (EnsembleWorldModel, optional): the model to imagine with; defaults to ``env``'s when
            ``env`` is an :class:`~torchrl_aif.AIFModelEnv`.
        objective (str or Objective): objective name, or an :class:`aif_core.Objective` for its weights
            and preference prior. Defaults to ``"feef"``.
        planning_horizon (int): H. Defaults to 30 (thesis §3.4.6).
        optim_steps (int): refit iterations I. Defaults to 7.
        num_candidates (int): candidates N per iteration. Defaults to 700.
        top_k (int): CEM elites M. Defaults to 70.
        update (str): ``"cem"`` or ``"mirror"``. Defaults to ``"cem"``.
        n_particles (int, optional): particles per candidate; None (default) gives 1 for the
            ``"mixture"`` and one per member otherwise.
        propagation (str): ``"mean"`` (default, as ``sb3_aif.AIF``), ``"ts"`` or ``"mixture"``, see
            :mod:`aif_core.rollout`.
        compile_rollout (bool): run the imagined rollout, and the policy prior's rollout through the model,
            through ``torch.compile`` (:class:`aif_core.CompiledRollout`; ``"mean"``/``"ts"`` only): the
            same scores and prior, faster once compiled at the first plan. Defaults to False.
        matmul_dtype (str or torch.dtype, optional): ``"bfloat16"`` or ``"float16"``: the matmuls of the
            ensemble and of a learned reward model in that precision, states and scores in float32
            (:mod:`aif_core.precision`); faster on GPUs and AMX CPUs at large model sizes. Defaults to None
            (float32).
        kappa, beta, momentum, init_std, min_std, kl_tol, relative_beta, keep_elites: see
            :class:`aif_core.SequencePlanner`.
        policy_prior (TensorDictModuleBase, optional): the amortised policy initialising q (see above).
        prior_loc_key, prior_scale_key, prior_action_key (NestedKey): the prior's entries read.
        value_network (TensorDictModuleBase, optional): a value of the state after the horizon, added to
            each candidate's extrinsic sum times ``gamma ** H`` (the return beyond the horizon, CHI's
            ``terminal_value``, §6.2.6). It reads the world model's observation key and writes
            ``value_key`` (e.g. a TorchRL ``ValueOperator``), in the units of the rewards the model
            predicts, and is called under deterministic exploration on each particle's final imagined
            state. Defaults to None (the thesis' H-step sum).
        value_key (NestedKey): the value network's entry read, (M,) or (M, 1). Defaults to
            ``"state_value"``.
        gamma (float, optional): the discount of the imagined rewards, step tau weighted by
            ``gamma ** tau``, in (0, 1]. Required with ``value_network``: the discount it was trained
            with, so that the value and the rewards before it share one scale. Defaults to None: 1 (the
            plain sum) without a value network.
        generator (torch.Generator, optional): generator of all draws; defaults to torch's global one.
        action_key (NestedKey): the action entry written. Defaults to ``"action"``.
        warm_start (bool): carry the plan from step to step in the TensorDict (see above). Defaults to
            False.
        plan_key (NestedKey): the entry of the previous plan, read, and of this plan, written under
            ``"next"``. Defaults to ``"plan"``.
        init_key (NestedKey): the entry that marks an episode's first step. Defaults to ``"is_init"``.
        warm_start_share (float): with ``policy_prior``, the share in (0, 1] of the first iteration's
            candidates drawn around the previous plan, the rest from the prior (``sb3_aif.CHI``'s
            ``proposal="mixture"``); without a prior, the previous plan is the initial mean. Defaults to
            0.9, CHI's ``proposal_share``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs import GymEnv
        >>> from aif_core import GaussianEnsemble, RewardModel
        >>> from torchrl_aif import AIFModelEnv, EFEPlanner, EnsembleWorldModel
        >>> real = GymEnv("Pendulum-v1")
        >>> world_model = EnsembleWorldModel(
        ...     GaussianEnsemble(3, 1, ensemble_size=3, hidden_sizes=(16,)),
        ...     RewardModel(3, 1, hidden_sizes=(16,)),
        ...     action_spec=real.action_spec,
        ... )
        >>> planner = EFEPlanner(
        ...     AIFModelEnv(world_model, real), objective="feef",
        ...     planning_horizon=5, optim_steps=2, num_candidates=32, top_k=4,
        ... )
        >>> td = planner(TensorDict({"observation": torch.randn(4, 3)}, [4]))
        >>> td["action"].shape, bool(real.action_spec.is_in(td["action"]))
        (torch.Size([4, 1]), True)
    """

    def __init__(
        self,
        env: EnvBase,
        world_model: EnsembleWorldModel | None = None,
        *,
        objective: str | Objective = "feef",
        planning_horizon: int = 30,
        optim_steps: int = 7,
        num_candidates: int = 700,
        top_k: int = 70,
        update: Literal["cem", "mirror"] = "cem",
        n_particles: int | None = None,
        propagation: str = "mean",
        compile_rollout: bool = False,
        matmul_dtype: str | th.dtype | None = None,
        kappa: float = 0.0,
        beta: float = 1.0,
        momentum: float = 0.0,
        init_std: float = 1.0,
        min_std: float = 0.0,
        kl_tol: float | None = None,
        relative_beta: float = 0.0,
        keep_elites: float = 0.0,
        policy_prior: TensorDictModuleBase | None = None,
        prior_loc_key: NestedKey = "loc",
        prior_scale_key: NestedKey = "scale",
        prior_action_key: NestedKey | None = None,
        value_network: TensorDictModuleBase | None = None,
        value_key: NestedKey = "state_value",
        gamma: float | None = None,
        generator: th.Generator | None = None,
        action_key: NestedKey = "action",
        warm_start: bool = False,
        plan_key: NestedKey = "plan",
        init_key: NestedKey = "is_init",
        warm_start_share: float = 0.9,
    ) -> None:
        if env.batch_locked:
            raise ValueError(
                "Environment is batch_locked. EFEPlanner needs an env that accepts batched inputs of any "
                "batch size (e.g. an AIFModelEnv)"
            )
        if world_model is None:
            if not isinstance(env, AIFModelEnv):
                raise ValueError("EFEPlanner needs a world_model unless env is an AIFModelEnv")
            world_model = env.world_model
        if not isinstance(world_model, EnsembleWorldModel):
            raise TypeError(f"world_model must be an EnsembleWorldModel, got {type(world_model).__name__}")
        objective = Objective(objective) if isinstance(objective, str) else objective
        if not objective.plans:
            raise ValueError(f"objective {objective.name!r} does not plan; choose one that scores sequences")
        check_planning(n_particles, kl_tol)
        if value_network is not None and gamma is None:
            raise ValueError(
                "a value_network needs gamma, the discount it was trained with: the imagined rewards are "
                "discounted by it and the value after the horizon weighted by gamma ** planning_horizon"
            )
        gamma = 1.0 if gamma is None else gamma
        if not (math.isfinite(gamma) and 0.0 < gamma <= 1.0):
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        warn_pointless(objective, world_model.ensemble.ensemble_size)
        # Clear errors now rather than shape errors inside the first rollout.
        check_world_model_specs(world_model, env.full_observation_spec, env.full_action_spec, action_key)
        ensemble = world_model.ensemble
        super().__init__(env=env, action_key=action_key)
        self.world_model = world_model
        objective.check_state_dim(ensemble.state_dim)
        self.objective = objective
        self.n_particles = resolve_particles(n_particles, propagation, ensemble.n_members)
        self.propagation = propagation
        if not isinstance(compile_rollout, bool):
            raise ValueError(
                f"compile_rollout must be True or False here, got {compile_rollout!r} (a planner in a "
                "Collector pipeline does not know how many plans it will make, which 'auto' needs)"
            )
        self.compiled_rollout = CompiledRollout.for_planning(compile_rollout, propagation)
        self.matmul_dtype = check_matmul_dtype(matmul_dtype)
        self.sequence_planner = SequencePlanner(
            ensemble.action_dim,
            horizon=planning_horizon,
            n_candidates=num_candidates,
            n_iterations=optim_steps,
            update=update,
            top_k=top_k,
            kappa=kappa,
            beta=beta,
            momentum=momentum,
            init_std=init_std,
            min_std=min_std,
            kl_tol=kl_tol,
            relative_beta=relative_beta,
            keep_elites=keep_elites,
        )
        self.policy_prior = policy_prior
        self.prior_loc_key = prior_loc_key
        self.prior_scale_key = prior_scale_key
        self.prior_action_key = action_key if prior_action_key is None else prior_action_key
        self.value_network = value_network
        self.value_key = value_key
        self.gamma = gamma
        self.generator = generator
        self.last_plan: PlanResult | None = None
        if not 0.0 < warm_start_share <= 1.0:
            raise ValueError(f"warm_start_share must be in (0, 1], got {warm_start_share}")
        self.warm_start = warm_start
        self.plan_key = unravel_key(plan_key)
        self.init_key = unravel_key(init_key)
        self.warm_start_share = warm_start_share
        if warm_start:
            self.in_keys = [*self.in_keys, self.plan_key, self.init_key]
            self.out_keys = [*self.out_keys, unravel_key(("next", self.plan_key))]

    @property
    def planning_horizon(self) -> int:
        return self.sequence_planner.horizon

    def _states(self, tensordict: TensorDictBase) -> tuple[th.Tensor, th.Size]:
        """Start states (B, S), flattened once from the tensordict, and the batch shape (``ValueError`` when
        an observation is NaN or inf)."""
        key = self.world_model.observation_key
        obs = tensordict.get(key)
        check_finite_observation(obs, f"observation {key!r}")
        return obs.reshape(-1, self.world_model.ensemble.state_dim), obs.shape[:-1]

    def _scores(self, states: th.Tensor, actions: th.Tensor) -> SequenceScores:
        """:func:`aif_core.score_sequences` of (B, N, H, A) core-space candidates from (B, S) ``states``."""
        wm = self.world_model
        # The reward model sits behind the world model's reward function: its precision is set here.
        with matmul_precision(self.matmul_dtype, wm.reward_model):
            return score_sequences(
                wm.ensemble, wm.core_reward_fn, self.objective, states, actions, self.n_particles,
                self.generator, self.propagation, self.gamma,
                None if self.value_network is None else self._terminal_value, self.compiled_rollout,
                self.matmul_dtype,
            )  # fmt: skip

    def _terminal_value(self, states: th.Tensor) -> th.Tensor:
        """The value network's (M,) values of (M, S) imagined final states (an ``aif_core.ValueFn``)."""
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.value_network(
                TensorDict({self.world_model.observation_key: states}, batch_size=states.shape[:1])
            )
        value = out.get(self.value_key, None)
        if value is None or value.numel() != states.shape[0]:
            got = "nothing" if value is None else f"shape {tuple(value.shape)}"
            raise ValueError(
                f"value_network must write {self.value_key!r} with one value per state, (M,) or (M, 1) for "
                f"M = {states.shape[0]} states; it wrote {got}"
            )
        return value.reshape(states.shape[0])

    def _score_fn(self, states: th.Tensor):
        """The score of (B, N, H, A) core-space candidates from ``states``, for the planner."""

        def score(actions: th.Tensor) -> th.Tensor:
            return self._scores(states, actions).score

        return score

    @th.no_grad()
    def score_candidates(self, tensordict: TensorDictBase, actions: th.Tensor) -> SequenceScores:
        """Scores of given action sequences, exactly as planning computes them.

        :param tensordict: holds the start observations (*batch, S).
        :param actions: (*batch, N, H, A) sequences in the env's action units.
        :return: :class:`aif_core.SequenceScores` with (*batch, N) tensors.
        """
        states, batch = self._states(tensordict)
        wm = self.world_model
        core = wm.scale_action(actions).reshape(states.shape[0], *actions.shape[-3:])
        scores = self._scores(states, core)
        n = actions.shape[-3]
        return SequenceScores(
            *(t.reshape(*batch, n) for t in (scores.score, scores.extrinsic, scores.epistemic))
        )

    @th.no_grad()
    def prior_moments(self, tensordict: TensorDictBase) -> tuple[th.Tensor, th.Tensor]:
        """Initial q from the policy prior rolled through the model (eq. 6.25), each (B, H, A) in [-1, 1].

        The rollout and the moment matching are :func:`aif_core.priors.amortised_prior`'s; this method only
        calls the TensorDict prior on the imagined states.
        """
        wm = self.world_model
        states, _ = self._states(tensordict)
        deterministic = False

        def policy_fn(s: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
            nonlocal deterministic
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                out = self.policy_prior(TensorDict({wm.observation_key: s}, batch_size=s.shape[:1]))
            loc, scale = out.get(self.prior_loc_key, None), out.get(self.prior_scale_key, None)
            if loc is not None and scale is not None:
                return loc, scale
            # A deterministic prior: its action is a zero-spread pre-squash Gaussian at atanh(action).
            deterministic = True
            action = wm.scale_action(out.get(self.prior_action_key)).clamp(-1.0 + 1e-6, 1.0 - 1e-6)
            return action.atanh(), th.zeros_like(action)

        mean, std = amortised_prior(
            wm.ensemble, policy_fn, states, self.planning_horizon, rollout=self.compiled_rollout
        )
        if deterministic:
            std = th.full_like(std, self.sequence_planner.init_std)
        return mean, std

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The env transform that registers ``plan_key`` and fills it with zeros at every reset, as
        :meth:`torchrl.modules.LSTMModule.make_tensordict_primer` does for a hidden state; a primer of no
        entries when ``warm_start`` is off."""
        if not self.warm_start:
            return TensorDictPrimer({}, expand_specs=True)
        shape = (self.planning_horizon, self.world_model.ensemble.action_dim)
        return TensorDictPrimer({self.plan_key: Unbounded(shape=shape)}, expand_specs=True)

    def previous_plans(self, tensordict: TensorDictBase, n_batch: int) -> th.Tensor | None:
        """The (B, H, A) warm starts in ``plan_key``, zero where ``init_key`` marks an episode's first step.

        Args:
            tensordict (TensorDictBase): the planner's input.
            n_batch (int): B, the start states it holds.

        Returns:
            None without ``warm_start`` or where the TensorDict holds no plan, with a warning after the
            first plan (the env lacks the primer). ``ValueError`` for a plan of another shape or a plan
            without ``init_key``, which would carry plans across episodes.
        """
        if not self.warm_start:
            return None
        plans = tensordict.get(self.plan_key, None)
        if plans is None:
            if self.last_plan is not None:
                # An env with the primer holds the entry from its first reset on: without it, every plan
                # would start from zeros while warm_start says otherwise.
                warnings.warn(
                    f"warm_start is on but the TensorDict holds no {self.plan_key!r} after the first plan, "
                    "so each plan starts from zeros: append planner.make_tensordict_primer() and "
                    "InitTracker() to the env (or give the Collector auto_register_policy_transforms=True)",
                    stacklevel=4,
                )
            return None
        shape = (self.planning_horizon, self.world_model.ensemble.action_dim)
        if tuple(plans.shape[-2:]) != shape or plans.shape[:-2].numel() != n_batch:
            raise ValueError(
                f"{self.plan_key!r} must hold one (H, A) = {shape} plan per start state ({n_batch}), got "
                f"shape {tuple(plans.shape)}"
            )
        is_init = tensordict.get(self.init_key, None)
        if is_init is None:
            raise ValueError(
                f"warm_start reads {self.plan_key!r} but the TensorDict has no {self.init_key!r} to restart "
                "it at an episode's first step: add torchrl.envs.InitTracker() to the env"
            )
        plans = plans.reshape(n_batch, *shape)
        first = is_init.reshape(n_batch, -1).any(-1)
        return th.where(first[:, None, None], th.zeros_like(plans), plans)

    def forward(
        self, tensordict: TensorDictBase, tensordict_out: TensorDictBase | None = None, **kwargs
    ) -> TensorDictBase:
        """:class:`~torchrl.modules.planners.MPCPlannerBase`'s step, with the shifted plan written beside
        the action under ``warm_start``."""
        if not self.warm_start:
            return super().forward(tensordict, tensordict_out, **kwargs)
        action = self.action_spec.project(self.planning(tensordict))
        # Outside inference mode the shifted plan is an ordinary tensor, safe to store in a buffer.
        plans = shift_plan(self.last_plan.mean)
        plans = plans.reshape(*action.shape[:-1], *plans.shape[1:])
        return self._write_to_tensordict(tensordict, (action, plans), tensordict_out)

    def planning(self, tensordict: TensorDictBase) -> th.Tensor:
        states, batch = self._states(tensordict)
        previous = self.previous_plans(tensordict, states.shape[0])
        alternative = None
        if self.policy_prior is not None:
            init_mean, init_std = self.prior_moments(tensordict)
            if previous is not None:
                alternative = (previous, th.full_like(previous, self.sequence_planner.init_std))
        else:
            init_mean, init_std = self.sequence_planner.initial(states.shape[0], states.device)
            if previous is not None:
                init_mean = previous
        # Inference mode skips autograd bookkeeping on every op of the H x I imagined steps.
        with th.inference_mode():
            result = self.sequence_planner.plan(
                self._score_fn(states), init_mean, init_std, self.generator, alternative,
                self.warm_start_share,
            )  # fmt: skip
        self.last_plan = result
        warn_non_finite_scores(result.best_score)
        # A clone outside inference mode is an ordinary tensor, safe to store and reuse under autograd.
        action = self.world_model.unscale_action(result.mean[:, 0].clone())
        return action.reshape(*batch, action.shape[-1])
