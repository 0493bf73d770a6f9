"""Shared fixtures of the TorchRL adapter tests: one torch thread, a fixed seed, small world models."""

from __future__ import annotations

import pytest
import torch as th


@pytest.fixture(autouse=True)
def _one_thread_seeded(threads):
    # Tiny models on a shared machine: more threads only add contention (the count is restored after).
    threads(1)
    th.manual_seed(0)


@pytest.fixture
def make_world_model():
    """Factory of small EnsembleWorldModels: ``make(state_dim, action_dim, action_spec, reward)``."""
    from aif_core import GaussianEnsemble, RewardModel
    from torchrl_aif import EnsembleWorldModel

    def make(state_dim=3, action_dim=1, action_spec=None, reward="model", ensemble_size=4, hidden=(16,)):
        ensemble = GaussianEnsemble(state_dim, action_dim, ensemble_size=ensemble_size, hidden_sizes=hidden)
        if reward == "model":
            reward = RewardModel(state_dim, action_dim, hidden_sizes=hidden)
        return EnsembleWorldModel(ensemble, reward, action_spec=action_spec)

    return make


@pytest.fixture
def transitions():
    """Factory of random transition batches ``make(batch_size, state_dim, action_dim, low, high)``."""
    from tensordict import TensorDict

    def make(batch_size=(32,), state_dim=3, action_dim=1, low=-1.0, high=1.0):
        batch_size = tuple(batch_size)
        obs = th.randn(*batch_size, state_dim)
        return TensorDict(
            {
                "observation": obs,
                "action": low + (high - low) * th.rand(*batch_size, action_dim),
                "next": {
                    "observation": obs + 0.1 * th.randn(*batch_size, state_dim),
                    "reward": th.randn(*batch_size, 1),
                },
            },
            batch_size=batch_size,
        )

    return make
