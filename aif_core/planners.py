"""Iterative planners over a diagonal Gaussian q(pi) on action sequences in [-1, 1]^{H x A}.

One loop, two refit rules (thesis §3.4.3 and §6.2.2):

- ``"cem"`` (§3.4.3): refit to the uniform mean and spread of the top-k candidates.
- ``"mirror"`` (VI-MPC, §6.2.2, eq. 6.18 and 6.21-6.23): weights w_k ∝ exp(R_k / beta) q(a_k)^(-kappa),
  computed in log space with log-sum-exp so that returns of any size give finite weights; kappa = 0 is
  MPPI. The refit is the weighted mean and standard deviation. A fixed beta far below the spread of the
  returns puts all weight on one candidate (an effective sample size near 1) and the plan collapses onto
  one noisy sample. With ``relative_beta = c > 0`` the temperature is max(beta, c x the standard deviation
  of the iteration's scores): never sharper than exp(z / c) on standardised scores (c = 1 keeps an
  effective sample size of about N / e for normally spread scores, whatever the reward's scale), while
  beta still sets the return differences below which candidates count as equal. That floor is what makes
  a confident prior that the model agrees with stay put (KL(initial || final) near 0, thesis Fig. 6.9);
  a temperature that only followed the spread would sharpen every plan by the same factor.

Either rule can carry a share of each iteration's best candidates into the next iteration's sample
(``keep_elites``, iCEM's practice), where they are scored again beside the new draws, so a good sequence
found early is not lost to sampling noise.

Candidates are clamped into the action bounds before scoring, so every scored (and every refitted) action
is feasible and the mean, a convex combination of feasible actions, stays feasible. Planning runs for a
batch of B start states at once; only the iteration loop is Python.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch as th

UPDATES = ("cem", "mirror")

#: ``score_fn(actions) -> scores``: (B, N, H, A) candidate sequences -> (B, N) scores to maximise.
ScoreFn = Callable[[th.Tensor], th.Tensor]


def gaussian_kl(mean_q: th.Tensor, std_q: th.Tensor, mean_p: th.Tensor, std_p: th.Tensor) -> th.Tensor:
    """KL(q || p) of diagonal Gaussians over (..., H, A), summed over the last two dims -> (...)."""
    var_ratio = (std_q / std_p).square()
    return 0.5 * (var_ratio + ((mean_q - mean_p) / std_p).square() - 1.0 - var_ratio.log()).sum((-2, -1))


def _finite_std(scores: th.Tensor) -> th.Tensor:
    """(B,) standard deviation of each row's finite scores (0 when it has fewer than two)."""
    finite = th.isfinite(scores)
    count = finite.sum(1).clamp_min(1)
    values = th.where(finite, scores, th.zeros_like(scores))
    mean = values.sum(1) / count
    return (th.where(finite, (values - mean[:, None]).square(), th.zeros_like(scores)).sum(1) / count).sqrt()


def shift_plan(mean: th.Tensor, fill: float = 0.0) -> th.Tensor:
    """Warm start: drop the executed first step of a (B, H, A) plan and append ``fill`` at the end."""
    return th.cat([mean[:, 1:], th.full_like(mean[:, :1], fill)], dim=1)


@dataclass
class PlanResult:
    """Outcome of one planning call.

    :param mean: (B, H, A) final mean sequence; ``mean[:, 0]`` is the action to execute.
    :param std: (B, H, A) final spread.
    :param n_iterations: iterations actually run (fewer than asked when early stopping triggered).
    :param kl_init_final: (B,) KL(initial q || final q), the CHI diagnostic of Fig. 6.9.
    :param best_score: (B,) best candidate score of the last iteration.
    """

    mean: th.Tensor
    std: th.Tensor
    n_iterations: int
    kl_init_final: th.Tensor
    best_score: th.Tensor


class SequencePlanner:
    """CEM or mirror-descent refits of a diagonal Gaussian over action sequences.

    :param action_dim: size A of one action.
    :param horizon: planning horizon H (thesis: 30; original code 12-30 per task).
    :param n_candidates: candidates N sampled per iteration (thesis: 700).
    :param n_iterations: iterations I (thesis: 7).
    :param update: ``"cem"`` or ``"mirror"``.
    :param top_k: CEM elites M (thesis: 70); unused by ``"mirror"``.
    :param kappa: mirror descent's entropy weight kappa (eq. 6.22); 0 gives MPPI.
    :param beta: mirror descent's inverse step size beta (eq. 6.22), > 0.
    :param momentum: share of the previous mean and std kept at each refit (0 = plain refit).
    :param init_std: spread of q at the start of a plan without a prior (thesis: N(0, I), so 1).
    :param min_std: floor of the refitted spread (0 lets q collapse onto one sequence).
    :param kl_tol: stop iterating once KL(q_i || q_{i-1}) per dimension is below this for every start
        state (adaptive compute, §6.2.6); None always runs ``n_iterations``.
    :param relative_beta: c >= 0: mirror descent's temperature is max(beta, c x the standard deviation of
        the candidates' scores); 0 keeps the plain beta.
    :param keep_elites: share of the candidates, in [0, 1), replaced at each iteration after the first by
        the previous iteration's best (CEM: the best of its elites).
    """

    def __init__(
        self,
        action_dim: int,
        horizon: int = 30,
        n_candidates: int = 700,
        n_iterations: int = 7,
        update: str = "cem",
        top_k: int = 70,
        kappa: float = 0.0,
        beta: float = 1.0,
        momentum: float = 0.0,
        init_std: float = 1.0,
        min_std: float = 0.0,
        kl_tol: float | None = None,
        relative_beta: float = 0.0,
        keep_elites: float = 0.0,
    ) -> None:
        if update not in UPDATES:
            raise ValueError(f"unknown planner update {update!r}; choose one of {UPDATES}")
        for name, value in (
            ("horizon", horizon),
            ("n_candidates", n_candidates),
            ("n_iterations", n_iterations),
        ):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if update == "cem" and not 1 <= top_k <= n_candidates:
            raise ValueError(f"top_k must be in [1, n_candidates={n_candidates}], got {top_k}")
        if not beta > 0:
            raise ValueError(f"beta must be > 0, got {beta}")
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f"momentum must be in [0, 1), got {momentum}")
        if not init_std > 0 or min_std < 0:
            raise ValueError(f"need init_std > 0 and min_std >= 0, got {init_std} and {min_std}")
        if not (math.isfinite(relative_beta) and relative_beta >= 0):
            raise ValueError(f"relative_beta must be finite and >= 0, got {relative_beta}")
        if not 0.0 <= keep_elites < 1.0:
            raise ValueError(f"keep_elites must be in [0, 1), got {keep_elites}")
        self.action_dim = action_dim
        self.horizon = horizon
        self.n_candidates = n_candidates
        self.n_iterations = n_iterations
        self.update = update
        self.top_k = top_k
        self.kappa = kappa
        self.beta = beta
        self.momentum = momentum
        self.init_std = init_std
        self.min_std = min_std
        self.kl_tol = kl_tol
        self.relative_beta = relative_beta
        self.keep_elites = keep_elites
        self.n_kept = int(keep_elites * n_candidates)
        if update == "cem":
            self.n_kept = min(self.n_kept, top_k)

    def initial(self, n_batch: int, device: th.device | str = "cpu") -> tuple[th.Tensor, th.Tensor]:
        """The prior-free q: N(0, init_std^2) per step and action dimension, each (B, H, A)."""
        mean = th.zeros(n_batch, self.horizon, self.action_dim, device=device)
        return mean, th.full_like(mean, self.init_std)

    def _weights(self, noise: th.Tensor, std: th.Tensor, scores: th.Tensor) -> th.Tensor:
        """Normalised refit weights (B, N) over the candidates."""
        if self.update == "cem":
            elite = scores.topk(self.top_k, dim=1).indices
            return th.zeros_like(scores).scatter_(1, elite, 1.0 / self.top_k)
        temperature = th.full_like(scores[:, :1], self.beta)
        if self.relative_beta > 0:
            temperature = temperature.clamp_min(self.relative_beta * _finite_std(scores)[:, None])
        log_w = scores / temperature
        if self.kappa != 0.0:  # MPPI (kappa = 0) needs no density: skip a pass over all candidates
            # ln q(a_k) of the unclamped draw under the current q: ln N(eps) - sum ln std.
            log_q = -0.5 * noise.square().sum((-2, -1)) - std.log().sum((-2, -1))[:, None]
            log_w = log_w - self.kappa * (log_q - 0.5 * noise[0, 0].numel() * math.log(2 * math.pi))
        # Non-finite scores (a diverged model) get zero weight rather than NaN weights.
        log_w = th.where(th.isfinite(log_w), log_w, th.full_like(log_w, -math.inf))
        all_bad = th.isinf(log_w).all(1, keepdim=True)
        log_w = th.where(all_bad, th.zeros_like(log_w), log_w)
        return th.softmax(log_w, dim=1)

    @th.no_grad()
    def plan(
        self,
        score_fn: ScoreFn,
        init_mean: th.Tensor,
        init_std: th.Tensor | None = None,
        generator: th.Generator | None = None,
        alternative: tuple[th.Tensor, th.Tensor] | None = None,
        alternative_share: float = 0.5,
    ) -> PlanResult:
        """Refit q(pi) for B start states.

        :param score_fn: maps (B, N, H, A) candidates to (B, N) scores to maximise.
        :param init_mean: (B, H, A) initial mean: a shifted warm start, a policy prior or zeros.
        :param init_std: (B, H, A) initial spread; defaults to ``init_std`` everywhere.
        :param generator: optional random generator for the candidate draws.
        :param alternative: a second initial Gaussian, (B, H, A) mean and spread, or None. The first
            iteration then draws ``alternative_share`` of its candidates from it and the rest from the
            initial q, and the refit weighs them all by their scores alone: a proposal whose candidates
            score badly gets little weight, whichever of the two it is. Their densities enter the
            mirror-descent weights (``kappa``) as if drawn from the initial q, as kept elites do.
        :param alternative_share: that share, in (0, 1].
        :return: :class:`PlanResult`; its KL is measured from the initial q (``init_mean``, ``init_std``).
        """
        if alternative is not None and not 0.0 < alternative_share <= 1.0:
            raise ValueError(f"alternative_share must be in (0, 1], got {alternative_share}")
        mean = init_mean.clamp(-1.0, 1.0)
        std = th.full_like(mean, self.init_std) if init_std is None else init_std.clamp_min(1e-6)
        mean0, std0 = mean, std
        n_batch = mean.shape[0]
        best = th.full((n_batch,), -math.inf, device=mean.device)
        iterations = 0
        kept: th.Tensor | None = None
        while iterations < self.n_iterations:
            iterations += 1
            shape = (n_batch, self.n_candidates, self.horizon, self.action_dim)
            noise = th.randn(shape, device=mean.device, dtype=mean.dtype, generator=generator)
            samples = (mean[:, None] + std[:, None] * noise).clamp_(-1.0, 1.0)
            if iterations == 1 and alternative is not None:
                n_alt = max(1, round(alternative_share * self.n_candidates))
                alt_mean, alt_std = alternative[0].clamp(-1.0, 1.0), alternative[1].clamp_min(1e-6)
                alt_shape = (n_batch, n_alt, self.horizon, self.action_dim)
                alt_noise = th.randn(alt_shape, device=mean.device, dtype=mean.dtype, generator=generator)
                samples[:, :n_alt] = (alt_mean[:, None] + alt_std[:, None] * alt_noise).clamp_(-1.0, 1.0)
                noise[:, :n_alt] = (samples[:, :n_alt] - mean[:, None]) / std[:, None]
            if kept is not None:
                # The last draws make room for the previous iteration's best, as if drawn from this q.
                samples[:, -self.n_kept :] = kept
                noise[:, -self.n_kept :] = (kept - mean[:, None]) / std[:, None]
            scores = score_fn(samples)
            if self.n_kept > 0:
                best_index = scores.topk(self.n_kept, dim=1).indices
                kept = samples.gather(1, best_index[..., None, None].expand(-1, -1, *samples.shape[2:]))
            best = scores.max(dim=1).values
            # Scores may be float64 (extreme rewards); q stays in the candidates' dtype.
            w = self._weights(noise, std, scores).to(samples.dtype)[..., None, None]
            # A convex combination of feasible actions, up to rounding: clamp so the bounds hold exactly.
            new_mean = (w * samples).sum(1).clamp_(-1.0, 1.0)
            new_std = ((w * (samples - new_mean[:, None]).square()).sum(1)).sqrt().clamp_min(self.min_std)
            new_mean = self.momentum * mean + (1 - self.momentum) * new_mean
            new_std = (self.momentum * std + (1 - self.momentum) * new_std).clamp_min(1e-6)
            converged = self.kl_tol is not None and bool(
                (gaussian_kl(new_mean, new_std, mean, std) / mean[0].numel() < self.kl_tol).all()
            )
            mean, std = new_mean, new_std
            if converged:
                break
        return PlanResult(mean, std, iterations, gaussian_kl(mean0, std0, mean, std), best)
