"""Planning matmuls in bfloat16 / float16 (``matmul_dtype``, :mod:`aif_core.precision`): the same plans as
float32 up to rounding, the models untouched."""

from __future__ import annotations

from functools import partial

import pytest
import torch as th

from aif_core import (
    CompiledRollout,
    GaussianEnsemble,
    Objective,
    RewardModel,
    check_matmul_dtype,
    fit_ensemble,
    fit_reward,
    matmul_precision,
    score_sequences,
)


def test_check_matmul_dtype() -> None:
    assert check_matmul_dtype(None) is None and check_matmul_dtype("float32") is None
    assert check_matmul_dtype(th.float32) is None
    assert check_matmul_dtype("bfloat16") is th.bfloat16 and check_matmul_dtype(th.float16) is th.float16
    for bad in ("bf16", th.float64, th.int8, 16):
        with pytest.raises(ValueError, match="matmul_dtype must be None"):
            check_matmul_dtype(bad)


@pytest.fixture
def trained(linear_data) -> tuple[GaussianEnsemble, RewardModel]:
    th.manual_seed(0)
    states, actions, next_states = linear_data(600, 0)
    ensemble = GaussianEnsemble(3, 2, ensemble_size=4, hidden_sizes=(64, 64))
    reward = RewardModel(3, 2, hidden_sizes=(32, 32), next_state=True)
    fit_ensemble(ensemble, states, actions, next_states, n_epochs=20, batch_size=64)
    fit_reward(reward, states, actions, -next_states.norm(dim=-1), next_states=next_states, n_epochs=20)
    return ensemble, reward


@pytest.mark.parametrize("propagation", ["mean", "mixture"])
def test_bfloat16_scores_rank_the_candidates_as_float32(trained, propagation) -> None:
    ensemble, reward = trained
    objective = Objective("feef", preferred_reward=None, ig_variance_floor=0.1)
    states, actions = th.randn(2, 3), th.rand(2, 300, 10, 2) * 2 - 1
    n_particles = 4 if propagation == "mean" else 1
    score = partial(score_sequences, ensemble, reward, objective, states, actions, n_particles)
    with th.no_grad():
        scores = {
            d: score(th.Generator().manual_seed(0), propagation, matmul_dtype=d) for d in (None, th.bfloat16)
        }
    full, low = scores[None], scores[th.bfloat16]
    for name in ("score", "extrinsic", "epistemic"):
        assert getattr(low, name).dtype == getattr(full, name).dtype  # outputs stay in full precision
    # bfloat16 keeps 8 bits of mantissa: per-step errors of ~0.4% that barely move the ranking.
    spread = full.score.max() - full.score.min()
    assert (low.score - full.score).abs().max() < 0.02 * spread
    for b in range(2):
        top_full, top_low = (set(s.score[b].topk(30).indices.tolist()) for s in (full, low))
        assert len(top_full & top_low) >= 24
    assert not th.equal(low.score, full.score)  # the matmuls did run in bfloat16


def test_the_context_casts_once_and_leaves_the_models_as_they_were(trained) -> None:
    ensemble, reward = trained
    before = {k: v.clone() for k, v in [*ensemble.state_dict().items(), *reward.state_dict().items()]}
    states, actions = th.randn(5, 3), th.rand(5, 2) * 2 - 1
    with th.no_grad():
        mean, logvar = ensemble(states, actions)
        r = reward(states, actions, states)

        def user_reward(s: th.Tensor, a: th.Tensor, s_next: th.Tensor) -> th.Tensor:
            return -s_next.norm(dim=-1)

        with matmul_precision(th.bfloat16, ensemble, reward, user_reward):  # a plain function is left alone
            assert all(
                layer.low_precision[0].dtype == th.bfloat16 for layer in [*ensemble.hidden, ensemble.head]
            )
            low_mean, low_logvar = ensemble(states, actions)
            low_r = reward(states, actions, states)
    assert low_mean.dtype == low_logvar.dtype == low_r.dtype == th.float32
    th.testing.assert_close(low_mean, mean, atol=0.05, rtol=0.05)
    th.testing.assert_close(low_logvar, logvar, atol=0.05, rtol=0.05)
    th.testing.assert_close(low_r, r, atol=0.05, rtol=0.05)
    linear = [m for m in reward.net if isinstance(m, th.nn.Linear)]
    assert all(layer.low_precision is None for layer in [*ensemble.hidden, ensemble.head, *linear])
    after = {k: v for k, v in [*ensemble.state_dict().items(), *reward.state_dict().items()]}
    assert all(th.equal(before[k], after[k]) for k in before)
    with th.no_grad(), matmul_precision(None, ensemble, reward):  # None changes nothing
        assert ensemble.head.low_precision is None
        assert th.equal(ensemble(states, actions)[0], mean)


@pytest.mark.usefixtures("fresh_compiles")
def test_a_compiled_rollout_keeps_its_float32_graph_after_a_bfloat16_plan(trained) -> None:
    ensemble, reward = trained
    rollout = CompiledRollout()
    states, actions = th.randn(1, 3), th.rand(1, 6, 3, 2) * 2 - 1
    from torch._dynamo.utils import counters

    counters.clear()
    with th.no_grad():
        for dtype in (None, th.bfloat16, None, th.bfloat16):
            score_sequences(ensemble, reward, Objective("feef", preferred_reward=None), states, actions, 4,
                            None, "mean", rollout=rollout, matmul_dtype=dtype)  # fmt: skip
    assert rollout.fallback_reason is None
    # One graph per dtype, each traced or loaded from an earlier run's file (aif_core.precompiled) once.
    assert counters["stats"]["unique_graphs"] + rollout.precompiled_loads == 2
