"""aif_core.discrete against hand-worked 2-state cases, Monte Carlo and the Dirichlet evidence itself."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th

from aif_core.discrete import (
    action_posterior,
    bmr_delta_f,
    dirichlet_expected_log,
    efe_terms,
    enumerate_policies,
    infer_states,
    novelty_weights,
    prune,
    strategy_weights,
    transition_log_prior,
    update_transitions,
)

D = th.float64


def test_expected_log_matches_monte_carlo() -> None:
    alpha = th.tensor([[0.7, 2.0], [1.5, 0.4]], dtype=D)
    samples = th.distributions.Dirichlet(alpha.T).sample((200_000,))  # (n, column, k)
    mc = samples.log().mean(0).T
    assert th.allclose(dirichlet_expected_log(alpha), mc, atol=0.02)


def test_filter_hand_worked() -> None:
    # eq. 4.7-4.8 for one agent: phi = softmax(ln A[o] + E[ln B^u] phi_prev).
    a = th.tensor([[0.8, 0.3], [0.2, 0.7]], dtype=D)
    b = th.tensor([[[[2.0, 1.0], [1.0, 3.0]], [[1.0, 1.0], [1.0, 1.0]]]], dtype=D)  # (1, U, S', S)
    prev = th.tensor([[0.6, 0.4]], dtype=D)
    prior = transition_log_prior(b, prev, th.tensor([0]))
    psi = lambda x: float(th.digamma(th.tensor(x, dtype=D)))  # noqa: E731
    hand = [
        0.6 * (psi(2) - psi(3)) + 0.4 * (psi(1) - psi(4)),
        0.6 * (psi(1) - psi(3)) + 0.4 * (psi(3) - psi(4)),
    ]
    assert th.allclose(prior, th.tensor([hand], dtype=D))
    post = infer_states(a.log(), th.tensor([0]), prior)
    logits = np.log([0.8, 0.3]) + np.array(hand)
    assert np.allclose(post.numpy(), np.exp(logits) / np.exp(logits).sum())
    # No prior: the likelihood alone; exact zeros stay zero.
    assert th.equal(
        infer_states(th.eye(2, dtype=D).log(), th.tensor([1]), None), th.tensor([[0.0, 1.0]], dtype=D)
    )


def test_dirichlet_update_only_touches_the_action_taken() -> None:
    b = th.ones(2, 2, 2, 2, dtype=D)
    s, prev = th.tensor([[0.9, 0.1], [0.0, 1.0]], dtype=D), th.tensor([[1.0, 0.0], [0.5, 0.5]], dtype=D)
    new = update_transitions(b, s, prev, th.tensor([1, 0]), 0.1)
    assert th.allclose(new[0, 1], 1 + 0.1 * th.tensor([[0.9, 0.0], [0.1, 0.0]], dtype=D))
    assert th.equal(new[0, 0], b[0, 0]) and th.equal(new[1, 1], b[1, 1])
    assert th.allclose(new[1, 0], 1 + 0.1 * th.tensor([[0.0, 0.0], [0.5, 0.5]], dtype=D))


def _numpy_efe(belief, b, lik, rho, policy, a=None):
    """An independent loop: roll the Dirichlet means, sum o.rho and s'.W.s (and o.W_A.s') per step."""
    s, ins, nov = belief.copy(), 0.0, 0.0
    for u in policy:
        t = b[u] / b[u].sum(0, keepdims=True)
        w = 1 / b[u] - 1 / b[u].sum(0, keepdims=True)
        s_next = t @ s
        nov += sum(s_next[i] * w[i, j] * s[j] for i in range(2) for j in range(2))
        o = lik @ s_next
        ins += o @ rho
        if a is not None:
            w_a = 1 / a - 1 / a.sum(0, keepdims=True)
            nov += sum(o[i] * w_a[i, j] * s_next[j] for i in range(2) for j in range(2))
        s = s_next
    return ins, nov


@pytest.mark.parametrize("policy_len", [1, 3])
def test_efe_terms_match_an_independent_loop(policy_len: int) -> None:
    gen = th.Generator().manual_seed(0)
    b = th.rand(3, 2, 2, 2, generator=gen, dtype=D) + 0.2
    belief = th.softmax(th.randn(3, 2, generator=gen, dtype=D), -1)
    lik = th.tensor([[0.9, 0.2], [0.1, 0.8]], dtype=D)
    rho = th.tensor([0.0, -2.0], dtype=D)
    policies = enumerate_policies(2, policy_len)
    terms = efe_terms(belief, b, lik, rho, policies)
    assert terms.instrumental.shape == (3, 2**policy_len)
    for n in range(3):
        for p, pol in enumerate(policies.tolist()):
            ins, nov = _numpy_efe(belief[n].numpy(), b[n].numpy(), lik.numpy(), rho.numpy(), pol)
            assert terms.instrumental[n, p].item() == pytest.approx(ins)
            assert terms.novelty[n, p].item() == pytest.approx(nov)


def test_learned_likelihood_adds_its_novelty() -> None:
    gen = th.Generator().manual_seed(1)
    b = th.rand(2, 2, 2, 2, generator=gen, dtype=D) + 0.2
    a = th.rand(2, 2, 2, generator=gen, dtype=D) + 0.5
    belief = th.tensor([[0.3, 0.7], [1.0, 0.0]], dtype=D)
    rho = th.tensor([-1.0, 0.0], dtype=D)
    policies = enumerate_policies(2, 2)
    lik = a / a.sum(-2, keepdim=True)
    terms = efe_terms(belief, b, lik, rho, policies, a=a)
    for n in range(2):
        for p, pol in enumerate(policies.tolist()):
            args = (belief[n].numpy(), b[n].numpy(), lik[n].numpy(), rho.numpy(), pol, a[n].numpy())
            ins, nov = _numpy_efe(*args)
            assert terms.instrumental[n, p].item() == pytest.approx(ins)
            assert terms.novelty[n, p].item() == pytest.approx(nov)


def test_one_step_efe_hand_worked() -> None:
    # b^run = [[3, 1], [1, 1]]: from s=0, E[theta] = (0.75, 0.25), W = (1/3 - 1/4, 1 - 1/4).
    b = th.tensor([[[[3.0, 1.0], [1.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]]]], dtype=D)
    belief, rho = th.tensor([[1.0, 0.0]], dtype=D), th.tensor([0.0, -16.0], dtype=D)
    terms = efe_terms(belief, b, th.eye(2, dtype=D), rho, enumerate_policies(2, 1))
    assert terms.novelty[0, 0].item() == pytest.approx(0.75 * (1 / 3 - 1 / 4) + 0.25 * (1 - 1 / 4))
    assert terms.novelty[0, 1].item() == pytest.approx(0.5 * 0.5 + 0.5 * 0.5)
    assert terms.instrumental[0].tolist() == pytest.approx([-4.0, -8.0])
    neg = terms.neg_efe(*strategy_weights("efe", 0.1))
    assert neg[0].tolist() == pytest.approx([0.25 - 0.4, 0.5 - 0.8])
    assert (novelty_weights(b) >= 0).all()


def test_action_posterior_marginalises_first_actions() -> None:
    policies = enumerate_policies(2, 2)  # (0,0), (0,1), (1,0), (1,1)
    q = action_posterior(th.tensor([[0.0, 0.0, math.log(2), math.log(2)]], dtype=D), policies, 2, 1.0)
    assert q[0].tolist() == pytest.approx([2 / 6, 4 / 6])
    with pytest.raises(ValueError, match="unknown strategy 'greedy'"):
        strategy_weights("greedy", 0.1)
    with pytest.raises(ValueError, match="policy_len must be >= 1"):
        enumerate_policies(2, 0)


def _log_evidence(alpha: np.ndarray, data: list[int]) -> float:
    """ln p(data | alpha) of a Dirichlet-categorical, by the sequential predictive (Polya urn)."""
    counts, total = np.zeros_like(alpha), 0.0
    for x in data:
        total += math.log((alpha[x] + counts[x]) / (alpha.sum() + counts.sum()))
        counts[x] += 1
    return total


def test_bmr_equals_the_change_in_exact_evidence() -> None:
    alpha = np.array([1.5, 0.7, 2.0])
    data = [0, 0, 2, 1, 0, 2, 0]
    posterior = alpha + np.bincount(data, minlength=3)
    for reduced in (np.array([3.0, 0.2, 1.0]), np.array([1.5, 0.7, 0.5])):
        df = bmr_delta_f(*(th.tensor(x[:, None], dtype=D) for x in (alpha, posterior, reduced)))
        assert df.item() == pytest.approx(_log_evidence(alpha, data) - _log_evidence(reduced, data))


def test_prune_removes_unused_entries_only() -> None:
    prior = th.tensor([[1.0, 0.5], [0.5, 1.0]], dtype=D)
    posterior = prior + th.tensor([[20.0, 0.0], [0.0, 5.0]], dtype=D)  # off-diagonal never observed
    delta, pruned, reduced_prior, reduced_post = prune(prior, posterior)
    assert pruned.tolist() == [[False, True], [True, False]]
    assert (delta[pruned] < 0).all() and (delta[~pruned] > 0).all()
    assert reduced_prior[0, 1].item() == pytest.approx(math.exp(-16))
    assert th.allclose(reduced_post, posterior + reduced_prior - prior)
