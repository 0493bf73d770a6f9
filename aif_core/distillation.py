"""The amortised policy learning the beliefs that iterative inference reached (thesis §6.1, applied to §6.2).

In hybrid predictive coding (§6.1, Algorithm 2) the bottom-up, amortised predictions are trained toward the
beliefs *after* iterative inference has refined them, so that they learn to shortcut it (Fig. 6.3A: the
amortised accuracy converges to the hybrid model's). CHI's amortised half, SAC's actor, learns from rewards
alone (eq. 6.19-6.20), and a plan it initialises is only as good a start as that actor. The same shortcut
for CHI adds to the actor's loss a regression of its mean action toward the actions the planner executed
(iterative inference's final q, the first mean action of eq. 6.22's last refit).

Two targets: the plan's action alone (:func:`plan_distillation_loss`, a squared error on the actor's mean
action), or the action under the actor's distribution as the planner sees it, the moment-matched Gaussian of
its squashed policy that initialises the plan (:func:`plan_distillation_nll`, a Gaussian negative
log-likelihood). The second also fits the actor's spread to how far the plans land from its mean: where the
world changes and the plans move away from what the actor proposes, the amortised spread grows with the
distance, as Fig. 6.9C has it.

The weight is relative to the critic's scale, as TD3+BC does (Fujimoto & Gu 2021): SAC's actor loss is
E[alpha log pi(a|s) - Q(s, a)], whose gradient grows with the return's scale, so a fixed weight on a squared
action error would mean something else on every task. Multiplying by the batch's mean |Q| (held constant)
keeps ``weight`` the ratio of the two terms' sizes whatever the reward's units.
"""

from __future__ import annotations

import torch as th

from aif_core.priors import squashed_gaussian_moments
from aif_core.validation import check_nonnegative

#: The spread below which the likelihood fit stops narrowing the actor, sqrt(std^2 + floor^2): in [-1, 1]
#: actions a plan's candidates closer than this are the same plan, and the NLL of an exact match would
#: diverge.
DISTILL_STD_FLOOR = 0.01


def _scale(weight: float, q_values: th.Tensor, predicted: th.Tensor, planned: th.Tensor) -> th.Tensor:
    """weight x mean|Q|, held constant, after checking the weight and the shapes."""
    check_nonnegative("the distillation weight", weight)
    if predicted.shape != planned.shape:
        raise ValueError(
            f"actor actions {tuple(predicted.shape)} and planned actions {tuple(planned.shape)} must have "
            "the same shape"
        )
    return weight * q_values.detach().abs().mean()


def plan_distillation_loss(
    actor_actions: th.Tensor, planned_actions: th.Tensor, q_values: th.Tensor, weight: float
) -> th.Tensor:
    """weight x mean|Q| x mean (mu(s) - a_plan)^2, to be added to SAC's actor loss.

    :param actor_actions: (B, A) the actor's mean (deterministic, squashed) actions at the batch's states;
        the gradient flows through these.
    :param planned_actions: (B, A) the actions the planner executed at those states, in the same scaled
        action space.
    :param q_values: (B,) or (B, 1) the critic's values at those states; only their mean absolute value is
        used, and no gradient flows through it.
    :param weight: the ratio of this term to the Q term, >= 0 (TD3+BC's alpha = 2.5 is a weight of 0.4).
    :return: the scalar loss.
    """
    scale = _scale(weight, q_values, actor_actions, planned_actions)
    return scale * (actor_actions - planned_actions.detach()).pow(2).mean()


def plan_distillation_nll(
    pre_squash_mean: th.Tensor,
    pre_squash_std: th.Tensor,
    planned_actions: th.Tensor,
    q_values: th.Tensor,
    weight: float,
    std_floor: float = DISTILL_STD_FLOOR,
) -> th.Tensor:
    """weight x mean|Q| x mean NLL of the planned actions under the actor's moment-matched Gaussian.

    The actor's tanh-squashed Gaussian N(mu, sigma^2) becomes the Gaussian N(m, s^2) of the same moments
    (:func:`aif_core.priors.squashed_gaussian_moments`, the planner's view of it, eq. 6.25), and the loss is
    (a - m)^2 / (2 v) + ln(v) / 2 with v = s^2 + ``std_floor``^2, per action dimension (the constant
    ln(2 pi) / 2 left out). Its minimum over (m, s) is at the planned actions' mean and spread.

    :param pre_squash_mean: (B, A) the actor's pre-squash means mu(s); gradients flow through them.
    :param pre_squash_std: (B, A) its pre-squash standard deviations sigma(s); gradients flow through them.
    :param planned_actions: (B, A) the actions the planner executed at those states, in [-1, 1].
    :param q_values: (B,) or (B, 1) the critic's values there; only their mean |Q| is used, without gradient.
    :param weight: the ratio of this term to the Q term, >= 0.
    :param std_floor: the spread added in quadrature, > 0 (:data:`DISTILL_STD_FLOOR`).
    :return: the scalar loss.
    """
    scale = _scale(weight, q_values, pre_squash_mean, planned_actions)
    mean, std = squashed_gaussian_moments(pre_squash_mean, pre_squash_std)
    variance = std.square() + std_floor**2
    nll = 0.5 * ((planned_actions.detach() - mean).square() / variance + variance.log())
    return scale * nll.mean()
