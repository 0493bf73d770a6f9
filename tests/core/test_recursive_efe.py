"""The recursion of expected free energy against brute force, the thesis' one-step G and value iteration."""

from __future__ import annotations

import itertools

import pytest
import torch as th

from aif_core.discrete import dirichlet_mean, efe_terms, enumerate_policies, novelty_weights
from aif_core.recursive_efe import CountedTransitions, preference_value, recursive_efe, transition_novelty


def _model(n_actions: int, n_states: int, seed: int) -> tuple[th.Tensor, th.Tensor]:
    gen = th.Generator().manual_seed(seed)
    b = th.rand(n_actions, n_states, n_states, generator=gen, dtype=th.float64) * 3 + 0.1
    reward = th.randn(n_actions, n_states, generator=gen, dtype=th.float64)
    return b, reward


def _markov_policy_values(p: th.Tensor, c: th.Tensor, horizon: int, discount: float) -> th.Tensor:
    """max over every deterministic time-dependent policy pi_t(s), evaluated forwards: (U, S) per first
    (state, action)."""
    n_actions, n_states = c.shape
    best = th.full((n_actions, n_states), -th.inf, dtype=c.dtype)
    rows = list(itertools.product(range(n_actions), repeat=n_states))  # one row pi_t(.) per step
    for s0, u0 in itertools.product(range(n_states), range(n_actions)):
        for later in itertools.product(rows, repeat=horizon - 1):
            d = p[u0, :, s0]  # distribution of the state after the first step
            total = c[u0, s0].item()
            for t, row in enumerate(later, start=1):
                act = th.tensor(row)
                total += discount**t * (d * c[act, th.arange(n_states)]).sum().item()
                d = (p[act, :, th.arange(n_states)] * d[:, None]).sum(0)
            best[u0, s0] = max(best[u0, s0].item(), total)
    return best


@pytest.mark.parametrize("seed", [0, 1])
def test_equals_brute_force_over_every_policy(seed: int) -> None:
    b, reward = _model(2, 3, seed)
    p = dirichlet_mean(b)
    c = reward + 0.7 * transition_novelty(b)
    q, v, backups = recursive_efe(p, c, horizon=3, discount=0.9)
    assert backups == 3
    assert th.allclose(q, _markov_policy_values(p, c, 3, 0.9), atol=1e-10)
    assert th.allclose(v, q.amax(0))


def test_novelty_is_eq_4_13_and_fades_with_counts() -> None:
    b, _ = _model(2, 4, 2)
    b[1, 2, 3] = 0.0  # a pruned entry leaves the support
    by_hand = th.einsum("uij,uij->uj", dirichlet_mean(b), novelty_weights(b))
    support = (b > 0).sum(-2)
    assert th.allclose(transition_novelty(b), by_hand)
    assert th.allclose(transition_novelty(b), (support - 1) / b.sum(-2))
    counted = b.clone()
    counted[0, 1, 2] += 10.0
    assert transition_novelty(counted)[0, 2] < transition_novelty(b)[0, 2]


def test_one_step_is_the_thesis_g() -> None:
    n_actions, n_states, n_obs = 3, 4, 5
    b, _ = _model(n_actions, n_states, 3)
    gen = th.Generator().manual_seed(4)
    lik = th.softmax(th.randn(n_obs, n_states, generator=gen, dtype=th.float64), 0)
    rho = th.randn(n_obs, generator=gen, dtype=th.float64)
    novelty_weight, instrumental_weight = 1.0, 0.3
    p = dirichlet_mean(b)
    c = instrumental_weight * preference_value(p, lik, rho) + novelty_weight * transition_novelty(b)
    q, _, _ = recursive_efe(p, c, horizon=1)
    beliefs = th.eye(n_states, dtype=th.float64)  # fully observed: one-hot beliefs
    terms = efe_terms(beliefs, b.expand(n_states, *b.shape), lik, rho, enumerate_policies(n_actions, 1))
    assert th.allclose(q.T, terms.neg_efe(novelty_weight, instrumental_weight), atol=1e-12)


def test_deterministic_model_equals_enumerated_policies() -> None:
    """With one-hot transitions (pruned entries elsewhere) open-loop and closed-loop plans coincide, so the
    recursion's best value equals the best enumerated policy of the same length (discount 1)."""
    n_actions, n_states, horizon = 2, 4, 3
    gen = th.Generator().manual_seed(5)
    successor = th.randint(n_states, (n_actions, n_states), generator=gen)
    b = th.zeros(n_actions, n_states, n_states, dtype=th.float64)
    b[th.arange(n_actions)[:, None], successor, th.arange(n_states)] = 4.0
    rho = th.randn(n_states, generator=gen, dtype=th.float64)
    eye = th.eye(n_states, dtype=th.float64)
    p = dirichlet_mean(b)
    q, _, _ = recursive_efe(p, preference_value(p, eye, rho), horizon=horizon)
    policies = enumerate_policies(n_actions, horizon)
    g = efe_terms(eye, b.expand(n_states, *b.shape), eye, rho, policies).neg_efe(0.0, 1.0)  # (S, P)
    for u in range(n_actions):
        assert th.allclose(q[u], g[:, policies[:, 0] == u].amax(-1), atol=1e-12)


def test_without_novelty_the_limit_is_value_iterations_fixed_point() -> None:
    n_actions, n_states, discount = 3, 4, 0.8
    b, reward = _model(n_actions, n_states, 6)
    p = dirichlet_mean(b)
    _, v, backups = recursive_efe(p, reward, horizon=10_000, discount=discount, tolerance=1e-13)
    assert backups < 10_000
    # The optimal values by brute force: every stationary deterministic policy, evaluated by a linear solve.
    states = th.arange(n_states)
    best = th.full((n_states,), -th.inf, dtype=th.float64)
    for row in itertools.product(range(n_actions), repeat=n_states):
        act = th.tensor(row)
        p_pi = p[act, :, states].T  # (S', S)
        v_pi = th.linalg.solve(th.eye(n_states, dtype=th.float64) - discount * p_pi.T, reward[act, states])
        best = th.maximum(best, v_pi)
    assert th.allclose(v, best, atol=1e-10)


def test_a_warm_start_continues_the_recursion() -> None:
    b, reward = _model(2, 5, 7)
    p = dirichlet_mean(b)
    c = reward + transition_novelty(b)
    _, v3, _ = recursive_efe(p, c, horizon=3, discount=0.95)
    q_warm, _, _ = recursive_efe(p, c, horizon=2, discount=0.95, value=v3)
    q_fresh, _, _ = recursive_efe(p, c, horizon=5, discount=0.95)
    assert th.allclose(q_warm, q_fresh, atol=1e-12)
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        recursive_efe(p, c, horizon=0)


def _counted_model(seed: int) -> tuple[th.Tensor, CountedTransitions]:
    """Concentrations b of a constant prior plus a few counts, and the same model counted sparsely (added
    in two calls, one of which repeats a new entry)."""
    gen = th.Generator().manual_seed(seed)
    n_actions, n_states, prior = 3, 6, 0.05
    u = th.randint(n_actions, (20,), generator=gen)
    s_next, s = th.randint(n_states, (20,), generator=gen), th.randint(n_states, (20,), generator=gen)
    u[1], s_next[1], s[1] = u[0], s_next[0], s[0]  # a repeated entry within the first call
    n = th.rand(20, generator=gen, dtype=th.float64) + 0.5
    b = th.full((n_actions, n_states, n_states), prior, dtype=th.float64)
    b.index_put_((u, s_next, s), n, accumulate=True)
    counted = CountedTransitions(n_actions, n_states, prior, dtype=th.float64)
    counted.add(u[:12], s_next[:12], s[:12], n[:12])
    counted.add(u[12:], s_next[12:], s[12:], n[12:])
    return b, counted


def test_counted_transitions_are_the_dirichlet_means() -> None:
    b, counted = _counted_model(0)
    th.testing.assert_close(counted.dense(), dirichlet_mean(b))
    rebuilt = CountedTransitions.from_concentrations(b, 0.05, dtype=th.float64)
    th.testing.assert_close(rebuilt.dense(), dirichlet_mean(b))
    assert len(rebuilt.count) == int((b != 0.05).sum())  # only the counted entries are kept


@pytest.mark.parametrize("seed", [0, 1])
def test_counted_backups_equal_dense_backups(seed: int) -> None:
    b, counted = _counted_model(seed)
    step_value = th.randn(3, 6, dtype=th.float64, generator=th.Generator().manual_seed(seed))
    q, v, n = recursive_efe(dirichlet_mean(b), step_value, 40, 0.9, tolerance=1e-9)
    q_c, v_c, n_c = recursive_efe(counted, step_value, 40, 0.9, tolerance=1e-9)
    th.testing.assert_close(q_c, q)
    th.testing.assert_close(v_c, v)
    assert n_c == n
    # More counts after a plan: the expectation's cached weights follow them.
    counted.add(th.tensor([0]), th.tensor([1]), th.tensor([2]), th.tensor([4.0], dtype=th.float64))
    b[0, 1, 2] += 4.0
    value = th.randn(6, dtype=th.float64)
    th.testing.assert_close(counted.expectation(value), (value @ dirichlet_mean(b)))
