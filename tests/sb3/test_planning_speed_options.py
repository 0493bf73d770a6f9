"""The planning speed options of AIF and CHI: ``compile_rollout`` plans with the eager step's
scores; ``matmul_dtype="bfloat16"`` ranks candidates as float32 does; both survive save/load."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch as th

from aif_core import CompiledRollout
from aif_core import compiled as compiled_module
from sb3_aif import AIF, CHI

SMALL = dict(ensemble_size=2, horizon=2, n_candidates=12, n_iterations=2, learning_starts=20, seed=0)


def _model(cls, **kwargs):
    arch = dict(net_arch=[32], reward_net_arch=[32])
    if cls is CHI:
        arch.update(model_net_arch=[32], net_arch=[16, 16])
    config = dict(SMALL, top_k=3) if cls is AIF else dict(SMALL)
    return cls("MlpPolicy", gym.make("Pendulum-v1"), policy_kwargs=arch, **config, **kwargs)


def _scores_with_and_without(policy, option, off):
    """Scores of the same candidates and draws with the policy's ``option`` as built, then set to ``off``."""
    states, actions = th.randn(3, 3), th.rand(3, 12, 2, 1) * 2 - 1
    scores = []
    with th.no_grad():
        for _ in range(2):
            scores.append(policy.score_sequences(states, actions, th.Generator().manual_seed(0)).score)
            setattr(policy, option, off)
    return scores


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_compiled_rollout_scores_as_the_eager_rollout_and_survives_save_load(cls, tmp_path):
    model = _model(cls, compile_rollout=True)
    policy = model.policy
    assert isinstance(policy.compiled_rollout, CompiledRollout)
    model.learn(40)  # random steps, one fit, then compiled plans
    step = policy.compiled_rollout
    compiled, eager = _scores_with_and_without(policy, "compiled_rollout", None)
    assert step.fallback_reason is None
    th.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-5)
    model.save(tmp_path / "m")
    loaded = cls.load(tmp_path / "m")
    assert loaded.compile_rollout and isinstance(loaded.policy.compiled_rollout, CompiledRollout)


def test_chi_compiles_its_amortised_prior_with_the_rollout():
    policy = _model(CHI, compile_rollout=True).policy
    states = th.randn(3, 3)
    compiled = [policy.amortised_prior(states) for _ in range(2)]  # compiling, then the cached graph
    rollout, policy.compiled_rollout = policy.compiled_rollout, None
    eager = policy.amortised_prior(states)
    assert rollout.fallback_reason is None
    for c, e in zip(compiled[0] + compiled[1], eager + eager):
        th.testing.assert_close(c, e, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_auto_compiles_a_learn_whose_budget_repays_it(cls, monkeypatch):
    monkeypatch.setattr(compiled_module, "AUTO_COMPILE_PLANS", 50)
    model = _model(cls)  # compile_rollout="auto", the default
    assert model.compile_rollout == "auto" and model.policy.compiled_rollout is None
    model._setup_learn(49)
    assert model.policy.compiled_rollout is None  # 49 plans would not repay a compile
    model._setup_learn(50)
    assert isinstance(model.policy.compiled_rollout, CompiledRollout)
    mixture = _model(cls, propagation="mixture")
    mixture._setup_learn(10**6)
    assert mixture.policy.compiled_rollout is None  # the mixture has no compiled form


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_compile_rollout_needs_member_fixed_particles(cls):
    with pytest.raises(ValueError, match="compile_rollout compiles the rollout of member-fixed particles"):
        _model(cls, compile_rollout=True, propagation="mixture")
    assert _model(cls, propagation="mixture").policy.compiled_rollout is None


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_bfloat16_planning_scores_as_float32_and_survives_save_load(cls, tmp_path):
    model = _model(cls, matmul_dtype="bfloat16")
    assert model.policy.matmul_dtype is th.bfloat16
    model.learn(40)  # random steps, one fit, then bfloat16 plans
    low, full = _scores_with_and_without(model.policy, "matmul_dtype", None)
    assert not th.equal(low, full)
    th.testing.assert_close(low, full, rtol=0.02, atol=0.02 * float(full.abs().max()))
    model.save(tmp_path / "m")
    loaded = cls.load(tmp_path / "m")
    assert loaded.matmul_dtype == "bfloat16" and loaded.policy.matmul_dtype is th.bfloat16


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_unknown_matmul_dtype_is_refused(cls):
    with pytest.raises(ValueError, match="matmul_dtype must be None, 'float32' or one of"):
        _model(cls, matmul_dtype="int8")
