"""The policy of :class:`~sb3_aif.DiscreteAIF`: the Dirichlet POMDP (thesis ch. 4) and acting from -G."""

from __future__ import annotations

import math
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
    novelty_weights,
    select_actions,
    strategy_weights,
    transition_increment,
    transition_log_prior,
)
from aif_core.recursive_efe import (
    CountedTransitions,
    preference_value,
    recursive_efe,
    transition_novelty,
)

#: ``discretizer(observation) -> int`` in [0, n_observations) for one (non-vectorised) observation.
Discretizer = Callable[[Any], int]
#: How -G is computed: the backward recursion (:mod:`aif_core.recursive_efe`) or enumerated policies.
PLANNERS = ("recursive", "enumerate")
#: Dense models of at least this many entries (U S^2) back up on their counted entries
#: (:class:`aif_core.recursive_efe.CountedTransitions`): a dense backup of 2^16 float32 entries costs about as
#: much as the counted form's extra operator dispatches (FrozenLake 8x8's 4 x 64 x 64 stays dense, Taxi's
#: 6 x 500 x 500 is counted).
COUNTED_ENTRIES = 1 << 16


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
    :param planner: "recursive": -G of each action over the whole horizon by the backward recursion of
        :mod:`aif_core.recursive_efe`, on the Dirichlet means from each state; "enumerate": every action
        sequence of ``policy_len`` steps (the thesis' ch. 4 setting); None: "enumerate" when
        ``policy_len`` is given, else "recursive".
    :param policy_len: steps of the enumerated policies (1, the default, reproduces the thesis);
        "enumerate" only.
    :param horizon: "recursive" only: None plans without end, discounted, continuing each plan from the
        previous values (at most ``sweeps`` backups per step); an int H plans exactly H steps afresh.
    :param discount: "recursive" only: weight of each further step of the recursion.
    :param sweeps: "recursive" with ``horizon=None``: backups per replanning (they stop early once no value
        moves by more than ``tolerance``).
    :param tolerance: see ``sweeps``.
    :param novelty_scale: factor on the novelty weight of the strategy; None: 0.1 / (S - 1) when
        "recursive" (the novelty (S - 1) / alpha_0 of a transition is then 0.1 / alpha_0), 1 when
        "enumerate".
    :param precision: inverse temperature of phi_u = softmax(-G) (eq. 4.10); math.inf takes the argmax;
        None: inf when "recursive", 1 when "enumerate".
    :param n_states: hidden states S; None: S = O with the identity likelihood (fully observed).
    :param likelihood: a known P(o | s) as an (O, S) array, None for the identity, or "learn".
    :param prior_concentration: initial Dirichlet concentration of every entry; None: 0.1 / S when
        "recursive" (a tenth of a pseudo-count per column, so one visit makes the mean model sharp), 1 when
        "enumerate".
    :param random_prior: draw the initial concentrations uniformly in (0, prior_concentration) (thesis
        §4.3.2 "randomly initialise"), instead of the constant.
    :param log_preferences: rho = ln P(o) as an (O,) array, or None to learn it from rewards: the mean reward
        on arriving at each observation ("enumerate") or of each (state, action) ("recursive").
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        n_observations: int,
        discretizer: Discretizer | None = None,
        strategy: str = "efe",
        instrumental_weight: float = 1.0,
        planner: str | None = None,
        policy_len: int | None = None,
        horizon: int | None = None,
        discount: float = 0.99,
        sweeps: int = 8,
        tolerance: float = 1e-6,
        novelty_scale: float | None = None,
        precision: float | None = None,
        n_states: int | None = None,
        likelihood: np.ndarray | str | None = None,
        prior_concentration: float | None = None,
        random_prior: bool = False,
        log_preferences: np.ndarray | None = None,
    ) -> None:
        super().__init__(observation_space, action_space)
        if planner is None:
            planner = "recursive" if policy_len is None else "enumerate"
        if planner == "recursive" and policy_len is not None:
            raise ValueError("policy_len sets the enumerated policies; pass planner='enumerate' with it")
        policy_len = 1 if policy_len is None else policy_len
        if planner not in PLANNERS:
            raise ValueError(f"unknown planner {planner!r}; choose one of {', '.join(PLANNERS)}")
        if horizon is not None and horizon < 1 or sweeps < 1:
            raise ValueError(f"horizon and sweeps must be >= 1, got horizon={horizon}, sweeps={sweeps}")
        if not 0.0 < discount <= 1.0 or (horizon is None and discount == 1.0):
            raise ValueError(f"discount must be in (0, 1] and < 1 without a horizon, got {discount}")
        recursive = self.recursive = planner == "recursive"
        self.n_observations, self.discretizer = n_observations, discretizer
        self.strategy, self.policy_len = strategy, policy_len
        self.horizon, self.discount, self.sweeps, self.tolerance = horizon, discount, sweeps, tolerance
        self.precision = (math.inf if recursive else 1.0) if precision is None else precision
        n_states = n_observations if n_states is None else n_states
        n_actions = int(action_space.n)
        if novelty_scale is None:
            novelty_scale = 0.1 / max(n_states - 1, 1) if recursive else 1.0
        novelty_weight, instrumental_weight = strategy_weights(strategy, instrumental_weight)
        self.weights = (novelty_weight * novelty_scale, instrumental_weight)
        if prior_concentration is None:
            prior_concentration = 0.1 / n_states if recursive else 1.0
        self.learn_likelihood = isinstance(likelihood, str)
        # Identity likelihood: every belief is one-hot on its observation (eq. 4.7 with ln A = 0 or -inf).
        self.fully_observed = likelihood is None
        # A constant prior and one-hot beliefs: a large model's recursion runs on its counted entries alone.
        large = n_actions * n_states**2 >= COUNTED_ENTRIES
        self.counted = recursive and self.fully_observed and not random_prior and large
        self.prior_concentration = float(prior_concentration)
        self._counts: CountedTransitions | None = None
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
        # The recursion's mean reward of each (state, action), its cached one-step model and its plan; the
        # plan in float32, whose backups run about 4x faster than float64's on CPU (Taxi's 6 x 500 x 500).
        self.register_buffer("action_reward_sum", th.zeros(n_actions, n_states, dtype=th.float64))
        self.register_buffer("action_reward_count", th.zeros(n_actions, n_states, dtype=th.float64))
        self.register_buffer("transitions", dirichlet_mean(self.b).float())
        self.register_buffer("step_value", th.zeros(n_actions, n_states))
        self.register_buffer("value", th.zeros(n_states))
        self.register_buffer("terminal", th.zeros(n_states, dtype=th.bool))
        self.register_buffer("q", th.zeros(n_actions, n_states))
        if recursive:
            self.refresh()
            self.plan()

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
        """Posterior beliefs (N, S) after ``obs`` (eq. 4.7-4.8); a uniform prior without a previous step.
        Fully observed, the posterior is one-hot on the observation whatever the prior."""
        if self.fully_observed:
            return th.nn.functional.one_hot(obs, self.b.shape[-1]).to(th.float64)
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
        if self.fully_observed:  # one entry per env: the observed states index the update directly
            self._learn_observed(prev_belief.argmax(-1), action, obs, reward, weight, mask)
            return
        # Only the entries between states with belief mass change.
        rows, cols = ((x.sum(0) > 0).nonzero().squeeze(-1) for x in (belief, prev_belief))
        index = (action[:, None, None], rows[None, :, None], cols[None, None, :])
        increment = transition_increment(belief[:, rows], prev_belief[:, cols], weight, self.b[index])
        self.b.index_put_(index, increment, True)
        if self.learn_likelihood:
            self.a += likelihood_increment(belief, obs, weight, self.a).sum(0)
        if self.learn_preferences:
            self.reward_sum.index_add_(0, obs[mask], reward[mask].to(th.float64))
            self.reward_count.index_add_(0, obs[mask], th.ones_like(reward[mask], dtype=th.float64))
        if self.recursive:
            seen = prev_belief * mask[:, None].to(th.float64)  # (N, S): the states each action was taken in
            self.action_reward_sum.index_put_((action,), seen * reward[:, None].to(th.float64), True)
            self.action_reward_count.index_put_((action,), seen, True)
            touched = th.zeros_like(self.step_value, dtype=th.bool)
            touched[action] = seen > 0
            self.refresh(touched)

    def _learn_observed(
        self,
        state: th.Tensor,
        action: th.Tensor,
        arrived: th.Tensor,
        reward: th.Tensor,
        weight: th.Tensor,
        mask: th.Tensor,
    ) -> None:
        """:meth:`learn_step` with one-hot beliefs: the same updates, each on the one entry a step changes."""
        index = (action, arrived, state)
        self.b.index_put_(index, weight * (self.b[index] > 0), True)  # pruned entries (b = 0) stay 0
        if self.counted:
            self.counts().add(action[mask], arrived[mask], state[mask], weight[mask])
        if self.learn_preferences:
            self.reward_sum.index_add_(0, arrived[mask], reward[mask].to(th.float64))
            self.reward_count.index_add_(0, arrived[mask], th.ones_like(reward[mask], dtype=th.float64))
        if self.recursive:
            taken = mask.to(th.float64)
            self.action_reward_sum.index_put_((action, state), reward.to(th.float64) * taken, True)
            self.action_reward_count.index_put_((action, state), taken, True)
            self._refresh_columns(action[mask], state[mask])

    def learn_absorbing(self, belief: th.Tensor, lr: float, mask: th.Tensor) -> None:
        """Learn s -> s under every action for the envs in ``mask`` (a terminal observation is absorbing).

        :param belief: beliefs about the terminal state (N, S).
        :param lr: learning rate xi.
        :param mask: (N,) bool, the envs whose episode terminated.
        """
        if not mask.any():
            return
        belief = belief[mask]
        support = (belief.sum(0) > 0).nonzero().squeeze(-1)  # one state per env when fully observed
        held = belief[:, support]
        block = (support[:, None], support[None, :])
        for u in range(self.b.shape[0]):
            b_u = self.b[u]
            entries = b_u[block]
            increment = transition_increment(held, held, lr, entries.expand(len(held), -1, -1))
            b_u[block] = entries + increment.sum(0)
        if self.counted:
            n_actions, ended_states = self.b.shape[0], belief.argmax(-1)
            states = ended_states.repeat(n_actions)
            actions = th.arange(n_actions).repeat_interleave(ended_states.shape[0])
            self.counts().add(actions, states, states, th.full_like(states, lr, dtype=th.float64))
        if self.recursive:
            ended = belief.sum(0) > 0
            self.terminal |= ended
            self.refresh(ended.expand_as(self.step_value))

    def counts(self) -> CountedTransitions:
        """The transition model as its counted entries (``counted`` models only), built from ``b`` when
        first needed (also after loading) and then counted along with it."""
        if self._counts is None:
            self._counts = CountedTransitions.from_concentrations(
                self.b, self.prior_concentration, self.step_value.dtype
            )
        return self._counts

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        self._counts = None  # counted afresh from the loaded concentrations
        return super().load_state_dict(state_dict, strict, assign)

    # --- the recursion's plan ---------------------------------------------------------------------------
    def refresh(self, touched: th.Tensor | None = None) -> None:
        """Recompute the mean transitions and one-step values c(s, u) of the (action, state) columns in
        ``touched`` ((U, S) bool; None: all), the only ones a step's counts change (all of them when the
        likelihood is learned).

        c(s, u) = delta * r(s, u) + novelty weight * novelty (eq. 4.12-4.14 from s_t = e_s, see
        :mod:`aif_core.recursive_efe`); r is the mean reward of (s, u) or, with given preferences, their
        expected value; the likelihood's novelty sum_o A W_A enters per next state.
        """
        if touched is None or self.learn_likelihood:
            touched = th.ones_like(self.step_value, dtype=th.bool)
        self._refresh_columns(*touched.nonzero(as_tuple=True))

    def _refresh_columns(self, u: th.Tensor, s: th.Tensor) -> None:
        """:meth:`refresh` of the columns (u[k], s[k]) (a column may repeat)."""
        columns = self.b[u, :, s].T  # (S', K): one Dirichlet per touched column
        trans = dirichlet_mean(columns)
        self.transitions[u, :, s] = trans.T.to(self.transitions.dtype)
        novelty_weight, instrumental_weight = self.weights
        novelty = transition_novelty(columns)
        if self.learn_likelihood:
            novelty = novelty + trans.T @ (self.likelihood() * novelty_weights(self.a)).sum(0)
        if self.learn_preferences:
            reward = self.action_reward_sum[u, s] / self.action_reward_count[u, s].clamp(min=1.0)
        else:
            reward = preference_value(trans[None], self.likelihood(), self.given_preferences)[0]
        # A terminal state ends the episode: nothing more to gain or learn there, though its learned
        # self-transitions keep a novelty that would otherwise sum to novelty / (1 - discount).
        value = instrumental_weight * reward + novelty_weight * novelty
        self.step_value[u, s] = th.where(self.terminal[s], th.zeros_like(value), value).to(
            self.step_value.dtype
        )

    def plan(self) -> None:
        """-G of every (state, action): ``horizon`` backups afresh, or at most ``sweeps`` backups on from
        the previous values (the model changed by one step's counts, so the plan stays near its fixed
        point). States seen to terminate have one-step values of 0 from then on."""
        warm = self.horizon is None
        self.q, self.value, _ = recursive_efe(
            self.counts() if self.counted else self.transitions,
            self.step_value,
            self.sweeps if warm else self.horizon,
            self.discount,
            self.value if warm else None,
            self.tolerance if warm else 0.0,
        )

    def _planned_neg_efe(self, belief: th.Tensor) -> th.Tensor:
        """-G (N, U) of each first action from the recursion's plan, in expectation over the belief."""
        return belief @ self.q.T.to(belief.dtype)

    def action_probabilities(self, belief: th.Tensor) -> th.Tensor:
        """phi_u (N, U) = softmax(precision * -G) (eq. 4.10): -G of each first action from the recursion's
        plan, in expectation over the belief, or over the enumerated policies, marginalised on the first
        action; the argmax (one-hot) at infinite precision."""
        if self.recursive:
            neg_efe = self._planned_neg_efe(belief)
            if math.isinf(self.precision):
                return th.nn.functional.one_hot(neg_efe.argmax(-1), neg_efe.shape[-1]).to(belief.dtype)
            return th.softmax(self.precision * neg_efe, -1)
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
        if self.recursive and math.isinf(self.precision) and self.strategy != "random":
            return self._planned_neg_efe(belief).argmax(-1)  # phi_u is one-hot: a draw is its argmax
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
