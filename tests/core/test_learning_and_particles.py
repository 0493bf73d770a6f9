"""Model-fit early stopping, the reward model of the state reached, member-fixed particles, discounting and
terminal values, against hand computations."""

import math

import pytest
import torch as th

from aif_core import GaussianEnsemble, Objective, RewardModel, fit_ensemble, fit_reward, score_sequences
from aif_core.rollout import check_propagation


def test_patience_stops_the_fit_and_counts_its_steps(linear_data):
    th.manual_seed(0)
    states, actions, next_states = linear_data(400)
    model = GaussianEnsemble(3, 2, ensemble_size=3, hidden_sizes=(32,))
    fit = fit_ensemble(
        model, states, actions, next_states, n_epochs=2000, batch_size=40, holdout_ratio=0.1, patience=3
    )
    assert fit.n_train == 360 and 3 < fit.n_epochs < 2000
    assert fit.n_steps == fit.n_epochs * 9  # 360 bootstrap rows per member in batches of 40
    # The kept weights are the best epoch's: their held-out error is what the fit reports.
    hold_mse = fit.holdout_mse
    assert hold_mse is not None and hold_mse < 0.05
    full = fit_ensemble(model, states, actions, next_states, n_epochs=0, cold_start=False)
    assert full.n_epochs == 0 and full.n_steps == 0


def test_warm_started_fit_on_the_same_data_stops_after_patience_epochs(linear_data):
    th.manual_seed(0)
    states, actions, next_states = linear_data(400)
    model = GaussianEnsemble(3, 2, ensemble_size=2, hidden_sizes=(32,))
    fit = dict(n_epochs=2000, batch_size=40, holdout_ratio=0.1, patience=4)
    first = fit_ensemble(model, states, actions, next_states, **fit)
    again = fit_ensemble(model, states, actions, next_states, cold_start=False, **fit)
    assert again.n_epochs < first.n_epochs
    assert again.holdout_mse < 2 * first.holdout_mse + 1e-3


def test_patience_needs_a_holdout(linear_data):
    states, actions, next_states = linear_data(50)
    with pytest.raises(ValueError, match="holdout_ratio"):
        fit_ensemble(GaussianEnsemble(3, 2, 2, (8,)), states, actions, next_states, n_epochs=1, patience=2)
    with pytest.raises(ValueError, match="patience must be"):
        fit_ensemble(
            GaussianEnsemble(3, 2, 2, (8,)), states, actions, next_states, holdout_ratio=0.2, patience=0
        )


def test_reward_model_of_the_state_reached(linear_data):
    # r_t = 2 s_{t+1}[1], and s_{t+1} holds noise that (s_t, a_t) cannot predict: only a model of the
    # state reached can fit it (the error from (s_t, a_t) alone is the noise's, 2 * 0.5 = 1 in std).
    th.manual_seed(0)
    states, actions, next_states = linear_data(800)
    next_states = next_states + 0.5 * th.randn(next_states.shape, generator=th.Generator().manual_seed(1))
    rewards = 2.0 * next_states[:, 1]
    errors = {}
    for reached in (False, True):
        model = RewardModel(3, 2, hidden_sizes=(32, 32), next_state=reached)
        fit_reward(model, states, actions, rewards, n_epochs=60, batch_size=64, next_states=next_states)
        errors[reached] = (model(states, actions, next_states) - rewards).square().mean().sqrt().item()
    assert errors[False] == pytest.approx(1.0, rel=0.15)
    assert errors[True] < 0.1
    with pytest.raises(ValueError, match="pass next_states"):
        RewardModel(3, 2, (8,), next_state=True)(states, actions)


def drift_ensemble(drifts: th.Tensor) -> GaussianEnsemble:
    """Member e predicts s + drifts[e] with (almost) no noise: (E, S) drifts."""
    n_members, state_dim = drifts.shape
    model = GaussianEnsemble(state_dim, 1, n_members, hidden_sizes=(4,))
    with th.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
        model.head.bias[:, 0, :state_dim] = drifts
        model.head.bias[:, 0, state_dim:] = -30.0
        model.min_logvar.fill_(-30.0)
    return model


@pytest.mark.parametrize("propagation", ["ts", "mean"])
@pytest.mark.parametrize("n_particles", [3, 6])
def test_member_fixed_particles_average_each_members_trajectory(propagation, n_particles):
    # Member e moves by d_e every step; reward s_tau[0] + a: the score is the members' average return.
    drifts = th.tensor([[0.5, 0.0], [-1.0, 1.0], [2.0, 0.0]])
    model = drift_ensemble(drifts)

    def reward_fn(s, a, s_next):
        return s[:, 0] + a[:, 0]

    states = th.tensor([[1.0, 0.0], [-2.0, 3.0]])
    actions = th.rand(2, 4, 3, 1) * 2 - 1
    scores = score_sequences(
        model, reward_fn, Objective("reward"), states, actions, n_particles, propagation=propagation
    )
    tau = th.arange(3.0)
    per_member = states[:, None, 0:1] + drifts[:, 0].view(1, 3, 1) * tau  # (B, E, H)
    expected = per_member.sum(-1).mean(-1, keepdim=True) + actions[..., 0].sum(-1)
    th.testing.assert_close(scores.score, expected.double(), atol=1e-4, rtol=0)


def test_mixture_particles_resample_the_member_every_step():
    # In the mixture every step's drift is a fresh uniform draw: the expected return is that of the mean
    # drift, not of any member's own trajectory.
    th.manual_seed(0)
    drifts = th.tensor([[1.0], [-1.0], [3.0]])
    model = drift_ensemble(drifts)
    states = th.zeros(1, 1)
    actions = th.zeros(1, 1, 3, 1)
    scores = score_sequences(
        model, lambda s, a, n: n[:, 0], Objective("reward"), states, actions, n_particles=60_000
    )
    # sum over tau = 1..3 of s_tau = 3 d_1 + 2 d_2 + d_3, in expectation 6 * mean drift = 6.
    assert scores.score.item() == pytest.approx(6.0, abs=0.05)


def test_epistemic_value_of_member_fixed_particles_is_the_information_gain_on_their_states():
    # With state-independent drifts every particle sees the same member disagreement, so the probe's
    # information gain per step is the closed form of two separated point masses: ln 2 after the floor.
    drifts = th.tensor([[0.0], [1.0]])
    model = drift_ensemble(drifts)
    floor = 0.25
    objective = Objective("info", ig_variance_floor=floor)
    scores = score_sequences(
        model, lambda s, a, n: s[:, 0], objective, th.zeros(3, 1), th.zeros(3, 5, 4, 1), 2, propagation="mean"
    )
    # Pairwise-KL estimator for two equal-variance members: ln 2 - ln(1 + exp(-d^2 / (2 v))), v = floor,
    # with d in normalised units (the delta normaliser is the identity here).
    per_step = math.log(2) - math.log1p(math.exp(-1.0 / (2 * floor)))
    th.testing.assert_close(scores.epistemic, th.full((3, 5), 4 * per_step), atol=1e-4, rtol=0)


def test_variance_floor_lowers_the_information_gain_monotonically_and_keeps_its_limits():
    mean = th.tensor([0.0, 0.3, -0.2, 5.0]).view(4, 1, 1).expand(4, 3, 2).contiguous()
    logvar = th.full((4, 3, 2), -8.0)
    values = [
        Objective("info", ig_variance_floor=f).epistemic_value(mean, logvar)[0].item()
        for f in (0.0, 0.01, 0.1, 1.0, 100.0)
    ]
    assert values == sorted(values, reverse=True)
    assert values[0] == pytest.approx(math.log(4), abs=1e-4)  # separated point masses
    agree = Objective("info", ig_variance_floor=1.0).epistemic_value(th.zeros(4, 3, 2), logvar)
    th.testing.assert_close(agree, th.zeros(3), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="ig_variance_floor"):
        Objective("info", ig_variance_floor=-1.0)


@pytest.mark.parametrize("propagation", ["mixture", "mean"])
def test_discount_and_terminal_value(propagation):
    # Constant reward c per step and a terminal value V: score = c * sum_tau gamma^tau + gamma^H * V.
    model = drift_ensemble(th.tensor([[0.0], [0.0]]))
    c, value, gamma, horizon = 2.0, 10.0, 0.9, 4
    scores = score_sequences(
        model,
        lambda s, a, n: th.full(s.shape[:1], c),
        Objective("reward"),
        th.zeros(2, 1),
        th.zeros(2, 3, horizon, 1),
        2,
        propagation=propagation,
        discount=gamma,
        terminal_value=lambda s: th.full(s.shape[:1], value),
    )
    expected = c * sum(gamma**t for t in range(horizon)) + gamma**horizon * value
    th.testing.assert_close(scores.score, th.full((2, 3), expected, dtype=th.float64))


def test_member_fixed_propagation_needs_a_multiple_of_the_ensemble():
    check_propagation("mixture", 3, 5)
    check_propagation("mean", 10, 5)
    with pytest.raises(ValueError, match="multiple of the ensemble size 5"):
        check_propagation("ts", 3, 5)
    with pytest.raises(ValueError, match="unknown propagation"):
        check_propagation("particles", 5, 5)
    with pytest.raises(ValueError, match="n_particles must be an integer >= 1"):
        check_propagation("mixture", 0, 5)


def test_elites_are_the_members_with_the_lowest_held_out_error(linear_data):
    # Member 0 is broken after a fit; one more epoch cannot mend it, so the refit's elites leave it out.
    th.manual_seed(0)
    states, actions, next_states = linear_data(300)
    model = GaussianEnsemble(3, 2, ensemble_size=4, hidden_sizes=(16,), n_elites=3)
    fit_ensemble(model, states, actions, next_states, n_epochs=40, batch_size=32, holdout_ratio=0.2)
    with th.no_grad():
        model.head.weight[0].mul_(100.0)
    broken = model.head.weight[0].detach().clone()
    fit = fit_ensemble(
        model, states, actions, next_states, n_epochs=1, batch_size=32, holdout_ratio=0.2, cold_start=False
    )
    mean, _ = model(states, actions)
    assert mean.shape[0] == 3 and model.n_members == 3
    # The broken member (still far from the others) now sits behind the three predicting ones.
    distance = (model.head.weight - broken).flatten(1).norm(dim=1)
    assert distance.argmin().item() == 3
    assert fit.holdout_mse is not None and fit.holdout_mse < 0.1
    with pytest.raises(ValueError, match="n_elites must be in"):
        GaussianEnsemble(3, 2, ensemble_size=4, n_elites=5)


def test_select_elites_moves_members_to_the_front():
    model = GaussianEnsemble(2, 1, ensemble_size=3, hidden_sizes=(4,), n_elites=2)
    before = model.head.bias.detach().clone()
    model.select_elites(th.tensor([0.3, 0.1, 0.2]))
    th.testing.assert_close(model.head.bias, before[[1, 2, 0]])
    scores = score_sequences(
        model, lambda s, a, n: s[:, 0], Objective("reward"), th.zeros(1, 2), th.zeros(1, 2, 3, 1), 2,
        propagation="mean",
    )  # fmt: skip
    assert scores.score.shape == (1, 2)
