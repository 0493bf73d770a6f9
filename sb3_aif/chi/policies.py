"""Policy of control as hybrid inference: SAC's actor and critics plus the learned model and the planner.

Data flow of one planned step (thesis §6.2.3, Algorithm 3): observation -> the SAC actor is rolled through
the ensemble for H steps (amortised inference, eq. 6.25) -> its squashed Gaussians, moment-matched, are the
planner's initial q(a_{t:T}) -> mirror-descent refits over sequences scored through the model (iterative
inference, eq. 6.22) -> first mean action.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN, Actor, SACPolicy
from torch import nn

from aif_core import Objective, PlanResult, RewardFn, SequencePlanner
from aif_core.priors import amortised_prior
from aif_core.validation import check_finite_observation, check_tolerance, warn_non_finite_scores
from sb3_aif.common.planning import ModelScoring, hidden_sizes

#: CHI's planner and model arguments, listed once. :class:`sb3_aif.CHI` takes each under this name, keeps it
#: as an attribute (``gamma`` is SAC's own) and hands it to the policy (with ``objective``, which it builds
#: from its objective arguments); :class:`CHIPolicy` keeps what it was given in
#: :attr:`~CHIPolicy.planner_arguments` and saves it with its constructor parameters. Both docstrings
#: document every one (a test checks).
#: The planner's initial q: the amortised prior (CHI), the shifted previous plan (no prior), or both.
PROPOSALS = ("amortised", "previous", "mixture")

PLANNER_ARGUMENTS = (
    "ensemble_size",
    "horizon",
    "n_candidates",
    "n_iterations",
    "n_particles",
    "kappa",
    "beta",
    "momentum",
    "kl_tol",
    "std_tol",
    "relative_beta",
    "keep_elites",
    "proposal",
    "proposal_share",
    "propagation",
    "terminal_value",
    "gamma",
    "reward_next_state",
    "n_elites",
    "compile_rollout",
    "matmul_dtype",
    "reward_fn",
)


class ActorMoments(nn.Module):
    """The pre-squash mean and std of SAC's actor without gSDE, on flat states: the actor's own layers, in a
    module that holds nothing else.

    SB3's ``Actor`` also holds its optimiser, its observation space and its distribution object, none of
    which :func:`aif_core.precompiled.describe` can spell out, so a prior rolled with the actor itself is
    traced in every process. This module gives the same numbers (a test checks them against
    :meth:`CHIPolicy.policy_moments`), and its compiled prior is kept on disk like the planner's rollout.

    :param actor: SAC's actor, with ``use_sde=False`` and a flattening features extractor; its layers are
        shared, not copied, so the module follows every update.
    """

    @staticmethod
    def reads(actor: Actor) -> bool:
        """Whether the actor's layers alone give its moments: no gSDE, and the flat state as its features."""
        return not actor.use_sde and type(actor.features_extractor) is FlattenExtractor

    def __init__(self, actor: Actor) -> None:
        super().__init__()
        if not self.reads(actor):
            raise ValueError("ActorMoments reads an actor without gSDE whose features are the flat state")
        self.latent_pi, self.mu, self.log_std = actor.latent_pi, actor.mu, actor.log_std

    def forward(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(B, S) float states -> (B, A) mean and std, as ``Actor.get_action_dist_params`` computes them."""
        latent = self.latent_pi(states)
        return self.mu(latent), self.log_std(latent).clamp(LOG_STD_MIN, LOG_STD_MAX).exp()


class CriticValue(nn.Module):
    """SAC's value of flat states under its actor's mean action, min_i Q_i(s, tanh(mu(s))), from the actor's
    and the critics' layers alone, the planner's terminal value (``terminal_value``).

    As for :class:`ActorMoments`: SB3's actor and critic hold what :func:`aif_core.precompiled.describe`
    cannot spell out, so a rollout that called them would be traced in every process; with this module the
    rollout and its value are one graph kept on disk. The same numbers as :meth:`CHIPolicy.value` (tested).

    :param actor: SAC's actor (:meth:`ActorMoments.reads` it); its layers are shared, not copied.
    :param critic: SAC's critic, whose features are the flat state; its Q-networks are shared.
    """

    @staticmethod
    def reads(actor: Actor, critic: nn.Module) -> bool:
        """Whether the layers alone give the value: the actor as :meth:`ActorMoments.reads`, and the flat
        state as the critic's features."""
        return ActorMoments.reads(actor) and type(critic.features_extractor) is FlattenExtractor

    def __init__(self, actor: Actor, critic: nn.Module) -> None:
        super().__init__()
        if not self.reads(actor, critic):
            raise ValueError(
                "CriticValue reads an actor without gSDE and a critic whose features are the flat state"
            )
        self.latent_pi, self.mu = actor.latent_pi, actor.mu
        self.q_networks = nn.ModuleList(critic.q_networks)

    def forward(self, states: th.Tensor) -> th.Tensor:
        """(..., S) float states -> (...) min_i Q_i(s, tanh(mu(s))), as ``CHIPolicy.value`` computes it."""
        inputs = th.cat([states, th.tanh(self.mu(self.latent_pi(states)))], dim=-1)
        return th.cat([q_net(inputs) for q_net in self.q_networks], dim=-1).min(dim=-1).values


class CHIPolicy(ModelScoring, SACPolicy):
    """SAC's policy (actor and critics, unchanged) holding a probabilistic ensemble, a reward model and a
    mirror-descent planner initialised by the actor (control as hybrid inference, thesis §6.2.3).

    ``predict`` plans once the models have been fitted (before that it acts with the actor alone):

    - ``deterministic=False`` (used while learning) draws the planner's candidates from torch's global
      generator, which SB3 seeds;
    - ``deterministic=True`` draws them from a fixed-seed generator and takes the previous plan (the
      mixture proposal's second source) from ``predict``'s ``state``, so the action is a function of the
      observation, the state and the weights alone, also after save/load
      (:meth:`~sb3_aif.common.planning.ModelScoring.predict`).

    The amortised prior itself is deterministic: the actor's mean action is propagated through the mean of
    the ensemble's mixture prediction (:func:`aif_core.priors.amortised_prior`). Set ``use_planner=False``
    (or call :meth:`predict_amortised`) to act with SAC's actor alone, exactly as SB3's SAC would.

    Adaptive compute (§6.2.6), both rules off by default (the thesis always runs ``n_iterations``):

    - ``kl_tol``: stop iterating once KL(q_i || q_{i-1}) per action dimension is below ``kl_tol`` for every
      state (:class:`aif_core.SequencePlanner`). A mirror-descent step is small when the candidates'
      returns differ little on the scale of beta: when the prior is narrow or already where the model's
      optimum is. So this rule spends fewer iterations as SAC becomes confident and right. Even with
      uniform weights a step has a sampling floor of about 1 / n_candidates per dimension: choose
      ``kl_tol`` well above it (e.g. 5 / n_candidates).
    - ``std_tol``: skip iterative inference (0 iterations, the prior's mean is executed) for every state
      whose amortised spread, averaged over the H x A prior, is below ``std_tol``: the thesis' suggestion
      of a threshold on the standard deviation.

    :param observation_space: 1-D Box of states.
    :param action_space: bounded Box of any shape; actor, model and planner work in SB3's scaled space
        [-1, 1]^A of its A flattened (row-major) dimensions, and ``predict`` reshapes the action.
    :param lr_schedule: SAC's learning-rate schedule (the models are fitted by ``aif_core.training``).
    :param net_arch: SAC's actor and critic hidden sizes (SB3's meaning; default [256, 256]).
    :param activation_fn: SAC's activation.
    :param use_sde: gSDE for SAC's actor; the planner reads its state-dependent std (:meth:`policy_moments`).
    :param log_std_init: SAC's initial log std under gSDE.
    :param use_expln: SAC's ``expln`` under gSDE.
    :param clip_mean: SAC's clip of the actor mean under gSDE.
    :param features_extractor_class: SAC's features extractor (the model reads the raw state vector).
    :param features_extractor_kwargs: its keyword arguments.
    :param normalize_images: SB3's image normalisation (image observations are rejected by CHI).
    :param optimizer_class: SAC's optimizer class.
    :param optimizer_kwargs: its keyword arguments.
    :param n_critics: SAC's number of critics.
    :param share_features_extractor: SAC's sharing of the features extractor.
    :param model_net_arch: hidden sizes of every ensemble member (thesis: 400; default three of 200).
    :param reward_net_arch: hidden sizes of the reward model (thesis: two of 400; default two of 200).
    :param model_activation_fn: ensemble activation (thesis: swish/SiLU); the reward model uses ReLU.
    :param model_optimizer_class: optimizer of the model fits (thesis: Adam), built afresh for each fit;
        ``optimizer_class`` is SAC's.
    :param model_optimizer_kwargs: its keyword arguments, excluding the learning rate (SB3's meaning).
    :param ensemble_size: members E of the ensemble (particles of p(lambda | D), §6.2.3).
    :param objective: the score of a sequence, an :class:`aif_core.Objective`; default ``"reward"``, the
        expected return R_k, so that the mirror-descent weights are exp(R_k / beta) (eq. 6.22-6.23 with
        p(O | s, a) = exp(r)). ``"feef"``/``"efe"`` with ``info_weight > 0`` add the information gain.
    :param horizon: planning horizon H (T = t + H).
    :param n_candidates: sequences K sampled per iteration (eq. 6.21).
    :param n_iterations: most mirror-descent iterations I per step.
    :param n_particles: trajectory samples P per sequence in the expectation of eq. 6.23.
    :param kappa: mirror descent's entropy weight kappa (eq. 6.22); 0 gives MPPI.
    :param beta: mirror descent's inverse step size beta (eq. 6.22), > 0.
    :param momentum: share of the previous mean and std kept at each refit.
    :param kl_tol: early stop on the KL between successive iterates (see above), or None.
    :param std_tol: skip planning where the amortised spread is below this (see above), or None.
    :param relative_beta: c >= 0: temperature max(beta, c x the spread of the candidates' scores).
    :param keep_elites: share of the candidates replaced by the last iteration's best.
    :param proposal: the planner's initial q: ``"amortised"`` (CHI, Algorithm 3: the actor rolled through
        the model) or ``"previous"`` (no prior: the last plan shifted by a step, with the planner's broad
        initial spread, and N(0, 1) at an episode's start; the thesis' MPC baseline, §6.2.5, whose
        optimiser is CHI's iterative component) or ``"mixture"`` (the first iteration draws
        ``proposal_share`` of its candidates from the shifted previous plan and the rest from the
        amortised prior, so that the scores, not the prior, decide which proposal the plan follows).
        Deterministic plans start from N(0, 1) where they use the previous plan.
    :param proposal_share: with ``"mixture"``, the share of the first iteration's candidates drawn from
        the shifted previous plan (default 0.9: a tenth from the actor).
    :param propagation: particle propagation, "mixture", "ts" or "mean" (:mod:`aif_core.rollout`).
    :param terminal_value: add ``gamma ** H`` times SAC's value min_i Q_i(s_H, actor mean) of the imagined
        final state and discount the imagined rewards by ``gamma`` (objective "reward" only); "auto": on
        with the "reward" objective and a proposal that asks the actor, off otherwise (so that "previous"
        stays the planner without SAC).
    :param gamma: SAC's discount, used with ``terminal_value``.
    :param reward_next_state: the learned reward model scores (s_t, a_t, s_{t+1}) instead of (s_t, a_t).
    :param n_elites: members that predict, the best by held-out error after each fit; None: all.
    :param compile_rollout: the imagined rollout and the prior's rollout (eq. 6.25) through
        ``torch.compile`` (:class:`aif_core.CompiledRollout`): True, False, or "auto", which the
        algorithm's ``learn`` decides from its budget (:meth:`aif_core.CompiledRollout.for_planning`).
    :param matmul_dtype: the planner's matmuls in this precision (``"bfloat16"``, ``"float16"``, or None:
        the parameters'; :mod:`aif_core.precision`).
    :param reward_fn: known reward ``fn(s, a, s_next)`` in place of the learned reward model, or None.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        model_net_arch: list[int] | None = None,
        reward_net_arch: list[int] | None = None,
        model_activation_fn: type[nn.Module] = nn.SiLU,
        model_optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        model_optimizer_kwargs: dict[str, Any] | None = None,
        ensemble_size: int = 5,
        objective: Objective | None = None,
        horizon: int = 30,
        n_candidates: int = 700,
        n_iterations: int = 7,
        n_particles: int | None = None,
        kappa: float = 0.0,
        beta: float = 1.0,
        momentum: float = 0.0,
        kl_tol: float | None = None,
        std_tol: float | None = None,
        relative_beta: float = 1.0,
        keep_elites: float = 0.0,
        proposal: str = "mixture",
        proposal_share: float = 0.9,
        propagation: str = "mean",
        terminal_value: bool | str = "auto",
        gamma: float = 0.99,
        reward_next_state: bool = True,
        n_elites: int | None = None,
        compile_rollout: bool | str = "auto",
        matmul_dtype: str | th.dtype | None = None,
        reward_fn: RewardFn | None = None,
    ) -> None:
        given = locals()
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            use_sde,
            log_std_init,
            use_expln,
            clip_mean,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor,
        )
        #: The :data:`PLANNER_ARGUMENTS` this policy was built with, saved with it.
        self.planner_arguments = {name: given[name] for name in PLANNER_ARGUMENTS}
        check_tolerance("kl_tol", kl_tol)  # n_particles is checked with the models
        check_tolerance("std_tol", std_tol)
        self.model_net_arch = hidden_sizes(
            model_net_arch,
            [200, 200, 200],
            "model_net_arch is the hidden sizes of every ensemble member (SAC's actor and critics take "
            "net_arch, the reward model reward_net_arch)",
        )
        self.model_activation_fn = model_activation_fn
        self.ensemble_size = ensemble_size
        self.objective = Objective("reward") if objective is None else objective
        if not self.objective.plans:
            raise ValueError("CHI plans every action: the 'random' objective is not available")
        self.objective.check_state_dim(observation_space.shape[0])
        self.std_tol = std_tol
        if proposal not in PROPOSALS:
            raise ValueError(f"unknown proposal {proposal!r}; choose one of {PROPOSALS}")
        if not 0.0 < proposal_share <= 1.0:
            raise ValueError(f"proposal_share must be in (0, 1], got {proposal_share}")
        self.proposal = proposal
        self.proposal_share = proposal_share
        if terminal_value not in (True, False, "auto"):
            raise ValueError(f"terminal_value must be True, False or 'auto', got {terminal_value!r}")
        if terminal_value == "auto":
            terminal_value = self.objective.name == "reward" and proposal != "previous"
        if terminal_value and self.objective.name != "reward":
            raise ValueError(
                "terminal_value adds SAC's value, a return, to the imagined return: it needs "
                f"objective='reward', got {self.objective.name!r}"
            )
        self.terminal_value = terminal_value
        self.gamma = gamma
        state_dim, action_dim = observation_space.shape[0], get_action_dim(action_space)
        self._build_models(
            state_dim, action_dim, ensemble_size, self.model_net_arch, model_activation_fn,
            reward_net_arch, reward_fn, n_particles, propagation, reward_next_state, n_elites,
            model_optimizer_class, model_optimizer_kwargs, compile_rollout, matmul_dtype,
        )  # fmt: skip
        self.planner = SequencePlanner(
            action_dim,
            horizon,
            n_candidates,
            n_iterations,
            "mirror",
            kappa=kappa,
            beta=beta,
            momentum=momentum,
            kl_tol=kl_tol,
            relative_beta=relative_beta,
            keep_elites=keep_elites,
        )
        #: What the prior rolls through the model: the actor's layers alone where they give its moments, else
        #: the actor's own method. Kept out of the submodules (as TorchRL's losses keep a frozen model), so
        #: that the actor's layers are not in the state dict twice.
        self.__dict__["prior_policy"] = (
            ActorMoments(self.actor) if ActorMoments.reads(self.actor) else self.policy_moments
        )
        #: The terminal value the planner adds (``terminal_value``): the layers alone where they give it, else
        #: the policy's own method; kept out of the submodules for the same reason.
        self.__dict__["value_fn"] = (
            CriticValue(self.actor, self.critic) if CriticValue.reads(self.actor, self.critic) else self.value
        )
        #: Model fits so far: predict plans only once the models were fitted. Not a buffer: SB3 treats every
        #: state-dict tensor as a float weight (its tests perturb them with rand_like), so the count is saved
        #: beside the weights, by :meth:`save` here and as a torch variable by ``CHI.save``.
        self.n_model_fits = th.zeros((), dtype=th.long)
        #: Plan with the model (True) or act with SAC's actor alone (False).
        self.use_planner = True
        #: Statistics of the last plan, for logging: iterations, amortised_std, kl_init_final, time_ms, ...
        self.last_plan: dict[str, float] = {}

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            share_features_extractor=self.share_features_extractor,
            model_net_arch=self.model_net_arch,
            reward_net_arch=self.reward_net_arch,
            model_activation_fn=self.model_activation_fn,
            model_optimizer_class=self.model_optimizer_class,
            model_optimizer_kwargs=self.model_optimizer_kwargs,
            objective=self.objective,
            **self.planner_arguments,
        )
        return data

    def save(self, path: str) -> None:
        """Save the weights and constructor arguments, as SB3 does, and the model-fit count beside them."""
        saved = {"state_dict": self.state_dict(), "data": self._get_constructor_parameters()}
        th.save({**saved, "n_model_fits": int(self.n_model_fits)}, path)

    @classmethod
    def load(cls, path: str, device: th.device | str = "auto") -> CHIPolicy:
        """Load a policy saved by :meth:`save` (SB3's loader, then the model-fit count)."""
        policy = super().load(path, device)
        # weights_only=False as in SB3's loader: the saved constructor arguments hold gymnasium spaces.
        policy.n_model_fits.fill_(th.load(path, weights_only=False).get("n_model_fits", 0))
        return policy

    @property
    def plans(self) -> bool:
        """Whether ``predict`` plans: the planner is on and the models have been fitted."""
        return self.use_planner and int(self.n_model_fits) > 0

    def policy_moments(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and std of the actor's pre-squash Gaussian at (B, S) states, each (B, A); differentiable (the
        prior calls it without gradients, ``distill_loss="nll"`` with them).

        Read from the actor's own distribution object, so under gSDE the std is the state-dependent
        sqrt(latent^2 @ std^2 + eps) SB3 samples with (the marginal over the exploration matrix), and
        without gSDE it is exp(log_std) with SAC's clamp.
        """
        mean, log_std, kwargs = self.actor.get_action_dist_params(states)
        gaussian = self.actor.action_dist.proba_distribution(mean, log_std, **kwargs).distribution
        return gaussian.mean, gaussian.stddev

    def min_q(self, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """SAC's pessimistic value min_i Q_i(s, a) of (M, S) states and (M, A) scaled actions, (M,)."""
        return th.cat(self.critic(states, actions), dim=1).min(dim=1).values

    def value(self, states: th.Tensor) -> th.Tensor:
        """SAC's value of (M, S) states under its actor's mean action: min_i Q_i(s, mu(s)), (M,)."""
        return self.min_q(states, self.actor(states, deterministic=True))

    def amortised_prior(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Initial q(a_{t:T}) of the planner, each (B, H, A): the actor rolled through the ensemble (6.25),
        compiled with the rollout (``compile_rollout``)."""
        return amortised_prior(
            self.ensemble, self.prior_policy, states, self.planner.horizon, rollout=self.compiled_rollout
        )

    def planned_mask(self, init_std: th.Tensor) -> th.Tensor:
        """(B,) which states are planned: all, or with ``std_tol`` those whose mean amortised spread is not
        below it."""
        if self.std_tol is None:
            return th.ones(init_std.shape[0], dtype=th.bool, device=init_std.device)
        return init_std.mean((1, 2)) >= self.std_tol

    @th.no_grad()
    def iterate(
        self,
        states: th.Tensor,
        init_mean: th.Tensor,
        init_std: th.Tensor,
        generator: th.Generator | None = None,
        alternative: tuple[th.Tensor, th.Tensor] | None = None,
    ) -> PlanResult:
        """Iterative inference from a given initial q (eq. 6.22), skipping states below ``std_tol``.

        :param states: (B, S) current states.
        :param init_mean: (B, H, A) initial mean, e.g. from :meth:`amortised_prior`.
        :param init_std: (B, H, A) initial spread.
        :param generator: random generator of the candidate draws (default: torch's global one).
        :param alternative: a second initial (B, H, A) mean and spread from which ``proposal_share`` of the
            first iteration's candidates are drawn (:meth:`aif_core.SequencePlanner.plan`), or None.
        :return: the final q for every state; ``n_iterations`` is 0 when every state was skipped, and
            skipped states keep their initial q, a KL of 0 and a best score of NaN.
        """
        n_batch = states.shape[0]
        planned = self.planned_mask(init_std)
        mean, std = init_mean.clone(), init_std.clone()
        kl = th.zeros(n_batch, device=states.device)
        best = th.full((n_batch,), math.nan, device=states.device, dtype=th.float64)
        if not planned.any():
            return PlanResult(mean, std, 0, kl, best)
        index = planned.nonzero().squeeze(1)
        sub_states = states[index]

        # With a terminal value the imagined rewards are discounted like SAC's; without, the thesis' sum.
        discount, value = (self.gamma, self.value_fn) if self.terminal_value else (1.0, None)

        def score(actions: th.Tensor) -> th.Tensor:
            return self.score_sequences(sub_states, actions, generator, discount, value).score

        if alternative is not None:
            alternative = (alternative[0][index], alternative[1][index])
        result = self.planner.plan(
            score, init_mean[index], init_std[index], generator, alternative, self.proposal_share
        )
        mean[index], std[index], kl[index], best[index] = (
            result.mean,
            result.std,
            result.kl_init_final,
            result.best_score,
        )
        return PlanResult(mean, std, result.n_iterations, kl, best)

    @th.no_grad()
    def plan(self, states: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """First mean action, in [-1, 1]^A, of the CHI plan for each of the (B, S) states (Algorithm 3)."""
        start = time.perf_counter()
        generator = self.planning_generator(deterministic, states.device)
        warm = None
        if self.proposal != "amortised":
            warm = self.warm_started(self.planner, states.shape[0], states.device, deterministic)
        if self.proposal == "previous":
            prior_mean, prior_std = warm
        else:
            prior_mean, prior_std = self.amortised_prior(states)
        alternative = warm if self.proposal == "mixture" else None
        result = self.iterate(states, prior_mean, prior_std, generator, alternative)
        if warm is not None:
            self.keep_plan(result.mean, deterministic)
        planned = self.planned_mask(prior_std)
        warn_non_finite_scores(result.best_score[planned])
        self.last_plan = {
            "iterations": float(result.n_iterations),
            "amortised_std": prior_std.mean().item(),
            "kl_init_final": result.kl_init_final.mean().item(),
            "time_ms": 1e3 * (time.perf_counter() - start),
            "planned_share": planned.float().mean().item(),
        }
        if result.n_iterations > 0:
            # The chosen plan's imagined return (the best candidate's score), to set against the real one.
            self.last_plan["best_score"] = result.best_score[planned].mean().item()
        return result.mean[:, 0]

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        check_finite_observation(observation)
        if not self.plans:
            return self.actor(observation, deterministic)
        return self.plan(observation.float(), deterministic)

    def predict_amortised(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """``predict`` with SAC's actor alone (no model, no planning), as SB3's SAC acts."""
        use_planner, self.use_planner = self.use_planner, False
        try:
            return self.predict(observation, state, episode_start, deterministic)
        finally:
            self.use_planner = use_planner


MlpPolicy = CHIPolicy
