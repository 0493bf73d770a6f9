"""The compiled imagined rollout (issue 12): the eager rollout's values, its random draws included, and a
clean fallback."""

from __future__ import annotations

import copy
import pickle

import pytest
import torch as th

from aif_core import (
    CompiledRollout,
    GaussianEnsemble,
    Objective,
    RewardModel,
    member_fixed_rollout,
    score_sequences,
)


@pytest.fixture(scope="module")
def models() -> tuple[GaussianEnsemble, RewardModel]:
    th.manual_seed(0)
    ensemble = GaussianEnsemble(3, 2, ensemble_size=4, hidden_sizes=(16, 16))
    reward = RewardModel(3, 2, hidden_sizes=(16,), next_state=True)
    # Non-trivial normalisers, so that folding them in or out would show.
    ensemble.fit_normalizers(th.randn(50, 3) * 3 + 1, th.rand(50, 2), th.randn(50, 3) * 2)
    reward.fit_normalizers(th.randn(50, 3), th.rand(50, 2), th.randn(50) * 10 + 5, th.randn(50, 3))
    return ensemble, reward


@pytest.mark.parametrize("propagation", ["mean", "ts"])
@pytest.mark.parametrize("seeded", [True, False])
def test_compiled_scores_match_the_eager_scores(models, propagation, seeded):
    ensemble, reward = models
    objective = Objective("feef", preferred_reward=None, ig_variance_floor=0.3)
    states = th.randn(2, 3)
    actions = th.rand(2, 16, 5, 2) * 2 - 1
    rollout = CompiledRollout()
    scores = []
    with th.no_grad():
        for r in (None, rollout):
            # A generator of the caller's, or torch's global one (SB3's plans while learning): the compiled
            # rollout must draw the same probe members and noise from either.
            th.manual_seed(3)
            generator = th.Generator().manual_seed(3) if seeded else None
            scores.append(score_sequences(ensemble, reward, objective, states, actions, 8, generator,
                                          propagation, rollout=r))  # fmt: skip
    assert rollout.fallback_reason is None
    for name in ("score", "extrinsic", "epistemic"):
        eager, compiled = getattr(scores[0], name), getattr(scores[1], name)
        assert compiled.dtype == eager.dtype
        th.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-5)
    assert scores[0].epistemic.abs().max() > 0  # the probe ran: a comparison of zeros would prove nothing


def _rollout_args(models, states: th.Tensor) -> tuple:
    ensemble, reward = models
    actions = th.rand(2, 6, 3, 2) * 2 - 1
    return ensemble, reward, Objective("reward"), states, actions, 4, None, False, 1.0, None


def _failing_backend(graph, example_inputs):
    raise RuntimeError("no C++ compiler here")


def test_a_compiler_failure_falls_back_to_the_eager_rollout_with_a_warning(models):
    args = _rollout_args(models, th.randn(2, 3))
    rollout = CompiledRollout(backend=_failing_backend)
    with th.no_grad(), pytest.warns(RuntimeWarning, match="planning continues with the eager rollout"):
        result = rollout(*args)
    assert "no C++ compiler here" in rollout.fallback_reason
    expected = member_fixed_rollout(*args)
    th.testing.assert_close(result.score, expected.score)
    th.testing.assert_close(result.extrinsic, expected.extrinsic)
    with th.no_grad():
        rollout(*args)  # eager from now on: no second warning


def test_bad_inputs_raise_the_eager_error_and_keep_the_compiled_path(models):
    rollout = CompiledRollout(backend="aot_eager")
    with th.no_grad(), pytest.raises(RuntimeError):
        rollout(*_rollout_args(models, th.randn(2, 7)))  # 7-d states for a 3-d model
    assert rollout.fallback_reason is None


def test_a_compiled_rollout_copies_and_pickles_as_a_fresh_one():
    rollout = CompiledRollout(backend="aot_eager", mode=None)
    for clone in (copy.deepcopy(rollout), pickle.loads(pickle.dumps(rollout))):
        assert isinstance(clone, CompiledRollout) and clone is not rollout
        assert (clone.backend, clone.mode, clone.fallback_reason) == ("aot_eager", None, None)
