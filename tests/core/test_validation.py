"""aif_core.validation and the objective's range checks: values, messages, warnings."""

import math
import warnings

import pytest
import torch as th

from aif_core import GaussianEnsemble, Objective, SequencePlanner, score_sequences
from aif_core.validation import (
    check_finite_observation,
    check_fraction,
    check_int,
    check_planning,
    check_positive,
    warn_non_finite_scores,
    warn_pointless,
)


@pytest.mark.parametrize("value", [0, -3, 1.5, True, "2", None])
def test_check_int_rejects_naming_the_argument(value):
    with pytest.raises(ValueError, match=f"batch_size must be an integer >= 1, got {value!r}"):
        check_int("batch_size", value)


def test_check_int_and_positive_accept_and_convert():
    assert check_int("n", 3) == 3 and check_int("n", 0, minimum=0) == 0
    assert check_positive("lr", 1e-3) == 1e-3


@pytest.mark.parametrize("value", [0.0, -1e-3, math.nan, math.inf, False])
def test_check_positive_rejects(value):
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        check_positive("lr", value)


@pytest.mark.parametrize("value", [-0.1, 1.0, math.nan, None])
def test_check_fraction_rejects(value):
    with pytest.raises(ValueError, match=rf"holdout_ratio must be a number in \[0, 1\), got {value!r}"):
        check_fraction("holdout_ratio", value)


def test_check_planning_messages():
    check_planning(2, None, 0.1)
    with pytest.raises(ValueError, match=r"kl_tol \(or None\) must be a finite number > 0, got -1"):
        check_planning(1, kl_tol=-1)
    with pytest.raises(ValueError, match="n_particles must be an integer >= 1, got 0"):
        check_planning(0)


@pytest.mark.parametrize("preferred_reward", [math.nan, math.inf, -math.inf])
def test_objective_rejects_a_non_finite_preference(preferred_reward):
    with pytest.raises(ValueError, match="preferred_reward must be finite or None"):
        Objective("feef", preferred_reward=preferred_reward)


def test_pointless_settings_warn_and_meaningful_ones_do_not():
    with pytest.warns(UserWarning, match="information gain is always 0"):
        warn_pointless(Objective("efe"), ensemble_size=1)
    with pytest.warns(UserWarning, match="info_weight=-0.5 < 0"):
        warn_pointless(Objective("feef", info_weight=-0.5), ensemble_size=5)
    with pytest.warns(UserWarning, match="n_epochs=0"):
        warn_pointless(Objective("reward"), ensemble_size=5, n_epochs=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_pointless(Objective("variance"), ensemble_size=1, n_epochs=1)
        warn_pointless(Objective("feef", info_weight=0.0), ensemble_size=1)
        warn_pointless(Objective("reward", info_weight=-1.0), ensemble_size=1)
        warn_pointless(Objective("random", info_weight=-1.0), ensemble_size=1)


def test_non_finite_observation_names_the_rows():
    check_finite_observation(th.zeros(2, 3))
    obs = th.zeros(2, 4, 3)
    obs[1, 2, 0] = math.inf
    with pytest.raises(ValueError, match=r"non-finite state \(NaN or inf\) at batch index \[6\]"):
        check_finite_observation(obs, "state")


def test_non_finite_best_score_warns():
    warn_non_finite_scores(th.tensor([1.0, -1e300], dtype=th.float64))
    with pytest.warns(RuntimeWarning, match="best score is NaN or inf"):
        warn_non_finite_scores(th.tensor([0.0, -math.inf]))


@pytest.mark.parametrize("name", ["feef", "efe"])
def test_extreme_rewards_score_finitely_and_exactly(name):
    """(f - r*)^2 for f = 1e30 overflows float32; the step value equals the float64 closed form."""
    objective = Objective(name, info_weight=0.0, preferred_reward=2.0, preferred_reward_std=3.0)
    reward = th.tensor([1e30, -1e30, 1.0])
    extrinsic, _ = objective.step_values(reward, None, None)
    d2 = (reward.double() - 2.0) ** 2
    kl = math.log(3.0) + (1.0 + d2) / (2 * 9.0) - 0.5  # KL(N(f, 1) || N(2, 3^2)), by hand
    log_pref = -0.5 * math.log(2 * math.pi * 9.0) - (1.0 + d2) / (2 * 9.0)  # E[ln N(o; 2, 3^2)], by hand
    expected = -kl if name == "feef" else log_pref
    assert th.isfinite(extrinsic).all()
    th.testing.assert_close(extrinsic, expected, rtol=1e-12, atol=1e-9)


def test_sequence_scores_and_plans_stay_finite_and_float32_with_extreme_rewards():
    ensemble = GaussianEnsemble(2, 1, ensemble_size=2, hidden_sizes=(8,))
    objective = Objective("feef", preferred_reward=0.0)

    def reward(s, a, s_next):
        return 1e30 * (1.0 + a[..., 0])  # best action: -1

    actions = th.tensor([-1.0, 0.0, 1.0]).view(1, 3, 1, 1).expand(1, 3, 4, 1)
    scores = score_sequences(ensemble, reward, objective, th.zeros(1, 2), actions)
    assert th.isfinite(scores.score).all() and scores.score.argmax().item() == 0
    planner = SequencePlanner(1, horizon=4, n_candidates=64, n_iterations=3, top_k=8)
    result = planner.plan(
        lambda a: score_sequences(ensemble, reward, objective, th.zeros(1, 2).expand(a.shape[0], 2), a).score,
        th.zeros(1, 4, 1),
        generator=th.Generator().manual_seed(0),
    )
    assert th.isfinite(result.best_score).all() and result.mean.dtype == th.float32
    assert result.mean[0, 0, 0] < -0.5
