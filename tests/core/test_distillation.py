"""The distillation term of CHI's actor (thesis §6.1's shortcut of iterative inference, applied to §6.2)."""

from __future__ import annotations

import math

import pytest
import torch as th

from aif_core.distillation import DISTILL_STD_FLOOR, plan_distillation_loss, plan_distillation_nll
from aif_core.priors import squashed_gaussian_moments


def test_hand_worked_case():
    actor = th.tensor([[0.5, -0.5], [0.0, 1.0]])
    planned = th.tensor([[1.0, 0.0], [0.0, 0.0]])
    q_values = th.tensor([2.0, -4.0])
    # mean |Q| = 3; squared errors 0.25, 0.25, 0, 1 -> mean 0.375; times 0.4 x 3.
    assert plan_distillation_loss(actor, planned, q_values, 0.4).item() == pytest.approx(0.45)


def test_gradient_pulls_the_actor_to_the_plan_and_leaves_the_rest_alone():
    actor = th.randn(64, 3, requires_grad=True)
    planned = th.randn(64, 3, requires_grad=True)
    q_values = th.randn(64, requires_grad=True)
    plan_distillation_loss(actor, planned, q_values, 1.5).backward()
    scale = q_values.detach().abs().mean()
    expected = 1.5 * scale * 2 * (actor.detach() - planned.detach()) / actor.numel()
    th.testing.assert_close(actor.grad, expected)
    # The targets and the critic's scale are constants of the actor's loss.
    assert planned.grad is None and q_values.grad is None
    # A step along the gradient brings the actor closer to the plan.
    before = (actor - planned).pow(2).sum().item()
    after = (actor.detach() - 0.1 * actor.grad - planned.detach()).pow(2).sum().item()
    assert after < before


def test_scales_with_the_critic_so_the_weight_is_unit_free():
    actor, planned, q_values = th.randn(32, 2), th.randn(32, 2), th.randn(32)
    base = plan_distillation_loss(actor, planned, q_values, 0.4)
    # Rewards in other units scale Q, and so SAC's Q term, by the same factor.
    th.testing.assert_close(plan_distillation_loss(actor, planned, 50 * q_values, 0.4), 50 * base)
    assert plan_distillation_loss(planned, planned, q_values, 0.4).item() == 0.0
    assert plan_distillation_loss(actor, planned, q_values, 0.0).item() == 0.0


@pytest.mark.parametrize("weight", [-0.1, float("nan"), float("inf")])
def test_bad_weight_raises(weight):
    with pytest.raises(ValueError, match="distillation weight"):
        plan_distillation_loss(th.zeros(2, 1), th.zeros(2, 1), th.zeros(2), weight)


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="same shape"):
        plan_distillation_loss(th.zeros(2, 1), th.zeros(2, 2), th.zeros(2), 1.0)


def test_nll_by_hand_for_a_narrow_actor():
    # A near-deterministic actor: its squashed moments are tanh(mu) and about (1 - tanh^2) sigma.
    mu, sigma = th.tensor([[0.0]]), th.tensor([[1e-4]])
    planned, q_values = th.tensor([[0.1]]), th.tensor([4.0])
    variance = 1e-8 + DISTILL_STD_FLOOR**2
    expected = 4.0 * 0.5 * (0.1**2 / variance + math.log(variance))
    assert plan_distillation_nll(mu, sigma, planned, q_values, 1.0).item() == pytest.approx(
        expected, rel=1e-4
    )


def test_nll_fit_recovers_the_planned_actions_mean_and_spread():
    # The maximum-likelihood Gaussian of a sample has the sample's moments: fitting the actor's
    # pre-squash parameters by the loss alone must land its squashed moments on them.
    gen = th.Generator().manual_seed(0)
    n = 500
    planned = (0.3 + 0.2 * th.randn(n, 1, generator=gen)).clamp(-1, 1)
    mu = th.zeros(1, 1, requires_grad=True)
    log_sigma = th.zeros(1, 1, requires_grad=True)
    optimiser = th.optim.Adam([mu, log_sigma], lr=0.05)
    for _ in range(300):
        optimiser.zero_grad()
        loss = plan_distillation_nll(mu.expand(n, 1), log_sigma.exp().expand(n, 1), planned, th.ones(n), 1.0)
        loss.backward()
        optimiser.step()
    mean, std = squashed_gaussian_moments(mu.detach(), log_sigma.detach().exp())
    assert mean.item() == pytest.approx(planned.mean().item(), abs=3e-3)
    floor = DISTILL_STD_FLOOR**2
    assert math.sqrt(std.item() ** 2 + floor) == pytest.approx(planned.std().item(), rel=2e-2)


def test_nll_spread_grows_with_the_distance_of_the_plans():
    # The gradient on the spread: plans far from the actor's mean widen it, plans at its mean narrow it.
    def spread_gradient(offset: float) -> float:
        log_sigma = th.full((64, 1), -1.0, requires_grad=True)
        planned = th.full((64, 1), offset)
        plan_distillation_nll(th.zeros(64, 1), log_sigma.exp(), planned, th.ones(64), 1.0).backward()
        return log_sigma.grad.sum().item()

    assert spread_gradient(0.0) > 0  # descent narrows
    assert spread_gradient(0.9) < 0  # descent widens
