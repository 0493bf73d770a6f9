"""The studies' rank statistics against their closed forms, and random episodes' scaled actions."""

from __future__ import annotations

import math

import numpy as np
import torch as th

from benchmarks.studies.samples import random_transitions, rank_correlation, superiority


def test_rank_correlation_matches_the_closed_form() -> None:
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=50), rng.normal(size=50)
    # Without ties Spearman's rho is 1 - 6 sum d^2 / (n (n^2 - 1)), d the rank differences.
    d = x.argsort().argsort() - y.argsort().argsort()
    expected = 1 - 6 * np.sum(d**2) / (50 * (50**2 - 1))
    assert math.isclose(rank_correlation(th.tensor(x), th.tensor(y)), expected, rel_tol=1e-9)
    assert math.isclose(rank_correlation(th.tensor(x), th.tensor(np.exp(x))), 1.0)
    assert math.isclose(rank_correlation(th.tensor(x), th.tensor(-x)), -1.0)


def test_superiority_counts_pairs_and_half_ties() -> None:
    # Pairs (x, y): 3 > 1, 3 > 2, 3 = 3 (half), 0 < 1, 0 < 2, 0 < 3 -> 2.5 / 6.
    assert math.isclose(superiority(th.tensor([3.0, 0.0]), th.tensor([1.0, 2.0, 3.0])), 2.5 / 6)
    rng = np.random.default_rng(1)
    x, y = rng.normal(1.0, 1.0, 4000), rng.normal(0.0, 1.0, 4000)
    # For two unit normals one apart, P(X > Y) = Phi(1 / sqrt 2).
    expected = 0.5 * (1 + math.erf(0.5))
    assert abs(superiority(th.tensor(x), th.tensor(y)) - expected) < 0.01
    assert math.isnan(superiority(th.tensor([]), th.tensor([1.0])))


def test_random_transitions_scale_actions_to_the_unit_box() -> None:
    import gymnasium as gym

    env = gym.make("MountainCarContinuous-v0", max_episode_steps=30)
    episodes = random_transitions(env, 2, seed=5)
    env.close()
    assert len(episodes) == 2
    for states, actions, next_states in episodes:
        assert states.shape == (30, 2) and next_states.shape == (30, 2) and actions.shape == (30, 1)
        assert (actions.abs() <= 1).all() and actions.abs().max() > 0.5
        # Consecutive rows chain: each step starts where the previous one ended.
        assert th.equal(states[1:], next_states[:-1])
