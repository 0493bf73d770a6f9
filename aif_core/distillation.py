"""The amortised policy learning the beliefs that iterative inference reached (thesis §6.1, applied to §6.2).

In hybrid predictive coding (§6.1, Algorithm 2) the bottom-up, amortised predictions are trained toward the
beliefs *after* iterative inference has refined them, so that they learn to shortcut it (Fig. 6.3A: the
amortised accuracy converges to the hybrid model's). CHI's amortised half, SAC's actor, learns from rewards
alone (eq. 6.19-6.20), and a plan it initialises is only as good a start as that actor. The same shortcut
for CHI adds to the actor's loss a regression of its mean action toward the actions the planner executed
(iterative inference's final q, the first mean action of eq. 6.22's last refit).

The weight is relative to the critic's scale, as TD3+BC does (Fujimoto & Gu 2021): SAC's actor loss is
E[alpha log pi(a|s) - Q(s, a)], whose gradient grows with the return's scale, so a fixed weight on a squared
action error would mean something else on every task. Multiplying by the batch's mean |Q| (held constant)
keeps ``weight`` the ratio of the two terms' sizes whatever the reward's units.
"""

from __future__ import annotations

import torch as th

from aif_core.validation import check_nonnegative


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
    check_nonnegative("the distillation weight", weight)
    if actor_actions.shape != planned_actions.shape:
        raise ValueError(
            f"actor actions {tuple(actor_actions.shape)} and planned actions "
            f"{tuple(planned_actions.shape)} must have the same shape"
        )
    scale = q_values.detach().abs().mean()
    return weight * scale * (actor_actions - planned_actions.detach()).pow(2).mean()
