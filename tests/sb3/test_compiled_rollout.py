"""``compile_rollout`` of AIF and CHI (issue 12): the compiled step plans with the eager step's scores."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch as th

from aif_core import CompiledStep
from sb3_aif import AIF, CHI

SMALL = dict(ensemble_size=2, horizon=4, n_candidates=12, n_iterations=2, learning_starts=20, seed=0)


def _model(cls, **kwargs):
    arch = dict(net_arch=[16], reward_net_arch=[16])
    if cls is CHI:
        arch.update(model_net_arch=[16], net_arch=[16, 16])
    config = dict(SMALL, top_k=3) if cls is AIF else dict(SMALL)
    return cls("MlpPolicy", gym.make("Pendulum-v1"), policy_kwargs=arch, **config, **kwargs)


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_compiled_rollout_scores_as_the_eager_rollout_and_survives_save_load(cls, tmp_path):
    model = _model(cls, compile_rollout=True)
    policy = model.policy
    assert isinstance(policy.rollout_step, CompiledStep)
    model.learn(40)  # random steps, one fit, then compiled plans
    states = th.randn(3, 3)
    actions = th.rand(3, 12, 4, 1) * 2 - 1
    with th.no_grad():
        compiled = policy.score_sequences(states, actions, th.Generator().manual_seed(0))
        step, policy.rollout_step = policy.rollout_step, None
        eager = policy.score_sequences(states, actions, th.Generator().manual_seed(0))
    assert step.fallback_reason is None
    th.testing.assert_close(compiled.score, eager.score, rtol=1e-5, atol=1e-5)
    model.save(tmp_path / "m")
    loaded = cls.load(tmp_path / "m")
    assert loaded.compile_rollout and isinstance(loaded.policy.rollout_step, CompiledStep)


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_compile_rollout_needs_member_fixed_particles(cls):
    with pytest.raises(ValueError, match="compile_rollout compiles the step of member-fixed particles"):
        _model(cls, compile_rollout=True, propagation="mixture")
    assert _model(cls, propagation="mixture").policy.rollout_step is None
