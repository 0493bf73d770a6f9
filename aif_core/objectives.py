"""Terms of the policy objective: free energy of the expected future and its baselines (thesis eq. 3.13-3.18).

Each term is a function of the quantities a rollout step produces: the mean reward f(s_tau, a_tau) of the
unit-variance reward likelihood, and every ensemble member's Gaussian prediction of the next state, all
members evaluated on the *same* input state. :class:`Objective` composes them, applying each weight once.

Information-gain estimators (the mutual information I(s_tau; theta) of eq. 3.13's third term):

- ``"kl"`` (default): the pairwise-distance estimator of Kolchinsky & Tracey (2017) with D = KL, an upper
  bound on the mutual information. Deterministic, 0 (up to rounding) when members agree and ln E when they are
  fully separated; for small disagreements it is about twice the true value (two unit-variance members at
  distance d: d^2/4 against d^2/8). Chosen as the default because it is a guaranteed bound with the right
  limits, so its scale against the extrinsic term is predictable.
- ``"bhattacharyya"``: the same estimator with the Bhattacharyya distance, a lower bound (d^2/16 above).
- ``"renyi"``: the Jensen-Renyi divergence of order 2 used by MAX (Shyam et al. 2019), closed form for
  Gaussian mixtures; not a bound (clamped at 0), but exact to second order for equal-variance members
  (d^2/8 above).
- ``"knn"``: the original code's estimate, Kozachenko-Leonenko k-NN entropy of one sample per member minus
  the members' mean entropy; noisy with 5-25 members and kept for comparison only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch as th

OBJECTIVES = ("feef", "efe", "reward", "variance", "info", "random")
IG_ESTIMATORS = ("kl", "bhattacharyya", "renyi", "knn")


def _pairwise_info_gain(log_affinity: th.Tensor) -> th.Tensor:
    """-sum_i w_i ln sum_j w_j exp(-D_ij) with uniform weights w = 1/E; ``log_affinity`` = -D, (E, E, M)."""
    n_members = log_affinity.shape[0]
    return (math.log(n_members) - th.logsumexp(log_affinity, dim=1)).mean(0).clamp_min(0.0)


def pairwise_kl(mean: th.Tensor, var: th.Tensor) -> th.Tensor:
    """KL(p_i || p_j) between every pair of diagonal Gaussians of variances ``var``, (E, M, S) -> (E, E, M).

    KL_ij = 1/2 [sum_s ln var_j - sum_s ln var_i + sum_s (var_i + (mu_i - mu_j)^2) / var_j - S]: the
    log-determinants and the precisions are per member, so the E^2 pairs cost only a difference, a square,
    an add and a product per dimension (this runs at every imagined step of a plan).
    """
    precision = var.reciprocal()
    spread = (mean.unsqueeze(1) - mean.unsqueeze(0)).square() + var.unsqueeze(1)  # [i, j]
    quadratic = (spread * precision.unsqueeze(0)).sum(-1)
    logdet = var.log().sum(-1)
    return 0.5 * (logdet.unsqueeze(0) - logdet.unsqueeze(1) + quadratic - mean.shape[-1])


def pairwise_bhattacharyya(mean: th.Tensor, var: th.Tensor) -> th.Tensor:
    """Bhattacharyya distance between every pair of diagonal Gaussians of variances ``var``, (E, M, S) ->
    (E, E, M)."""
    average = 0.5 * (var.unsqueeze(1) + var.unsqueeze(0))  # [i, j]
    logvar = var.log()
    log_ratio = average.log() - 0.5 * (logvar.unsqueeze(1) + logvar.unsqueeze(0))
    return (0.125 * (mean.unsqueeze(1) - mean.unsqueeze(0)).square() / average + 0.5 * log_ratio).sum(-1)


def jensen_renyi_divergence(mean: th.Tensor, var: th.Tensor) -> th.Tensor:
    """Order-2 Jensen-Renyi divergence H_2[mix] - mean_i H_2[p_i] of diagonal Gaussians of variances ``var``,
    (E, M, S) -> (M,).

    With z_ij = N(mu_i; mu_j, Sigma_i + Sigma_j), H_2[mixture] = -ln mean_ij z_ij and H_2[p_i] = -ln z_ii.
    """
    n_members = mean.shape[0]
    var_sum = var.unsqueeze(1) + var.unsqueeze(0)
    squared = (mean.unsqueeze(1) - mean.unsqueeze(0)).square()
    log_z = -0.5 * (th.log(2 * math.pi * var_sum) + squared / var_sum).sum(-1)  # (E, E, M)
    log_z_self = -0.5 * (math.log(4 * math.pi) + var.log()).sum(-1)  # (E, M), z_ii in closed form
    mixture = 2 * math.log(n_members) - th.logsumexp(log_z.flatten(0, 1), dim=0)
    # Order-2 Renyi entropy is not concave, so unequal variances can push the divergence slightly below 0.
    return (mixture + log_z_self.mean(0)).clamp_min(0.0)


def knn_information_gain(
    mean: th.Tensor, logvar: th.Tensor, k: int = 1, generator: th.Generator | None = None
) -> th.Tensor:
    """Original-code estimator: k-NN entropy of one sample per member minus the mean member entropy.

    :param mean: (E, M, S) member means.
    :param logvar: (E, M, S) member log-variances.
    :param k: neighbour rank of the Kozachenko-Leonenko estimator (needs E > k).
    :param generator: optional torch generator for the samples.
    :return: (M,) estimates; not clamped, so they can be negative, as the original's were.
    """
    n_members, _, dim = mean.shape
    if n_members <= k:
        raise ValueError(f"the k-NN estimator needs more members than k={k}, got {n_members}")
    noise = th.randn(mean.shape, dtype=mean.dtype, device=mean.device, generator=generator)
    samples = (mean + (0.5 * logvar).exp() * noise).transpose(0, 1)  # (M, E, S)
    dist = th.cdist(samples, samples)
    kth = dist.topk(k + 1, dim=-1, largest=False).values[..., k].clamp_min(1e-12)  # rank 0 is the sample
    log_unit_ball = 0.5 * dim * math.log(math.pi) - math.lgamma(0.5 * dim + 1.0)
    digamma = th.special.digamma(th.tensor([float(n_members), float(k)], dtype=mean.dtype))
    mixture_entropy = (digamma[0] - digamma[1]).item() + log_unit_ball + dim * kth.log().mean(-1)
    member_entropy = (0.5 * logvar + 0.5 * math.log(2 * math.pi * math.e)).sum(-1).mean(0)
    return mixture_entropy - member_entropy


def information_gain(
    mean: th.Tensor, logvar: th.Tensor, estimator: str = "kl", generator: th.Generator | None = None
) -> th.Tensor:
    """Parameter information gain IG = H[E_theta q(s|theta)] - E_theta H[q(s|theta)] (eq. 3.13).

    :param mean: (E, M, S) member means, all members evaluated on the same M input states.
    :param logvar: (E, M, S) member log-variances.
    :param estimator: one of ``IG_ESTIMATORS`` (see the module docstring).
    :param generator: random generator, used by ``"knn"`` only.
    :return: (M,) information gain in nats, in [0, ln E] for the pairwise estimators and ``"renyi"``.
    """
    return information_gain_from_variance(mean, logvar.exp(), estimator, generator)


def information_gain_from_variance(
    mean: th.Tensor, var: th.Tensor, estimator: str = "kl", generator: th.Generator | None = None
) -> th.Tensor:
    """:func:`information_gain` of members given by their variances ``var`` (E, M, S) instead of
    log-variances: what the planner computes, since every estimator needs the variances and a rollout gets
    them without logarithms (:meth:`aif_core.GaussianEnsemble.mean_variance`)."""
    if estimator == "kl":
        return _pairwise_info_gain(-pairwise_kl(mean, var))
    if estimator == "bhattacharyya":
        return _pairwise_info_gain(-pairwise_bhattacharyya(mean, var))
    if estimator == "renyi":
        return jensen_renyi_divergence(mean, var)
    if estimator == "knn":
        return knn_information_gain(mean, var.log(), generator=generator)
    raise ValueError(f"unknown information-gain estimator {estimator!r}; choose one of {IG_ESTIMATORS}")


def gaussian_kl_1d(mean_q: th.Tensor, std_q: float, mean_p: float, std_p: float) -> th.Tensor:
    """KL(N(mean_q, std_q^2) || N(mean_p, std_p^2)) in closed form."""
    return math.log(std_p / std_q) + (std_q**2 + (mean_q - mean_p).square()) / (2 * std_p**2) - 0.5


def feef_extrinsic_kl(
    reward_mean: th.Tensor, preferred_reward: float, preferred_std: float = 1.0, reward_std: float = 1.0
) -> th.Tensor:
    """FEEF extrinsic term KL(q(o_r | s, theta, pi) || p^Phi(o_r)) (eq. 3.18), q = N(f, reward_std^2)."""
    return gaussian_kl_1d(reward_mean, reward_std, preferred_reward, preferred_std)


def efe_log_preference(
    reward_mean: th.Tensor, preferred_reward: float, preferred_std: float = 1.0, reward_std: float = 1.0
) -> th.Tensor:
    """EFE extrinsic value E_{q(o_r)}[ln p^Phi(o_r)] (eq. 3.13) for q = N(f, reward_std^2)."""
    return -0.5 * math.log(2 * math.pi * preferred_std**2) - (
        reward_std**2 + (reward_mean - preferred_reward).square()
    ) / (2 * preferred_std**2)


def ensemble_variance(logvar: th.Tensor) -> th.Tensor:
    """The 'variance' baseline's bonus (thesis §3.5: 'maximize the output variance of the transition model').

    The members' predicted (aleatoric) variance, summed over state dims and averaged over members, in
    normalised units: (E, M, S) -> (M,). The original code summed over the members instead, E times this
    value, so its bonus at a given weight equals ours at ``info_weight * E``.
    """
    return _summed_variance(logvar.exp())


def _summed_variance(var: th.Tensor) -> th.Tensor:
    """:func:`ensemble_variance` of the variances themselves."""
    return var.sum(-1).mean(0)


@dataclass
class Objective:
    """The score -F~_pi of an action sequence, summed over steps: w_info * epistemic + w_extr * extrinsic.

    Per step (eq. 3.18 and the ch. 3.5 baselines):

    ========== ================================= =====================================
    name       extrinsic value                   epistemic value
    ========== ================================= =====================================
    feef       -KL(N(f, 1) || N(r*, sigma*^2))   information gain
    efe        E[ln N(o_r; r*, sigma*^2)]        information gain
    reward     f (expected reward)               0
    variance   f                                 ensemble output variance
    info       0                                 information gain (reward-free)
    random     (no planning: uniform actions)
    ========== ================================= =====================================

    With ``preferred_reward=None`` the extrinsic value of feef and efe is the expected reward: for a dense
    reward with no known maximum this is the limit the thesis points to (eq. 3.6).

    :param name: one of ``OBJECTIVES``.
    :param info_weight: weight of the epistemic value.
    :param extrinsic_weight: weight of the extrinsic value.
    :param preferred_reward: mean r* of the preference prior (the task's maximum reward), or None.
    :param preferred_reward_std: standard deviation sigma* of the preference prior.
    :param ig_estimator: information-gain estimator, one of ``IG_ESTIMATORS``.
    :param ig_variance_floor: variance added to every member's predicted variance before the information
        gain is estimated, in the ensemble's normalised delta units (1 = the variance of the state changes
        in the data). On deterministic tasks the members' variances shrink until any disagreement
        separates them and the gain sits at ln E everywhere; with a floor, disagreements are measured
        against a fixed resolution, so the gain is low where the members agree to within it (familiar
        inputs) and still rises to ln E where they do not. 0 (the thesis' estimator) adds nothing.
    :param ig_dims: the state dimensions whose information gain is measured, or None for all (the thesis).
        The members' predictions are diagonal Gaussians, so the gain of a subset is the same estimator on
        those dimensions alone: the mutual information of the parameters with that part of the next state
        (e.g. a robot's position, so that exploration pays for new places rather than new joint motions).
        Only the information gain is restricted; the "variance" baseline still sums every dimension.
    """

    name: str = "feef"
    info_weight: float = 1.0
    extrinsic_weight: float = 1.0
    preferred_reward: float | None = None
    preferred_reward_std: float = 1.0
    ig_estimator: str = "kl"
    ig_variance_floor: float = 0.0
    ig_dims: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if self.ig_dims is not None:
            dims = tuple(self.ig_dims)
            if not dims or len(set(dims)) != len(dims) or any(not isinstance(d, int) or d < 0 for d in dims):
                raise ValueError(
                    f"ig_dims must be distinct state indices >= 0 (or None), got {self.ig_dims!r}"
                )
            self.ig_dims = dims
        if self.name not in OBJECTIVES:
            raise ValueError(f"unknown objective {self.name!r}; choose one of {OBJECTIVES}")
        if self.ig_estimator not in IG_ESTIMATORS:
            raise ValueError(f"unknown ig_estimator {self.ig_estimator!r}; choose one of {IG_ESTIMATORS}")
        if not 0 < self.preferred_reward_std < math.inf:
            raise ValueError(f"preferred_reward_std must be finite and > 0, got {self.preferred_reward_std}")
        if self.preferred_reward is not None and not math.isfinite(self.preferred_reward):
            raise ValueError(
                f"preferred_reward must be finite or None, got {self.preferred_reward} (every score would be "
                "NaN)"
            )
        if not (math.isfinite(self.ig_variance_floor) and self.ig_variance_floor >= 0):
            raise ValueError(f"ig_variance_floor must be finite and >= 0, got {self.ig_variance_floor}")
        for name in ("info_weight", "extrinsic_weight"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")

    def check_state_dim(self, state_dim: int) -> None:
        """``ValueError`` unless every index of ``ig_dims`` names one of ``state_dim`` dimensions."""
        if self.ig_dims is not None and max(self.ig_dims) >= state_dim:
            raise ValueError(f"ig_dims {self.ig_dims} index a state of {state_dim} dimensions")

    @property
    def uses_members(self) -> bool:
        """Whether the epistemic value needs every member's moments (else one member per particle will do)."""
        return self.info_weight != 0 and self.name in ("feef", "efe", "info", "variance")

    @property
    def plans(self) -> bool:
        """Whether actions are planned (every objective but ``random``)."""
        return self.name != "random"

    def step_values(
        self,
        reward_mean: th.Tensor,
        mean: th.Tensor | None,
        logvar: th.Tensor | None,
        generator: th.Generator | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """Unweighted extrinsic and epistemic values of one imagined step.

        :param reward_mean: (M,) mean reward f(s_tau, a_tau).
        :param mean: (E, M, S) member means of the next state, same input state for every member; may be
            None when :attr:`uses_members` is False.
        :param logvar: (E, M, S) member log-variances, or None likewise.
        :param generator: random generator for the ``knn`` estimator.
        :return: extrinsic value (M,), float64, and epistemic value (M,) in ``reward_mean``'s dtype.
        """
        epistemic = (
            self.epistemic_value(mean, logvar, generator) if self.uses_members else th.zeros_like(reward_mean)
        )
        return self.extrinsic_value(reward_mean), epistemic

    def extrinsic_value(self, reward_mean: th.Tensor) -> th.Tensor:
        """Unweighted extrinsic value (M,), float64, of one imagined step from the mean reward (M,).

        In float64: the squared distance to the preference overflows float32 for rewards beyond ~1e19, which
        would score every candidate -inf and leave the plan arbitrary.
        """
        reward64 = reward_mean.double()
        if self.name == "info":
            return th.zeros_like(reward64)
        if self.name in ("feef", "efe") and self.preferred_reward is not None:
            if self.name == "feef":
                return -feef_extrinsic_kl(reward64, self.preferred_reward, self.preferred_reward_std)
            return efe_log_preference(reward64, self.preferred_reward, self.preferred_reward_std)
        return reward64

    def epistemic_value(
        self, mean: th.Tensor, logvar: th.Tensor, generator: th.Generator | None = None
    ) -> th.Tensor:
        """Unweighted epistemic value (M,) from every member's (E, M, S) means and log-variances on the same
        input states: :meth:`epistemic_value_from_variance` of ``logvar.exp()``."""
        return self.epistemic_value_from_variance(mean, logvar.exp(), generator)

    def epistemic_value_from_variance(
        self, mean: th.Tensor, var: th.Tensor, generator: th.Generator | None = None
    ) -> th.Tensor:
        """Unweighted epistemic value (M,) from every member's (E, M, S) means and variances on the same
        input states: the information gain (with ``ig_variance_floor`` added to the variances) or, for
        ``"variance"``, the output variance."""
        if self.name == "variance":
            return _summed_variance(var)
        if self.ig_dims is not None:
            mean, var = mean[..., self.ig_dims], var[..., self.ig_dims]
        if self.ig_variance_floor > 0:  # no pass over the probe's variances for the thesis' floor of 0
            var = var + self.ig_variance_floor
        return information_gain_from_variance(mean, var, self.ig_estimator, generator)

    def combine(self, extrinsic: th.Tensor, epistemic: th.Tensor) -> th.Tensor:
        """The score, each weight applied exactly once (the original code squared the exploration weight)."""
        return self.extrinsic_weight * extrinsic + self.info_weight * epistemic
