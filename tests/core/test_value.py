"""The value past the horizon (aif_core.value) against hand-worked returns and a regression it must fit."""

import math

import pytest
import torch as th

from aif_core import Objective, reward_loss
from aif_core.value import StateValueModel, extrinsic_returns


def test_returns_by_hand_with_an_episode_end_and_the_last_row():
    gamma = 0.5
    # One column: an episode of three steps ends at t=2, the next runs on into the buffer's newest row.
    values = th.tensor([[1.0], [2.0], [4.0], [-1.0], [3.0]])
    ends = th.tensor([[False], [False], [True], [False], [False]])
    tail_2 = 4.0 / (1 - gamma)  # the last value repeated for ever: 8
    tail_4 = 3.0 / (1 - gamma)  # the newest row counts as an end: 6
    expected = [
        1.0 + gamma * (2.0 + gamma * tail_2),
        2.0 + gamma * tail_2,
        tail_2,
        -1.0 + gamma * tail_4,
        tail_4,
    ]
    assert extrinsic_returns(values, ends, gamma)[:, 0].tolist() == pytest.approx(expected)


def test_columns_are_independent_and_a_constant_value_gives_its_geometric_sum():
    gamma = 0.9
    values = th.stack([th.full((40,), -0.5), th.arange(40.0)], 1)
    ends = th.zeros(40, 2, dtype=th.bool)
    ends[17, 1] = True
    returns = extrinsic_returns(values, ends, gamma)
    # A constant per-step value is its own fixed point: G = v / (1 - gamma) wherever the episode ends.
    assert returns[:, 0].tolist() == pytest.approx([-5.0] * 40)
    # The second column by a forward sum, independent of the backward recursion: the tail is explicit.
    for t in (0, 9, 17, 20):
        end = 17 if t <= 17 else 39
        direct = sum(gamma ** (k - t) * float(k) for k in range(t, end)) + gamma ** (end - t) * end / (
            1 - gamma
        )
        assert returns[t, 1].item() == pytest.approx(direct, rel=1e-5)


@pytest.mark.parametrize("gamma", [1.0, -0.1])
def test_bad_gamma_and_shapes_raise(gamma):
    with pytest.raises(ValueError, match="gamma"):
        extrinsic_returns(th.zeros(3, 1), th.zeros(3, 1, dtype=th.bool), gamma)
    with pytest.raises(ValueError, match="one shape"):
        extrinsic_returns(th.zeros(3, 1), th.zeros(3, 2, dtype=th.bool), 0.5)


def test_feef_returns_of_a_goal_reached_at_the_end_rank_by_distance():
    # Sparse Mountain Car under FEEF (r* = 1, sigma* = 1): -1/2 per step without reward, 0 on the goal step,
    # which ends the episode; the absorbing goal then adds nothing, so V = -1/2 (1 - gamma^k) / (1 - gamma)
    # for a state k steps from it.
    gamma, steps = 0.99, 30
    objective = Objective("feef", preferred_reward=1.0)
    rewards = th.zeros(steps, 1, dtype=th.float64)
    rewards[-1] = 1.0
    ends = th.zeros(steps, 1, dtype=th.bool)
    ends[-1] = True
    returns = extrinsic_returns(objective.extrinsic_value(rewards), ends, gamma)[:, 0]
    for t in range(steps):
        k = steps - 1 - t
        assert returns[t].item() == pytest.approx(-0.5 * (1 - gamma**k) / (1 - gamma), abs=1e-9)


def test_value_model_fits_a_function_of_the_state():
    th.manual_seed(0)
    states = th.rand(2000, 3) * 4 - 2
    returns = -10.0 + 5.0 * states[:, 0] - states[:, 2].square()
    model = StateValueModel(3, (64, 64))
    fit = model.fit(states, returns, n_epochs=60, batch_size=128, learning_rate=3e-3, holdout_ratio=0.1)
    test = th.rand(500, 3) * 4 - 2
    with th.no_grad():
        error = (model(test) - (-10.0 + 5.0 * test[:, 0] - test[:, 2].square())).square().mean().sqrt()
    assert fit.holdout_mse is not None
    assert error.item() < 0.1 * returns.std().item()
    assert model(test[:7]).shape == (7,) and not math.isnan(error.item())


def sample_expectile(y: th.Tensor, tau: float) -> float:
    """The tau-expectile of a sample by bisection on tau sum (y - m)_+ = (1 - tau) sum (m - y)_+."""
    low, high = y.min().item(), y.max().item()
    for _ in range(100):
        m = 0.5 * (low + high)
        if tau * (y - m).clamp_min(0).sum() > (1 - tau) * (m - y).clamp_min(0).sum():
            low = m
        else:
            high = m
    return m


@pytest.mark.parametrize("tau", [0.5, 0.9])
def test_value_regresses_the_expectile_of_returns_from_one_state(tau):
    # One state, the returns of 19 failures and one success: the fit is their tau-expectile.
    th.manual_seed(1)
    returns = th.cat([th.full((190,), -50.0), th.full((10,), -10.0)])
    states = th.zeros(200, 2)
    model = StateValueModel(2, (16,))
    model.fit(states, returns, n_epochs=300, batch_size=200, learning_rate=1e-2, expectile=tau)
    with th.no_grad():
        fitted = model(th.zeros(1, 2)).item()
    expected = sample_expectile(returns, tau)
    assert expected == pytest.approx(-48.0 if tau == 0.5 else -37.14, abs=0.01)  # worked by hand
    assert fitted == pytest.approx(expected, abs=0.5)


def test_expectile_loss_weighs_errors_by_their_sign():
    model = StateValueModel(1, (4,))
    model.fit_normalizers(th.tensor([[0.0], [1.0]]), th.zeros(2, 0), th.tensor([0.0, 2.0]))
    states = th.tensor([[0.0], [1.0]])
    with th.no_grad():
        prediction = model.normalized(states, states[:, :0])
        targets = model.reward_normalizer(th.tensor([[0.0], [2.0]]))[:, 0]
        u = targets - prediction
        by_hand = th.where(u < 0, 0.2, 0.8) * u.square()
        loss = reward_loss(model, states, states[:, :0], th.tensor([0.0, 2.0]), expectile=0.8)
    assert loss.item() == pytest.approx(by_hand.mean().item())
