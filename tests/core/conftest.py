"""Data shared by the core tests."""

import pytest
import torch as th


def _linear_data(n: int = 600, seed: int = 0) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """(s, a, s') of a small linear system with a little noise: s' = s + 0.1 a B + 0.01 eps."""
    gen = th.Generator().manual_seed(seed)
    states = th.randn(n, 3, generator=gen)
    actions = th.rand(n, 2, generator=gen) * 2 - 1
    next_states = states + 0.1 * actions @ th.tensor([[1.0, 0.0, -1.0], [0.5, 2.0, 0.0]])
    return states, actions, next_states + 0.01 * th.randn(n, 3, generator=gen)


@pytest.fixture
def linear_data():
    """The factory :func:`_linear_data`, called as ``linear_data(n, seed)``."""
    return _linear_data


@pytest.fixture
def fresh_compiles():
    """Dynamo's caches emptied first: compiled code is cached per Python function, across
    ``CompiledRollout`` objects, so a test that watches a rollout being traced must not find an earlier
    test's graph of the same shapes."""
    th._dynamo.reset()
