"""The compiled imagined step (issue 12): the eager step's values, and a clean fallback."""

from __future__ import annotations

import copy
import pickle

import pytest
import torch as th

from aif_core import (
    CompiledStep,
    GaussianEnsemble,
    Objective,
    RewardModel,
    member_fixed_step,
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
def test_compiled_scores_match_the_eager_scores(models, propagation):
    ensemble, reward = models
    objective = Objective("feef", preferred_reward=None, ig_variance_floor=0.3)
    states = th.randn(2, 3)
    actions = th.rand(2, 16, 5, 2) * 2 - 1
    step = CompiledStep()
    with th.no_grad():
        scores = [
            score_sequences(
                ensemble,
                reward,
                objective,
                states,
                actions,
                8,
                th.Generator().manual_seed(3),
                propagation,
                step=s,
            )  # fmt: skip
            for s in (None, step)
        ]
    assert step.fallback_reason is None
    for name in ("score", "extrinsic", "epistemic"):
        eager, compiled = getattr(scores[0], name), getattr(scores[1], name)
        assert compiled.dtype == eager.dtype
        th.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-5)
    assert scores[0].epistemic.abs().max() > 0  # the probe ran: a comparison of zeros would prove nothing


def _failing_backend(graph, example_inputs):
    raise RuntimeError("no C++ compiler here")


def test_a_compiler_failure_falls_back_to_the_eager_step_with_a_warning(models):
    ensemble, reward = models
    objective = Objective("reward")
    x, a = th.randn(4, 6, 3), th.rand(4, 6, 2)
    step = CompiledStep(backend=_failing_backend)
    with th.no_grad(), pytest.warns(RuntimeWarning, match="planning continues with the eager step"):
        next_x, ext, epi = step(ensemble, reward, objective, x, a, None, None, None)
    assert "no C++ compiler here" in step.fallback_reason
    expected = member_fixed_step(ensemble, reward, objective, x, a, None, None, None)
    th.testing.assert_close(next_x, expected[0])
    th.testing.assert_close(ext, expected[1])
    assert epi is None
    with th.no_grad():
        step(ensemble, reward, objective, x, a, None, None, None)  # eager from now on: no second warning


def test_bad_inputs_raise_the_eager_error_and_keep_the_compiled_path(models):
    ensemble, reward = models
    step = CompiledStep(backend="aot_eager")
    with th.no_grad(), pytest.raises(RuntimeError):
        step(ensemble, reward, Objective("reward"), th.randn(4, 6, 7), th.rand(4, 6, 2), None, None, None)
    assert step.fallback_reason is None


def test_a_compiled_step_copies_and_pickles_as_a_fresh_one():
    step = CompiledStep(backend="aot_eager", mode=None)
    for clone in (copy.deepcopy(step), pickle.loads(pickle.dumps(step))):
        assert isinstance(clone, CompiledStep) and clone is not step
        assert (clone.backend, clone.mode, clone.fallback_reason) == ("aot_eager", None, None)
