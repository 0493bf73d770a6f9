"""Discrete active inference with Dirichlet learning and Bayesian model reduction (thesis ch. 4).

A POMDP agent with categorical beliefs over states ``s``, a likelihood ``A[o, s] = P(o | s)`` (known, or
learned as a Dirichlet) and an action-conditioned transition tensor ``P(s' | s, u)`` learned as a Dirichlet
with concentrations ``b[u, s', s]`` (columns ``b[u, :, s]`` are distributions over the next state). Every
function is batched over a leading agents axis ``N``, so that hundreds of agents run as one tensor program:
beliefs are (N, S), concentrations (N, U, S, S), likelihoods (N, O, S) or (O, S), actions (N,).

Conventions (and one sign the thesis leaves implicit):

- Novelty (parameter epistemic value, eq. 4.13) is written here as s_tau . W . s_t with
  W = 1 / b - 1 / sum_s' b (elementwise), which is >= 0: the expected information gain that the epistemic
  agent maximises. The thesis prints W = sum^{-1} - b^{-1}, the negative of this, inside -G; with that sign
  novelty would be a cost and the epistemic agent would avoid novel transitions, contrary to the text.
  The same W (as ``-wnorm``) is pymdp's ``spm_wnorm`` and Friston et al. (2017).
- Policies are sequences of ``policy_len`` actions, enumerated; beliefs are rolled forward with the
  Dirichlet means and -G sums over the steps. ``policy_len = 1`` is the thesis' tau = t + 1.
- Zero likelihood entries give log 0 = -inf exactly (no epsilon), so a noiseless likelihood gives one-hot
  posteriors and no spurious counts on impossible transitions.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch as th

#: The action strategies of §4.3.6 (weights in :func:`strategy_weights`).
STRATEGIES = ("efe", "instrumental", "epistemic", "random")


def dirichlet_expected_log(alpha: th.Tensor) -> th.Tensor:
    """E_{Dir(alpha)}[ln theta] = psi(alpha_ij) - psi(sum_i alpha_ij), over axis -2 (eq. 4.8).

    :param alpha: concentrations (..., K, C); each column ``alpha[..., :, c]`` is one Dirichlet.
    :return: expected log probabilities, shaped as ``alpha``.
    """
    return th.digamma(alpha) - th.digamma(alpha.sum(-2, keepdim=True))


def dirichlet_mean(alpha: th.Tensor) -> th.Tensor:
    """E_{Dir(alpha)}[theta], column-normalised over axis -2.

    :param alpha: concentrations (..., K, C).
    :return: probabilities shaped as ``alpha``, each column summing to 1.
    """
    return alpha / alpha.sum(-2, keepdim=True)


def novelty_weights(alpha: th.Tensor) -> th.Tensor:
    """W = 1 / alpha - 1 / sum_i alpha_i (eq. 4.13, sign as in the module note), entries with alpha = 0
    (pruned parameters) weigh 0.

    :param alpha: concentrations (..., K, C).
    :return: non-negative weights shaped as ``alpha``.
    """
    w = 1.0 / alpha - 1.0 / alpha.sum(-2, keepdim=True)
    return th.where(alpha > 0, w, th.zeros_like(w))


def infer_states(
    log_likelihood: th.Tensor, observation: th.Tensor, prior: th.Tensor | None = None
) -> th.Tensor:
    """Posterior over states: phi_s = softmax(ln lambda . o_t + prior) (eq. 4.7-4.8).

    :param log_likelihood: ln P(o | s), (N, O, S) or (O, S); for a learned likelihood its expected log.
    :param observation: observation indices (N,).
    :param prior: log prior over the current state (N, S): ``theta_bar^{u_{t-1}} . phi_{s_{t-1}}`` from
        :func:`transition_log_prior`, or None for a uniform prior (the first step).
    :return: beliefs (N, S).
    """
    log_lik = log_likelihood.expand(observation.shape[0], *log_likelihood.shape[-2:])
    logits = log_lik[th.arange(observation.shape[0]), observation]
    if prior is not None:
        logits = logits + prior
    return th.softmax(logits, -1)


def transition_log_prior(b: th.Tensor, belief: th.Tensor, action: th.Tensor) -> th.Tensor:
    """The mean-field message theta_bar^{u} . phi_{s_{t-1}} of eq. 4.8: digamma expectations of the
    transition Dirichlet of the action taken, applied to the previous belief.

    :param b: transition concentrations (N, U, S, S).
    :param belief: previous beliefs phi_{s_{t-1}} (N, S).
    :param action: previous actions (N,).
    :return: log prior over the current state (N, S).
    """
    cols = (belief.sum(0) > 0).nonzero().squeeze(-1)  # states with belief mass (one when one-hot)
    log_b = dirichlet_expected_log(b[..., cols][th.arange(action.shape[0]), action])
    return th.einsum("nij,nj->ni", log_b, belief[:, cols])


def transition_increment(
    belief: th.Tensor, prev_belief: th.Tensor, lr: float | th.Tensor, b_taken: th.Tensor
) -> th.Tensor:
    """The summand of eq. 4.9, xi * phi_{s_t} phi_{s_{t-1}}^T, zero on pruned entries (b = 0).

    :param belief: current beliefs (N, S).
    :param prev_belief: previous beliefs (N, S).
    :param lr: learning rate xi, a float or an (N,) tensor (0 freezes an agent).
    :param b_taken: the concentrations b^{u_{t-1}} of the actions taken (N, S, S).
    :return: (N, S, S) increments.
    """
    lr = th.as_tensor(lr, dtype=belief.dtype, device=belief.device).expand(belief.shape[0])
    return belief[:, :, None] * prev_belief[:, None, :] * lr[:, None, None] * (b_taken > 0)


def update_transitions(
    b: th.Tensor, belief: th.Tensor, prev_belief: th.Tensor, action: th.Tensor, lr: float | th.Tensor
) -> th.Tensor:
    """Dirichlet learning of the transitions: b^u += xi * phi_{s_t} phi_{s_{t-1}}^T for the action taken
    (eq. 4.9). Entries with b = 0 (pruned) stay 0.

    :param b: concentrations (N, U, S, S).
    :param belief: current beliefs (N, S).
    :param prev_belief: previous beliefs (N, S).
    :param action: actions taken between them (N,).
    :param lr: learning rate xi (thesis: 0.001), a float or an (N,) tensor (0 freezes an agent).
    :return: the updated concentrations (a new tensor).
    """
    idx = (th.arange(action.shape[0], device=b.device), action)
    return b.index_put(idx, transition_increment(belief, prev_belief, lr, b[idx]), accumulate=True)


def likelihood_increment(
    belief: th.Tensor, observation: th.Tensor, lr: float | th.Tensor, a: th.Tensor
) -> th.Tensor:
    """Dirichlet learning of the likelihood (eq. 4.9 for A): the increment xi * o_t phi_{s_t}^T,
    zero on pruned entries.

    :param belief: current beliefs (N, S).
    :param observation: observation indices (N,).
    :param lr: learning rate, a float or an (N,) tensor.
    :param a: likelihood concentrations (N, O, S) or (O, S).
    :return: (N, O, S) increments.
    """
    lr = th.as_tensor(lr, dtype=belief.dtype, device=belief.device).expand(observation.shape[0])
    onehot = th.nn.functional.one_hot(observation, a.shape[-2]).to(belief.dtype)
    return onehot[:, :, None] * belief[:, None, :] * lr[:, None, None] * (a > 0)


def enumerate_policies(n_actions: int, policy_len: int) -> th.Tensor:
    """Every action sequence of length ``policy_len`` (as pymdp's ``policy_len``), (U**L, L) long."""
    if policy_len < 1:
        raise ValueError(f"policy_len must be >= 1, got {policy_len}")
    return th.tensor(list(itertools.product(range(n_actions), repeat=policy_len)), dtype=th.long)


@dataclass
class EFETerms:
    """Per-policy terms of the expected free energy, each (N, P), summed over the policy's steps.

    :param instrumental: sum_tau phi_{o_tau} . rho (eq. 4.12).
    :param novelty: sum_tau phi_{s_tau} . W^{u_tau} . phi_{s_{tau-1}} (eq. 4.13), plus the likelihood's
        novelty phi_{o_tau} . W_A . phi_{s_tau} when the likelihood is learned.
    """

    instrumental: th.Tensor
    novelty: th.Tensor

    def neg_efe(self, novelty_weight: float, instrumental_weight: float) -> th.Tensor:
        """-G = novelty_weight * novelty + instrumental_weight * instrumental (eq. 4.14)."""
        return novelty_weight * self.novelty + instrumental_weight * self.instrumental


def efe_terms(
    belief: th.Tensor,
    b: th.Tensor,
    likelihood: th.Tensor,
    log_preferences: th.Tensor,
    policies: th.Tensor,
    a: th.Tensor | None = None,
) -> EFETerms:
    """Instrumental value and novelty of every policy (eq. 4.11-4.14, summed over tau = t+1..t+L).

    Predictions use the Dirichlet means: Q(s_tau | pi) = E[theta]^{u_tau} Q(s_{tau-1} | pi) and
    Q(o_tau | pi) = A Q(s_tau | pi) (§4.3.5).

    :param belief: current beliefs phi_{s_t} (N, S).
    :param b: transition concentrations (N, U, S, S).
    :param likelihood: P(o | s), (N, O, S) or (O, S) (the Dirichlet mean when learned).
    :param log_preferences: rho = ln P(o), (N, O) or (O,).
    :param policies: action sequences (P, L).
    :param a: likelihood concentrations (N, O, S) when the likelihood is learned, else None.
    :return: the :class:`EFETerms`.
    """
    n = belief.shape[0]
    lik = likelihood.expand(n, *likelihood.shape[-2:])
    w_a = None if a is None else novelty_weights(a)
    rho = log_preferences.expand(n, log_preferences.shape[-1])
    # Policies sharing a prefix share its predictions: roll the unique prefixes of each length, one
    # batched matrix product per action, instead of gathering a transition matrix per policy.
    s = belief[:, None, :]  # (N, K, S) for the K unique prefixes so far (one: the empty prefix)
    instrumental = novelty = belief.new_zeros(n, 1)
    inverse = th.zeros(policies.shape[0], dtype=th.long, device=policies.device)
    for tau in range(policies.shape[1]):
        prefixes, new_inverse = th.unique(policies[:, : tau + 1], dim=0, return_inverse=True)
        parent = th.zeros(prefixes.shape[0], dtype=th.long, device=policies.device)
        parent[new_inverse] = inverse  # each prefix's parent prefix
        # Only the columns of states with belief mass matter (one for a one-hot belief and one step).
        cols = (s.sum((0, 1)) > 0).nonzero().squeeze(-1)
        b_cols = b[..., cols]
        trans, w_b = dirichlet_mean(b_cols), novelty_weights(b_cols)  # (N, U, S, C)
        s_next = belief.new_zeros(n, prefixes.shape[0], belief.shape[-1])
        nov = belief.new_zeros(n, prefixes.shape[0])
        for u in prefixes[:, -1].unique().tolist():
            k = prefixes[:, -1] == u
            prev = s[:, parent[k]][..., cols]  # (N, k, C)
            s_next[:, k] = th.einsum("nij,nkj->nki", trans[:, u], prev)
            nov[:, k] = (s_next[:, k] * th.einsum("nij,nkj->nki", w_b[:, u], prev)).sum(-1)
        o_next = th.einsum("noi,nki->nko", lik, s_next)
        if w_a is not None:
            nov = nov + (o_next * th.einsum("noi,nki->nko", w_a, s_next)).sum(-1)
        instrumental = instrumental[:, parent] + th.einsum("nko,no->nk", o_next, rho)
        novelty = novelty[:, parent] + nov
        s, inverse = s_next, new_inverse
    return EFETerms(instrumental[:, inverse], novelty[:, inverse])


def strategy_weights(strategy: str, delta: float) -> tuple[float, float]:
    """(novelty weight, instrumental weight) of a strategy of §4.3.6: EFE (1, delta) (eq. 4.14-4.15),
    instrumental (0, 1) (eq. 4.16), epistemic (1, 0) (eq. 4.17); random (0, 0).

    :param strategy: one of :data:`STRATEGIES`.
    :param delta: the instrumental weight delta of eq. 4.14 (thesis: 1/10).
    """
    weights = {"efe": (1.0, delta), "instrumental": (0.0, 1.0), "epistemic": (1.0, 0.0), "random": (0.0, 0.0)}
    if strategy not in weights:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
    return weights[strategy]


def action_posterior(neg_efe: th.Tensor, policies: th.Tensor, n_actions: int, precision: float) -> th.Tensor:
    """phi_u = softmax(-G) (eq. 4.10) over policies, marginalised onto their first action.

    :param neg_efe: -G per policy (N, P).
    :param policies: action sequences (P, L).
    :param n_actions: number of actions U.
    :param precision: inverse temperature gamma of the softmax (the thesis uses 1).
    :return: probabilities of the next action (N, U).
    """
    q_pi = th.softmax(precision * neg_efe, -1)
    first = th.nn.functional.one_hot(policies[:, 0], n_actions).to(q_pi.dtype)
    return q_pi @ first


def select_actions(
    q_u: th.Tensor, random: th.Tensor | bool, deterministic: bool, generator: th.Generator | None = None
) -> th.Tensor:
    """Actions from phi_u: the most probable (thesis §4.3.1: "whichever control state was inferred to be
    more likely") or sampled; uniform for agents flagged ``random`` (the random strategy).

    :param q_u: action probabilities (N, U).
    :param random: (N,) bool tensor or a bool: agents that act uniformly at random.
    :param deterministic: argmax instead of sampling.
    :param generator: torch generator for the draws.
    :return: actions (N,) long.
    """
    n, n_actions = q_u.shape
    chosen = q_u.argmax(-1) if deterministic else th.multinomial(q_u, 1, generator=generator).squeeze(-1)
    uniform = th.randint(n_actions, (n,), generator=generator, device=q_u.device)
    random = th.as_tensor(random, device=q_u.device).expand(n)
    return th.where(random, uniform, chosen)


def log_beta(alpha: th.Tensor) -> th.Tensor:
    """ln B(alpha) = sum_i ln Gamma(alpha_i) - ln Gamma(sum_i alpha_i) over axis -2, zero entries left out
    (a pruned parameter leaves the support, as in SPM's ``spm_betaln``).

    :param alpha: concentrations (..., K, C), >= 0.
    :return: (..., C).
    """
    positive = alpha > 0
    safe = th.where(positive, alpha, th.ones_like(alpha))
    return (th.lgamma(safe) * positive).sum(-2) - th.lgamma(alpha.sum(-2))


def bmr_delta_f(prior: th.Tensor, posterior: th.Tensor, reduced_prior: th.Tensor) -> th.Tensor:
    """Change in free energy under a reduced prior, eq. 4.18:
    dF = ln B(phi) + ln B(alpha') - ln B(alpha) - ln B(phi + alpha' - alpha), per Dirichlet column.

    dF = ln p(D | full) - ln p(D | reduced) for the Dirichlet-categorical evidence: dF < 0 means the reduced
    model has more evidence (prune).

    :param prior: prior concentrations alpha (..., K, C).
    :param posterior: posterior concentrations phi (..., K, C).
    :param reduced_prior: reduced prior alpha' (..., K, C).
    :return: dF per column (..., C).
    """
    reduced_post = posterior + reduced_prior - prior
    return log_beta(posterior) + log_beta(reduced_prior) - log_beta(prior) - log_beta(reduced_post)


def prune(
    prior: th.Tensor, posterior: th.Tensor, reduced_value: float = math.exp(-16)
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """Bayesian model reduction of every parameter: shrink each prior entry in turn (§4.4.4), score it with
    eq. 4.18 and prune the entries whose removal lowers the free energy (dF < 0).

    The thesis "sets the value to zero"; with an exact zero any count on that entry makes the data impossible
    under the reduced model (dF = +inf), so the entry is set to ``reduced_value`` (e^-16 by default, the floor
    of SPM and of the thesis' code): entries that received (almost) no counts are pruned. Entries are scored
    one at a time, as in the thesis, and the pruned ones are then shrunk together.

    :param prior: prior concentrations alpha (..., K, C), e.g. b (N, U, S, S).
    :param posterior: posterior concentrations phi, same shape.
    :param reduced_value: the concentration of a removed entry.
    :return: dF of removing each entry alone (shape of ``prior``; +inf for entries already 0), the pruned
        mask, the reduced prior alpha' and the reduced posterior phi + alpha' - alpha of eq. 4.18.
    """
    k = prior.shape[-2]
    eye = th.eye(k, dtype=th.bool, device=prior.device)  # (K_removed, K)
    small = th.full_like(prior, reduced_value)
    # One reduced prior per removed row i: (..., K_removed, K, C).
    reduced = th.where(eye[:, :, None], small[..., None, :, :], prior[..., None, :, :])
    delta = bmr_delta_f(prior[..., None, :, :], posterior[..., None, :, :], reduced)  # (..., K_removed, C)
    delta = th.where(prior > 0, delta, th.full_like(delta, float("inf")))
    pruned = delta < 0
    reduced_prior = th.where(pruned, small, prior)
    return delta, pruned, reduced_prior, posterior + reduced_prior - prior
