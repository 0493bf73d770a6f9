"""The policy of :class:`~sb3_aif.DiscreteAIF`: the Dirichlet POMDP (thesis ch. 4) and acting from -G."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

from aif_core.discrete import (
    action_posterior,
    dirichlet_expected_log,
    dirichlet_mean,
    efe_terms,
    enumerate_policies,
    infer_states,
    likelihood_increment,
    select_actions,
    strategy_weights,
    transition_increment,
    transition_log_prior,
)

#: ``discretizer(observation) -> int`` in [0, n_observations) for one (non-vectorised) observation.
Discretizer = Callable[[Any], int]


class DiscreteAIFPolicy(BasePolicy):
    """Beliefs, the learned Dirichlet model and action selection of discrete active inference.

    The model (shared by all envs): transition concentrations ``b[u, s', s]``, a known likelihood ``A[o, s]``
    or learned concentrations ``a[o, s]``, and log preferences rho over observations, given or learned as
    the mean reward received on arriving at each observation. The SB3 ``state`` of :meth:`predict` carries
    the beliefs and the last actions between calls (as for recurrent policies).

    :param observation_space: Discrete, or any space when ``discretizer`` is given.
    :param action_space: Discrete.
    :param n_observations: number of discrete observations O.
    :param discretizer: maps one observation to its index, or None for Discrete observations.
    :param strategy: "efe", "instrumental", "epistemic" or "random" (§4.3.6).
    :param instrumental_weight: delta, the weight of instrumental value in EFE (eq. 4.14; thesis 1/10).
    :param policy_len: steps of the enumerated policies (1 reproduces the thesis).
    :param precision: inverse temperature of phi_u = softmax(-G) (eq. 4.10).
    :param n_states: hidden states S; None: S = O with the identity likelihood (fully observed).
    :param likelihood: a known P(o | s) as an (O, S) array, None for the identity, or "learn".
    :param prior_concentration: initial Dirichlet concentration of every entry.
    :param random_prior: draw the initial concentrations uniformly in (0, prior_concentration) (thesis
        §4.3.2 "randomly initialise"), instead of the constant.
    :param log_preferences: rho = ln P(o) as an (O,) array, or None to learn it from rewards.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        n_observations: int,
        discretizer: Discretizer | None = None,
        strategy: str = "efe",
        instrumental_weight: float = 1.0,
        policy_len: int = 1,
        precision: float = 1.0,
        n_states: int | None = None,
        likelihood: np.ndarray | str | None = None,
        prior_concentration: float = 1.0,
        random_prior: bool = False,
        log_preferences: np.ndarray | None = None,
    ) -> None:
        super().__init__(observation_space, action_space)
        self.n_observations, self.discretizer = n_observations, discretizer
        self.strategy, self.policy_len, self.precision = strategy, policy_len, precision
        self.weights = strategy_weights(strategy, instrumental_weight)
        n_states = n_observations if n_states is None else n_states
        n_actions = int(action_space.n)
        self.learn_likelihood = isinstance(likelihood, str)
        if self.learn_likelihood and likelihood != "learn":
            raise ValueError(f"likelihood must be an (O, S) array, None or 'learn', got {likelihood!r}")
        if likelihood is None and n_states != n_observations:
            raise ValueError("the identity likelihood needs n_states == n_observations; pass a likelihood")

        def concentrations(*shape: int) -> th.Tensor:
            if random_prior:
                return th.rand(*shape, dtype=th.float64) * prior_concentration
            return th.full(shape, float(prior_concentration), dtype=th.float64)

        self.register_buffer("b", concentrations(n_actions, n_states, n_states))
        if self.learn_likelihood:
            self.register_buffer("a", concentrations(n_observations, n_states))
        else:
            lik = np.eye(n_observations) if likelihood is None else np.asarray(likelihood, dtype=np.float64)
            if lik.shape != (n_observations, n_states) or not np.allclose(lik.sum(0), 1.0):
                raise ValueError(
                    f"likelihood must be ({n_observations}, {n_states}) with columns summing to 1"
                )
            self.register_buffer("a", th.as_tensor(lik))
            self.register_buffer("log_a", self.a.log())  # fixed: computed once
        self.learn_preferences = log_preferences is None
        rho = th.zeros(n_observations, dtype=th.float64)
        if log_preferences is not None:
            rho = th.as_tensor(np.asarray(log_preferences, dtype=np.float64))
        self.register_buffer("reward_sum", th.zeros(n_observations, dtype=th.float64))
        self.register_buffer("reward_count", th.zeros(n_observations, dtype=th.float64))
        self.register_buffer("given_preferences", rho)
        self.register_buffer("policies", enumerate_policies(n_actions, policy_len))

    # --- the model --------------------------------------------------------------------------------------
    def likelihood(self) -> th.Tensor:
        """P(o | s): the known matrix or the Dirichlet mean."""
        return dirichlet_mean(self.a) if self.learn_likelihood else self.a

    def log_likelihood(self) -> th.Tensor:
        """ln P(o | s), or E[ln A] under the learned Dirichlet (eq. 4.8)."""
        return dirichlet_expected_log(self.a) if self.learn_likelihood else self.log_a

    def log_preferences(self) -> th.Tensor:
        """rho: given, or the mean reward on arriving at each observation (0 where none was seen yet)."""
        if not self.learn_preferences:
            return self.given_preferences
        return self.reward_sum / self.reward_count.clamp(min=1.0)

    def observation_index(self, observation: Any) -> th.Tensor:
        """Observation indices (N,) of a batch of observations."""
        if self.discretizer is None:
            return th.as_tensor(np.asarray(observation), dtype=th.long).reshape(-1)
        return th.tensor([self.discretizer(o) for o in observation], dtype=th.long)

    # --- inference, learning, acting --------------------------------------------------------------------
    def infer(
        self, obs: th.Tensor, prev_belief: th.Tensor | None, prev_action: th.Tensor | None
    ) -> th.Tensor:
        """Posterior beliefs (N, S) after ``obs`` (eq. 4.7-4.8); a uniform prior without a previous step."""
        prior = None
        if prev_belief is not None and prev_action is not None:
            b = self.b.expand(obs.shape[0], *self.b.shape)
            prior = transition_log_prior(b, prev_belief, prev_action)
        return infer_states(self.log_likelihood(), obs, prior)

    def learn_step(
        self,
        belief: th.Tensor,
        prev_belief: th.Tensor,
        action: th.Tensor,
        obs: th.Tensor,
        reward: th.Tensor,
        lr: float,
        mask: th.Tensor,
    ) -> None:
        """Dirichlet updates of every env's transition (eq. 4.9), likelihood and preference statistics.

        :param mask: (N,) bool, envs whose transition counts (False after a reset: no transition).
        """
        weight = lr * mask.to(th.float64)
        self.b.index_put_((action,), transition_increment(belief, prev_belief, weight, self.b[action]), True)
        if self.learn_likelihood:
            self.a += likelihood_increment(belief, obs, weight, self.a).sum(0)
        if self.learn_preferences:
            self.reward_sum.index_add_(0, obs[mask], reward[mask].to(th.float64))
            self.reward_count.index_add_(0, obs[mask], th.ones_like(reward[mask], dtype=th.float64))

    def learn_absorbing(self, belief: th.Tensor, lr: float, mask: th.Tensor) -> None:
        """Learn s -> s under every action for the envs in ``mask`` (a terminal observation is absorbing).

        :param belief: beliefs about the terminal state (N, S).
        :param lr: learning rate xi.
        :param mask: (N,) bool, the envs whose episode terminated.
        """
        if not mask.any():
            return
        belief = belief[mask]
        for u in range(self.b.shape[0]):
            self.b[u] += transition_increment(
                belief, belief, lr, self.b[u].expand(belief.shape[0], -1, -1)
            ).sum(0)

    def action_probabilities(self, belief: th.Tensor) -> th.Tensor:
        """phi_u (N, U): softmax of -G over the enumerated policies, marginalised on the first action."""
        n = belief.shape[0]
        terms = efe_terms(
            belief,
            self.b.expand(n, *self.b.shape),
            self.likelihood(),
            self.log_preferences(),
            self.policies,
            self.a.expand(n, *self.a.shape) if self.learn_likelihood else None,
        )
        return action_posterior(
            terms.neg_efe(*self.weights), self.policies, int(self.action_space.n), self.precision
        )

    def act(self, belief: th.Tensor, deterministic: bool) -> th.Tensor:
        """Actions (N,) for beliefs (N, S): argmax or a draw of phi_u; uniform for the "random" strategy."""
        return select_actions(self.action_probabilities(belief), self.strategy == "random", deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self.act(self.infer(observation.long().reshape(-1), None, None), deterministic)

    def predict(
        self,
        observation: Any,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for observations; ``state`` = (beliefs, last actions) from the previous call carries the
        filter's prior (eq. 4.7), ``episode_start`` drops it for envs that were reset.

        :param observation: one observation or a batch (as SB3's ``predict``).
        :param state: the returned state of the previous call, or None (uniform prior).
        :param episode_start: (N,) bool, envs whose episode starts with this observation.
        :param deterministic: argmax of phi_u instead of a draw.
        :return: actions and the new state.
        """
        single = self.discretizer is None and np.ndim(observation) == 0
        if self.discretizer is not None:
            single = np.shape(observation) == self.observation_space.shape
            observation = [observation] if single else observation
        obs = self.observation_index(observation)
        with th.no_grad():
            prev_belief = prev_action = None
            if state is not None:
                prev_belief, prev_action = th.as_tensor(state[0]), th.as_tensor(state[1]).long()
            belief = self.infer(obs, prev_belief, prev_action)
            if prev_belief is not None and episode_start is not None:
                fresh = self.infer(obs, None, None)
                belief = th.where(th.as_tensor(episode_start, dtype=th.bool)[:, None], fresh, belief)
            actions = self.act(belief, deterministic)
        out = actions.numpy()
        return (out[0] if single else out), (belief.numpy(), actions.numpy())
