"""Particle propagation through the ensemble and scoring of action sequences (Algorithm 1, SPEC §2).

Every candidate sequence is followed by P particles. At each imagined step all E members are evaluated on
each particle's *same* input state, so the spread of their predictions is the mutual information of the
next state with the parameters; the particle then moves to a draw from the members' mixture. Only the
horizon is a Python loop: candidates, particles and members are batch dimensions of one matmul per layer.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch as th

from aif_core.ensemble import GaussianEnsemble
from aif_core.objectives import Objective
from aif_core.reward import RewardFn


@dataclass
class SequenceScores:
    """Scores of candidate sequences, each (B, N): the total and its unweighted parts, particle-averaged.

    ``score`` and ``extrinsic`` are float64 (the extrinsic sum of rewards of any size stays finite);
    ``epistemic`` keeps the states' dtype.
    """

    score: th.Tensor
    extrinsic: th.Tensor
    epistemic: th.Tensor


def imagine_step(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    objective: Objective,
    states: th.Tensor,
    actions: th.Tensor,
    generator: th.Generator | None = None,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """One imagined step from (s_tau, a_tau) for a flat batch of particles.

    :param ensemble: the transition model.
    :param reward_fn: learned reward model or user function, called as ``reward_fn(s, a, s_next)``.
    :param objective: the objective whose per-step values are computed.
    :param states: (M, S) particle states s_tau.
    :param actions: (M, A) actions a_tau in [-1, 1].
    :param generator: optional random generator.
    :return: next states (M, S), extrinsic values (M,), epistemic values (M,).
    """
    if objective.uses_members:
        mean, logvar = ensemble(states, actions)
        next_states = ensemble.sample_next_state(states, mean, logvar, generator)
    else:
        # Reward-only scores need just the mixture draw: evaluate the drawn member alone.
        mean = logvar = None
        next_states = ensemble.sample_one_member(states, actions, generator)
    # The reward of step tau is scored on (s_tau, a_tau), the pairing it was trained on (SPEC §1).
    reward = reward_fn(states, actions, next_states)
    extrinsic, epistemic = objective.step_values(reward, mean, logvar, generator)
    return next_states, extrinsic, epistemic


def score_sequences(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    objective: Objective,
    states: th.Tensor,
    actions: th.Tensor,
    n_particles: int = 1,
    generator: th.Generator | None = None,
) -> SequenceScores:
    """Score action sequences from a batch of start states by propagating particles.

    :param ensemble: the transition model.
    :param reward_fn: learned reward model or user function.
    :param objective: the objective to score.
    :param states: (B, S) start states, one per environment.
    :param actions: (B, N, H, A) candidate sequences in [-1, 1].
    :param n_particles: particles P per candidate.
    :param generator: optional random generator.
    :return: :class:`SequenceScores` with (B, N) tensors, each summed over the horizon.
    """
    n_batch, n_cand, horizon, action_dim = actions.shape
    if states.shape != (n_batch, ensemble.state_dim):
        raise ValueError(
            f"states must have shape ({n_batch}, {ensemble.state_dim}), got {tuple(states.shape)}"
        )
    shape = (n_batch, n_cand, n_particles)
    x = states[:, None, None, :].expand(*shape, -1).reshape(-1, states.shape[-1])
    # The extrinsic sum is float64, like the step values: extreme rewards must not overflow the score.
    extrinsic = th.zeros(x.shape[0], device=x.device, dtype=th.float64)
    epistemic = th.zeros(x.shape[0], device=x.device, dtype=x.dtype)
    for t in range(horizon):
        a = actions[:, :, None, t, :].expand(*shape, action_dim).reshape(-1, action_dim)
        x, ext, epi = imagine_step(ensemble, reward_fn, objective, x, a, generator)
        extrinsic += ext
        epistemic += epi
    extrinsic = extrinsic.view(shape).mean(-1)
    epistemic = epistemic.view(shape).mean(-1)
    return SequenceScores(objective.combine(extrinsic, epistemic), extrinsic, epistemic)
