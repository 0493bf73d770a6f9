"""What both planning policies (AIF's and CHI's) do with their models, written once."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th

from aif_core import (
    CompiledRollout,
    GaussianEnsemble,
    Objective,
    RewardFn,
    RewardModel,
    SequencePlanner,
    check_matmul_dtype,
    score_sequences,
    shift_plan,
)
from aif_core.rollout import SequenceScores, ValueFn, resolve_particles

#: Seed of the generator behind ``predict(..., deterministic=True)``: the same observation, state and weights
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
    """Mixin for a policy holding ``ensemble``, ``reward_model`` (or a ``reward_fn``), ``objective``,
    ``n_particles``, ``propagation`` and a ``planner``: the imagination reward, sequence scores, the
    planning generator, the warm starts (a deterministic ``predict``'s in its ``state``) and the models'
    optimizer."""

    ensemble: GaussianEnsemble
    reward_model: RewardModel | None
    reward_net_arch: list[int]
    model_optimizer_class: type[th.optim.Optimizer]
    model_optimizer_kwargs: dict[str, Any]
    reward_fn: RewardFn | None
    objective: Objective
    n_particles: int
    propagation: str
    compiled_rollout: CompiledRollout | None
    matmul_dtype: th.dtype | None
    planner: SequencePlanner

    def _build_models(
        self,
        state_dim: int,
        action_dim: int,
        ensemble_size: int,
        net_arch: list[int],
        activation_fn: type[th.nn.Module],
        reward_net_arch: list[int] | None,
        reward_fn: RewardFn | None,
        n_particles: int | None,
        propagation: str = "mixture",
        reward_next_state: bool = False,
        n_elites: int | None = None,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        compile_rollout: bool | str = False,
        matmul_dtype: str | th.dtype | None = None,
    ) -> None:
        """Set ``ensemble`` (``n_elites`` of its ``ensemble_size`` members predict), ``reward_model`` (None
        when ``reward_fn`` is given; a model of the state reached with ``reward_next_state``),
        ``reward_net_arch`` (None: two layers of 200), ``reward_fn``, ``n_particles`` (None: one per
        predicting member, or 1 for the mixture) and ``propagation`` (``ValueError`` unless they fit the
        ensemble, :func:`aif_core.rollout.resolve_particles`), and ``model_optimizer_class`` and
        ``model_optimizer_kwargs``, the model fits' optimizer and its keyword arguments but the learning
        rate (SB3's meaning of ``optimizer_kwargs``), and ``compiled_rollout``, the compiled imagined
        rollout with ``compile_rollout=True`` (``ValueError`` for the mixture, which has none), else None
        (with "auto" until the algorithm's ``learn`` decides), and
        ``matmul_dtype``, the dtype of the planner's matmuls or None (:func:`aif_core.check_matmul_dtype`)."""
        self.ensemble = GaussianEnsemble(
            state_dim, action_dim, ensemble_size, net_arch, activation_fn, n_elites=n_elites
        )
        self.n_particles = resolve_particles(n_particles, propagation, self.ensemble.n_members)
        self.propagation = propagation
        self.compiled_rollout = CompiledRollout.for_planning(compile_rollout, propagation)
        self.matmul_dtype = check_matmul_dtype(matmul_dtype)
        self.reward_net_arch = hidden_sizes(
            reward_net_arch, [200, 200], "reward_net_arch is the reward model's"
        )
        self.reward_fn = reward_fn
        self.reward_model = (
            None
            if reward_fn is not None
            else RewardModel(state_dim, action_dim, self.reward_net_arch, next_state=reward_next_state)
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
            self.propagation, discount, terminal_value, self.compiled_rollout, self.matmul_dtype,
        )  # fmt: skip

    #: The last learning-time plan's mean shifted by a step, per env, the next one's initial mean (None:
    #: none yet).
    _warm_start: th.Tensor | None = None
    #: While a deterministic ``predict`` runs: the warm start it was given (from its ``state``), then the
    #: plan it returns as the next ``state``.
    _given_start: th.Tensor | None = None
    _kept_plan: th.Tensor | None = None

    def predict(
        self,
        observation: Any,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``; a deterministic plan warm-starts from ``state`` as a recurrent policy's does.

        Learning-time plans (``deterministic=False``) warm-start from the policy's own previous plan. A
        deterministic plan starts from the plan in ``state``, the second output of the previous
        deterministic ``predict``: its (n_envs, H, A) mean shifted by a step, as a 1-tuple. It starts from
        zeros where ``state`` is None or ``episode_start`` is true, so that the action is a function of the
        observation, the state and the weights alone. SB3's ``evaluate_policy`` (and so ``EvalCallback``)
        passes both along, so its episodes plan as the learning ones do.
        """
        if not deterministic:
            return super().predict(observation, state, episode_start, deterministic)
        self._given_start = self._start_from(state, episode_start)
        self._kept_plan = None
        try:
            actions, _ = super().predict(observation, state, episode_start, deterministic)
            kept = self._kept_plan
        finally:
            self._given_start = self._kept_plan = None
        return actions, None if kept is None else (kept.cpu().numpy(),)

    def _start_from(
        self, state: tuple[np.ndarray, ...] | None, episode_start: np.ndarray | None
    ) -> th.Tensor | None:
        """The warm start in a deterministic ``predict``'s ``state``, zero where ``episode_start``; None
        without a state. ``ValueError`` for a state that is not one this policy returned."""
        if state is None:
            return None
        shape = (self.planner.horizon, self.planner.action_dim)
        if not (isinstance(state, tuple) and len(state) == 1 and np.shape(state[0])[1:] == shape):
            raise ValueError(
                f"state must be the second output of this policy's deterministic predict, a 1-tuple of an "
                f"(n_envs, {shape[0]}, {shape[1]}) plan, or None; got {type(state).__name__}"
            )
        start = th.as_tensor(np.array(state[0], dtype=np.float32), device=self.device)
        if episode_start is not None:
            start[th.as_tensor(np.asarray(episode_start, dtype=bool).reshape(-1), device=self.device)] = 0.0
        return start

    def warm_started(
        self, planner: SequencePlanner, n_batch: int, device: th.device, deterministic: bool
    ) -> tuple[th.Tensor, th.Tensor]:
        """The planner's prior-free initial q (:meth:`aif_core.SequencePlanner.initial`) with its mean
        replaced by the warm start, the previous plan shifted by a step (zeros after an episode's end): for
        learning-time plans the policy's own, for deterministic ones the one ``predict`` was given."""
        mean, std = planner.initial(n_batch, device)
        if deterministic and self._given_start is not None:
            if self._given_start.shape[0] != n_batch:
                raise ValueError(
                    f"state holds the plans of {self._given_start.shape[0]} envs, the observation "
                    f"{n_batch}: pass the state that predict returned for these envs"
                )
            mean = self._given_start.to(device)
        elif not deterministic and self._warm_start is not None and self._warm_start.shape[0] == n_batch:
            mean = self._warm_start
        return mean, std

    def keep_plan(self, plan_mean: th.Tensor, deterministic: bool) -> None:
        """Keep a plan's (B, H, A) mean, shifted by a step, as the next warm start: a learning-time plan's
        in the policy, a deterministic one's for ``predict`` to return as its state."""
        if deterministic:
            self._kept_plan = shift_plan(plan_mean)
        else:
            self._warm_start = shift_plan(plan_mean)

    def reset_plans(self, mask: th.Tensor | None = None) -> None:
        """Forget the warm start of the environments in ``mask`` (all when None), e.g. at episode ends."""
        if self._warm_start is None or mask is None:
            self._warm_start = None
        else:
            self._warm_start[mask.to(self._warm_start.device)] = 0.0

    @staticmethod
    def planning_generator(deterministic: bool, device: th.device) -> th.Generator | None:
        """A fixed-seed generator for deterministic plans; None (torch's global, SB3-seeded) otherwise."""
        return th.Generator(device=device).manual_seed(DETERMINISTIC_SEED) if deterministic else None
