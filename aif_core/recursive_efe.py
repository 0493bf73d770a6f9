"""Expected free energy over a whole horizon: the backward recursion of sophisticated inference.

Thesis ch. 4 scores enumerated action sequences (:func:`aif_core.discrete.efe_terms`), whose number grows as
U^L. Sophisticated inference (Friston et al. 2021, "Sophisticated inference", Neural Computation 33)
instead defines the expected free energy of an action as its own one-step terms plus the expected free
energy of the best next action, which on a fully observed (identity-likelihood) model is a backward
recursion over states of the learned Dirichlet model. Written as values (-G, larger is better):

    q_1(s, u) = c(s, u)
    q_h(s, u) = c(s, u) + discount * sum_s' E[theta]^u[s', s] max_u' q_{h-1}(s', u')

with the one-step value of eq. 4.14 taken from state s,

    c(s, u) = instrumental_weight * r(s, u) + novelty_weight * sum_s' E[theta]^u[s', s] W^u[s', s],

where r(s, u) is the instrumental value (a learned mean reward, or the preferences
sum_s' E[theta]^u[s', s] sum_o A[o, s'] rho[o] of eq. 4.12) and W the novelty weights of eq. 4.13, so the
novelty of (s, u) is eq. 4.13 with one-hot beliefs s_t = e_s. The inner rule is a hard max over the next
action (the precision -> inf limit of sophisticated inference's softmax-weighted expectation); the first
action is then chosen by phi_u = softmax(gamma * q) as in eq. 4.10. At h = 1 the recursion is the thesis'
one-step -G; with ``novelty_weight = 0`` and ``discount < 1`` its limit is value iteration's fixed point.

Every tensor may carry leading batch axes: concentrations (..., U, S, S) with columns ``b[..., u, :, s]``
over the next state, values (..., U, S), state values (..., S). A model that puts the same prior
concentration on every entry and has counted few transitions can instead be given as
:class:`CountedTransitions`, whose backups cost the counted entries rather than U S^2.
"""

from __future__ import annotations

import torch as th

from aif_core.discrete import dirichlet_mean, novelty_weights


def transition_novelty(b: th.Tensor) -> th.Tensor:
    """Novelty of every (state, action): sum_s' E[theta]^u[s', s] W^u[s', s] (eq. 4.13 from s_t = e_s).

    For a column with K non-zero concentrations summing to alpha_0 this is (K - 1) / alpha_0, so it fades
    as the transition is counted.

    :param b: transition concentrations (..., U, S, S).
    :return: (..., U, S).
    """
    return (dirichlet_mean(b) * novelty_weights(b)).sum(-2)


def preference_value(transitions: th.Tensor, likelihood: th.Tensor, log_preferences: th.Tensor) -> th.Tensor:
    """Instrumental value of every (state, action) under preferences over observations (eq. 4.12 from
    s_t = e_s): sum_s' P(s' | s, u) sum_o A[o, s'] rho[o].

    :param transitions: P(s' | s, u) as (..., U, S, S).
    :param likelihood: P(o | s) as (O, S).
    :param log_preferences: rho = ln P(o), (O,).
    :return: (..., U, S).
    """
    return th.einsum("...uij,i->...uj", transitions, likelihood.T @ log_preferences)


class CountedTransitions:
    """The Dirichlet means of a transition model with the same prior concentration c0 on every entry and a
    few counted entries n^u[s', s] (a fully observed agent counts one entry a step):

        E[theta]^u[s', s] = (c0 + n^u[s', s]) / alpha_0^u(s),   alpha_0^u(s) = S c0 + sum_s' n^u[s', s],

    so that sum_s' E[theta]^u[s', s] v(s') = (c0 sum_s' v(s') + sum_{counted s'} n^u[s', s] v(s')) /
    alpha_0^u(s) costs O(counted entries + U S) instead of the dense O(U S^2) (Taxi: 6 x 500 x 500 dense
    against a few thousand counted entries).

    :param n_actions: U.
    :param n_states: S.
    :param prior: c0, the prior concentration of every entry.
    :param dtype: dtype of the expectations (the plan's); the counts are kept in float64.
    """

    def __init__(self, n_actions: int, n_states: int, prior: float, dtype: th.dtype = th.float32) -> None:
        self.n_actions, self.n_states, self.prior, self.dtype = n_actions, n_states, float(prior), dtype
        self.source = th.zeros(0, dtype=th.long)  # u * S + s of each counted entry
        self.target = th.zeros(0, dtype=th.long)  # its s'
        self.count = th.zeros(0, dtype=th.float64)
        self._index: dict[int, int] = {}
        self._weights: tuple[th.Tensor, th.Tensor] | None = None

    @classmethod
    def from_concentrations(
        cls, b: th.Tensor, prior: float, dtype: th.dtype = th.float32
    ) -> CountedTransitions:
        """The counted entries b - c0 of concentrations b (U, S, S) that started at ``prior`` everywhere."""
        n_actions, n_states, _ = b.shape
        counted = cls(n_actions, n_states, prior, dtype)
        u, s_next, s = (b != prior).nonzero(as_tuple=True)
        counted.add(u, s_next, s, b[u, s_next, s] - prior)
        return counted

    def add(self, action: th.Tensor, next_state: th.Tensor, state: th.Tensor, count: th.Tensor) -> None:
        """Count ``count`` more transitions s -> s' under u, for each (u, s', s) of the (K,) arguments."""
        S = self.n_states
        source = action * S + state
        entries, fresh = [], []
        for k, key in enumerate((source * S + next_state).tolist()):
            if key not in self._index:  # a new entry, from zero
                self._index[key] = len(self._index)
                fresh.append(k)
            entries.append(self._index[key])
        if fresh:
            new = th.tensor(fresh, dtype=th.long)
            self.source = th.cat([self.source, source[new]])
            self.target = th.cat([self.target, next_state[new]])
            self.count = th.cat([self.count, th.zeros(len(fresh), dtype=th.float64)])
        self.count.index_add_(0, th.tensor(entries, dtype=th.long), count.to(th.float64))
        self._weights = None

    def dense(self) -> th.Tensor:
        """The means as a dense (U, S, S) tensor (for checks; the backups never build it)."""
        U, S = self.n_actions, self.n_states
        b = th.full((U * S, S), self.prior, dtype=th.float64)
        b.index_put_((self.source, self.target), self.count, accumulate=True)
        return (b / b.sum(-1, keepdim=True)).view(U, S, S).transpose(-1, -2).to(self.dtype)

    def expectation(self, value: th.Tensor) -> th.Tensor:
        """sum_s' E[theta]^u[s', s] v(s') for every (u, s): (U, S) from state values (S,)."""
        if self._weights is None:
            U, S = self.n_actions, self.n_states
            total = th.full((U * S,), S * self.prior, dtype=th.float64).index_add_(0, self.source, self.count)
            self._weights = (
                (self.prior / total).to(self.dtype),
                (self.count / total[self.source]).to(self.dtype),
            )
        prior_share, weights = self._weights
        out = prior_share * value.sum(-1)
        out.index_add_(0, self.source, weights * value[self.target])
        return out.view(self.n_actions, self.n_states)


def backup(
    transitions: th.Tensor | CountedTransitions, step_value: th.Tensor, value: th.Tensor, discount: float
) -> th.Tensor:
    """One step of the recursion: q(s, u) = c(s, u) + discount * sum_s' P(s' | s, u) v(s').

    :param transitions: P(s' | s, u) as (..., U, S, S), or :class:`CountedTransitions` (no batch axes).
    :param step_value: c(s, u), (..., U, S).
    :param value: v(s') = max_u' q(s', u') of the next step, (..., S).
    :param discount: weight of the next step's value (1 in the thesis' sums; < 1 for an unbounded horizon).
    :return: q (..., U, S).
    """
    if isinstance(transitions, CountedTransitions):
        return th.add(step_value, transitions.expectation(value), alpha=discount)
    # A batched vector-matrix product (BLAS gemv); the equivalent einsum is several times slower on CPU.
    return th.add(step_value, (value[..., None, None, :] @ transitions).squeeze(-2), alpha=discount)


def recursive_efe(
    transitions: th.Tensor | CountedTransitions,
    step_value: th.Tensor,
    horizon: int,
    discount: float = 1.0,
    value: th.Tensor | None = None,
    tolerance: float = 0.0,
) -> tuple[th.Tensor, th.Tensor, int]:
    """-G of every (state, first action) over ``horizon`` steps by the backward recursion (module note).

    With a ``value`` from an earlier plan the recursion continues from it (a warm start: the model changed
    little, so a few backups bring it back to the fixed point); the loop stops early once no state value
    moves by more than ``tolerance``.

    :param transitions: P(s' | s, u) as (..., U, S, S) (the Dirichlet means), or
        :class:`CountedTransitions`.
    :param step_value: c(s, u) as (..., U, S).
    :param horizon: the most backups (the look-ahead, in steps, from ``value = 0``).
    :param discount: weight of each further step.
    :param value: state values (..., S) to continue from, or None for 0 (a plan of exactly ``horizon``).
    :param tolerance: stop when max |v_h - v_{h-1}| <= tolerance (0: run every backup).
    :return: q (..., U, S), v = max_u q (..., S) and the number of backups run.
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    v = th.zeros_like(step_value[..., 0, :]) if value is None else value
    backups = 0
    while backups < horizon:
        q = backup(transitions, step_value, v, discount)
        v_next, backups = q.amax(-2), backups + 1
        converged = th.allclose(v_next, v, rtol=0.0, atol=tolerance)  # max |v_next - v| <= tolerance
        v = v_next
        if converged:
            break
    return q, v, backups
