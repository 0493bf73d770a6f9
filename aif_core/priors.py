"""Amortised policy priors for the iterative planner (control as hybrid inference, thesis §6.2.3).

CHI initialises the planner's diagonal Gaussian q(a_{t:T}) with an amortised policy rolled through the
learned model (eq. 6.24-6.25, Algorithm 3). Amortised policies such as SAC's are tanh-squashed Gaussians
a = tanh(u), u ~ N(mu, sigma^2), while the planner's q is a Gaussian over actions in [-1, 1]. Each step's
squashed distribution is therefore replaced by the Gaussian with the same mean and variance (moment
matching, the KL(p || q) projection onto Gaussians). The moments are integrals of tanh against a Gaussian,
computed by the trapezoidal rule on a fixed grid of standard-normal quantiles: deterministic, exponentially
accurate for such smooth integrands, and bounded by construction (the mean lies in [-1, 1] and the spread
in [0, 1]). The delta method (mean tanh(mu), spread (1 - tanh(mu)^2) sigma) is accurate only for small
sigma: it exceeds 1 for a wide pre-squash Gaussian and ignores how squashing pulls the mean inwards, and
SAC's actor starts with sigma near 1 (Gauss-Hermite quadrature, too, fails for wide Gaussians, where tanh
looks like a step to its few nodes).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import torch as th

from aif_core.ensemble import GaussianEnsemble

#: ``policy_fn(states) -> (mu, sigma)``: (B, S) states -> (B, A) mean and std of the pre-squash Gaussian.
PolicyFn = Callable[[th.Tensor], tuple[th.Tensor, th.Tensor]]


class PriorRollout(Protocol):
    """What :func:`amortised_prior` hands its work to when given one: :class:`aif_core.CompiledRollout`,
    which compiles this module's eager rollout (so this module does not import it)."""

    def amortised_prior(
        self, ensemble: GaussianEnsemble, policy_fn: PolicyFn, states: th.Tensor, horizon: int, n_points: int
    ) -> tuple[th.Tensor, th.Tensor]: ...


#: Beyond |u| = 20, tanh(u) equals +-1 to float64 precision (and cosh(u) would soon overflow float32).
_TANH_SATURATION = 20.0
#: The standard-normal grid of the quadrature spans +-8 standard deviations (tail mass below 1e-15).
_GRID_HALF_WIDTH = 8.0


def squashed_gaussian_moments(
    mean: th.Tensor, std: th.Tensor, n_points: int = 257
) -> tuple[th.Tensor, th.Tensor]:
    """Mean and standard deviation of tanh(u), u ~ N(mean, std^2), elementwise, by quadrature.

    The trapezoidal rule on ``n_points`` equally spaced standard-normal values in [-8, 8]. Deviations from
    tanh(mean) are computed as tanh(a) - tanh(b) = sinh(a - b) / (cosh(a) cosh(b)), so a spread of 1e-9 is
    resolved as well as a spread of 1 (a plain E[tanh^2] - E[tanh]^2 would cancel to zero).

    :param mean: pre-squash means, any shape.
    :param std: pre-squash standard deviations, broadcastable to ``mean``, >= 0.
    :param n_points: grid size; the default 257 is accurate to about 1e-3 for std up to SAC's cap e^2
        (the grid spacing times std must stay below the width of tanh's transition, about 1).
    :return: the squashed mean in (-1, 1) and standard deviation in [0, 1], each shaped as ``mean``.
    """
    x = th.linspace(-_GRID_HALF_WIDTH, _GRID_HALF_WIDTH, n_points, dtype=mean.dtype, device=mean.device)
    w = th.exp(-0.5 * x.square())
    w = w / w.sum()
    mean, std = th.broadcast_tensors(mean, std)
    b = mean[..., None]
    z = std[..., None] * x
    a = b + z
    # Away from saturation tanh(a) - tanh(b) = sinh(z) / (cosh(a) cosh(b)) keeps z = a - b exact, where
    # b + z would round it away; a saturated end is +-1 and the plain difference is exact enough.
    exact = (b.abs() <= _TANH_SATURATION) & (a.abs() <= _TANH_SATURATION)
    b_in = b.clamp(-_TANH_SATURATION, _TANH_SATURATION)
    z_in = th.where(exact, z, th.zeros_like(z))
    stable = th.sinh(z_in) / (th.cosh(b_in + z_in) * th.cosh(b_in))
    deviation = th.where(exact, stable, th.tanh(a) - th.tanh(b))
    shift = (w * deviation).sum(-1)
    variance = (w * (deviation - shift[..., None]).square()).sum(-1)
    return th.tanh(mean) + shift, variance.sqrt()


@th.no_grad()
def amortised_prior(
    ensemble: GaussianEnsemble,
    policy_fn: PolicyFn,
    states: th.Tensor,
    horizon: int,
    n_points: int = 257,
    rollout: PriorRollout | None = None,
) -> tuple[th.Tensor, th.Tensor]:
    """Roll an amortised policy through the ensemble to get the planner's initial q(a_{t:T}) (eq. 6.25).

    From the real state s_t, at each of H steps the policy's squashed Gaussian at the current (imagined)
    state is moment-matched (:func:`squashed_gaussian_moments`), its mean action is applied, and the state
    moves to the mean of the ensemble's mixture prediction (the average of the members' means). The
    rollout is deterministic, so the prior is a function of s_t and the weights alone, and its states are
    the expected trajectory of executing the prior's mean sequence.

    :param ensemble: the transition model p_lambda(s_{t+1} | s_t, a_t).
    :param policy_fn: maps (B, S) states to the (B, A) pre-squash mean and std of the amortised policy.
    :param states: (B, S) current states s_t.
    :param horizon: planning horizon H.
    :param n_points: quadrature nodes of the moment matching.
    :param rollout: a :class:`aif_core.CompiledRollout` to compute the same prior compiled, or None (eager).
    :return: mean and standard deviation, each (B, H, A), in the scaled action space [-1, 1].
    """
    if rollout is not None:
        return rollout.amortised_prior(ensemble, policy_fn, states, horizon, n_points)
    means, stds = [], []
    s = states
    for _ in range(horizon):
        mu, sigma = policy_fn(s)
        mean, std = squashed_gaussian_moments(mu, sigma, n_points)
        means.append(mean)
        stds.append(std)
        next_mean, _ = ensemble.next_state_moments(s, mean)
        s = next_mean.mean(0)
    return th.stack(means, 1), th.stack(stds, 1)
