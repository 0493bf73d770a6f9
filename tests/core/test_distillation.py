"""The distillation term of CHI's actor (thesis §6.1's shortcut of iterative inference, applied to §6.2)."""

from __future__ import annotations

import pytest
import torch as th

from aif_core.distillation import plan_distillation_loss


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
