"""Policy of the active-inference agent: it holds the learned models and plans every action.

Data flow of one step (thesis Algorithm 1, §3.4.3): observation -> planner samples action sequences ->
particles propagate through the ensemble -> the objective scores each sequence -> the planner refits -> first
mean action.
"""

from __future__ import annotations

import time
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from aif_core import (
    Objective,
    RewardFn,
    SequencePlanner,
)
from aif_core.rollout import SequenceScores
from aif_core.validation import check_finite_observation, warn_non_finite_scores
from aif_core.value import StateValueModel
from sb3_aif.common.planning import ModelScoring, hidden_sizes

#: AIF's planner and model arguments, listed once. :class:`sb3_aif.AIF` takes each under this name, keeps it
#: as an attribute and hands it to the policy (with ``objective``, which it builds from its objective
#: arguments); :class:`AIFPolicy` keeps what it was given in :attr:`~AIFPolicy.planner_arguments` and saves
#: it with its constructor parameters. Both docstrings document every one (a test checks).
PLANNER_ARGUMENTS = (
    "ensemble_size",
    "horizon",
    "n_candidates",
    "top_k",
    "n_iterations",
    "n_particles",
    "momentum",
    "min_std",
    "keep_elites",
    "propagation",
    "reward_next_state",
    "n_elites",
    "compile_rollout",
    "matmul_dtype",
    "reward_fn",
    "terminal_value",
    "gamma",
)


class AIFPolicy(ModelScoring, BasePolicy):
    """Planning policy over a probabilistic ensemble and a reward model (thesis ch. 3, Algorithm 1).

    ``predict(obs, deterministic=False)`` (used while learning) warm-starts each plan from the previous
    one shifted by a step and draws candidates from torch's global generator, which SB3 seeds.
    ``predict(obs, state, episode_start, deterministic=True)`` warm-starts from the plan in ``state`` (the
    second output of the previous such call; zeros where it is None or ``episode_start`` is true) and
    draws from a fixed-seed generator, so the action is a function of the observation, the state and the
    weights alone (:meth:`~sb3_aif.common.planning.ModelScoring.predict`).

    :param observation_space: 1-D Box of states.
    :param action_space: bounded Box of any shape; the planner works in SB3's scaled space [-1, 1]^A of
        its A flattened (row-major) dimensions, and ``predict`` reshapes the action to the space's shape.
    :param lr_schedule: SB3's learning-rate schedule (the models are fitted by ``aif_core.training``).
    :param net_arch: hidden sizes of every ensemble member, a list (thesis: 400; default three of 200).
        AIF has one ensemble and no actor or critic: SB3's ``dict(pi=..., qf=...)`` raises ``ValueError``.
    :param reward_net_arch: hidden sizes of the reward model (thesis: two of 400).
    :param activation_fn: ensemble activation (thesis: swish/SiLU); the reward model uses ReLU.
    :param optimizer_class: optimizer of the model fits (thesis: Adam), built afresh for each fit.
    :param optimizer_kwargs: its keyword arguments, excluding the learning rate (SB3's meaning).
    :param ensemble_size: members E of the ensemble (particles of q(theta)).
    :param features_extractor_class: SB3's features extractor: only ``FlattenExtractor`` (the identity on
        AIF's 1-D state vectors), accepted so that SB3 code passing it runs; AIF has no network in front of
        its models to put another one in, since the ensemble models the state itself (thesis §3.4.1).
    :param features_extractor_kwargs: its keyword arguments (FlattenExtractor takes none).
    :param objective: the scoring :class:`aif_core.Objective`.
    :param horizon: planning horizon H.
    :param n_candidates: CEM candidates N per iteration.
    :param top_k: CEM elites M.
    :param n_iterations: CEM iterations I.
    :param n_particles: particles P per candidate.
    :param momentum: CEM momentum (share of the previous mean and std kept).
    :param min_std: floor of CEM's refitted spread.
    :param keep_elites: share of the candidates replaced by the last iteration's best (iCEM).
    :param propagation: particle propagation, "mixture", "ts" or "mean" (:mod:`aif_core.rollout`).
    :param reward_next_state: the learned reward model scores (s_t, a_t, s_{t+1}) instead of (s_t, a_t).
    :param n_elites: members that predict, the best by held-out error after each fit; None: all.
    :param compile_rollout: the imagined rollout through ``torch.compile``
        (:class:`aif_core.CompiledRollout`): True, False, or "auto", which the algorithm's ``learn``
        decides from its budget (:meth:`aif_core.CompiledRollout.for_planning`).
    :param matmul_dtype: the planner's matmuls in this precision (``"bfloat16"``, ``"float16"``, or None:
        the parameters'; :mod:`aif_core.precision`).
    :param reward_fn: known reward ``fn(s, a, s_next)`` in place of the learned reward model, or None.
    :param terminal_value: keep a :class:`aif_core.value.StateValueModel` (``value_model``, the reward
        model's hidden sizes) and add its V(s_H), the discounted extrinsic value past the horizon, to
        every imagined trajectory's extrinsic sum once it has been fitted (``value_fits`` > 0).
    :param gamma: the discount of that value's returns.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        reward_net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.SiLU,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        ensemble_size: int = 5,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        objective: Objective | None = None,
        horizon: int = 30,
        n_candidates: int = 700,
        top_k: int = 70,
        n_iterations: int = 7,
        n_particles: int | None = None,
        momentum: float = 0.0,
        min_std: float = 0.0,
        keep_elites: float = 0.0,
        propagation: str = "mean",
        reward_next_state: bool = True,
        n_elites: int | None = None,
        compile_rollout: bool | str = "auto",
        matmul_dtype: str | th.dtype | None = None,
        reward_fn: RewardFn | None = None,
        terminal_value: bool = False,
        gamma: float = 0.99,
    ) -> None:
        given = locals()
        if terminal_value and not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1) for a terminal value, got {gamma}")
        if features_extractor_class is not FlattenExtractor or features_extractor_kwargs:
            raise ValueError(
                f"AIF accepts only features_extractor_class=FlattenExtractor without kwargs, got "
                f"{features_extractor_class!r} with {features_extractor_kwargs!r}: its ensemble predicts the "
                "next state itself (a Gaussian over the state vector), so there is no learned feature layer "
                "in which another extractor could sit"
            )
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
        )
        #: The :data:`PLANNER_ARGUMENTS` this policy was built with, saved with it.
        self.planner_arguments = {name: given[name] for name in PLANNER_ARGUMENTS}
        self.net_arch = hidden_sizes(
            net_arch,
            [200, 200, 200],
            "AIF's net_arch is the hidden sizes of every ensemble member (AIF has no actor or critic to give "
            "pi/qf sizes; the reward model's are reward_net_arch)",
        )
        self.activation_fn = activation_fn
        self.ensemble_size = ensemble_size
        self.objective = Objective() if objective is None else objective
        self.momentum = momentum
        state_dim, action_dim = observation_space.shape[0], get_action_dim(action_space)
        self.objective.check_state_dim(state_dim)
        self._build_models(
            state_dim, action_dim, ensemble_size, self.net_arch, activation_fn, reward_net_arch,
            reward_fn, n_particles, propagation, reward_next_state, n_elites, self.optimizer_class,
            self.optimizer_kwargs, compile_rollout, matmul_dtype,
        )  # fmt: skip
        self.planner = SequencePlanner(
            action_dim, horizon, n_candidates, n_iterations, "cem", top_k, momentum=momentum,
            min_std=min_std, keep_elites=keep_elites,
        )  # fmt: skip
        self.value_model = StateValueModel(state_dim, self.reward_net_arch) if terminal_value else None
        #: Fits of ``value_model`` so far, saved with the weights: an unfitted value adds nothing. A float,
        #: as SB3 takes every state-dict tensor for one (its tests perturb them with ``rand_like``).
        self.register_buffer("value_fits", th.zeros(()))
        #: Statistics of the last plan (time, best candidate's extrinsic and epistemic values), for logging.
        self.last_plan: dict[str, float] = {}

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("normalize_images")  # observations are state vectors, never images
        data.update(
            lr_schedule=self._dummy_schedule,
            net_arch=self.net_arch,
            reward_net_arch=self.reward_net_arch,
            activation_fn=self.activation_fn,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            objective=self.objective,
            **self.planner_arguments,
        )
        return data

    @th.no_grad()
    def plan(self, states: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """First action, in [-1, 1]^A, of the plan for each of the (B, S) states."""
        n_batch = states.shape[0]
        if not self.objective.plans:
            return th.rand(n_batch, self.planner.action_dim, device=states.device) * 2 - 1
        start = time.perf_counter()
        generator = self.planning_generator(deterministic, states.device)
        init_mean, _ = self.warm_started(self.planner, n_batch, states.device, deterministic)
        last: list[SequenceScores] = []

        value = self.value_model if self.value_model is not None and self.value_fits > 0 else None

        def score(actions: th.Tensor) -> th.Tensor:
            last[:] = [self.score_sequences(states, actions, generator, terminal_value=value)]
            return last[0].score

        result = self.planner.plan(score, init_mean, generator=generator)
        warn_non_finite_scores(result.best_score)
        self.keep_plan(result.mean, deterministic)
        best = last[0].score.argmax(1, keepdim=True)
        self.last_plan = {
            "time_ms": 1e3 * (time.perf_counter() - start),
            "extrinsic": last[0].extrinsic.gather(1, best).mean().item(),
            "epistemic": last[0].epistemic.gather(1, best).mean().item(),
            "best_score": result.best_score.mean().item(),
        }
        return result.mean[:, 0]

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        check_finite_observation(observation)
        return self.plan(observation.float(), deterministic)


MlpPolicy = AIFPolicy
