"""Information-sampling models of thesis ch. 5: a Bayesian ideal learner and observer of a categorisation
task with gaze-contingent reveals, and the three scores that pick the next fixation.

The learner's model (eq. 5.1) is a 24 x 4 table of Dirichlet concentrations lambda, one row per
feature-location pair (6 locations x 4 features) and one column per category; here it is held as a tensor
``(..., L, F, C)`` (location, feature, category). Seeing feature ``f`` at location ``l`` is evidence
through the location's conditional ``p(f | l, c) = lambda[l, f, c] / sum_f' lambda[l, f', c]``: the
observer chose ``l``, so only which feature it shows carries information. By the Dirichlet's aggregation
and neutrality properties these conditionals of distinct locations are independent Dirichlets, so within
a trial (distinct locations) the posterior predictive of a sequence of reveals is the product of their
means, and eq. 5.3 with those means is exact Bayesian inference.

Eq. 5.2 is printed garbled (``lambda^t = lambda^(t-1) + [..] . lambda^t lambda^(t-1)``); we read it as the
conjugate count update of a Dirichlet-categorical model: after the feedback, ``lambda[l, f, c] += 1`` for
every pair (l, f) revealed in the trial and the true category c (the re-scan shows only the revealed,
non-omitted features, §5.2 "Task"). Omitted features (black boxes) are not evidence: their probability is
the same for every category.

Entropies are in bits, as the thesis reports information (§5.3.3).
"""

from __future__ import annotations

import math

import torch as th

#: The scores of §5.2 "Sampling Strategies", by name.
SCORES = ("predictive", "uncertainty", "expected_information")


def learner_prior(
    n_locations: int = 6,
    n_features: int = 4,
    n_categories: int = 4,
    concentration: float = 1.0,
    dtype: th.dtype = th.float64,
) -> th.Tensor:
    """Initial Dirichlet concentrations of the ideal learner (eq. 5.1): uniform, as the participants knew
    nothing of the categories at the start (§5.3.2).

    :param n_locations: fixation locations L (thesis: 6).
    :param n_features: features F per location (thesis: 4).
    :param n_categories: categories C (thesis: 4).
    :param concentration: the prior count of every cell, > 0.
    :param dtype: floating dtype.
    :return: ``(L, F, C)`` concentrations.
    """
    if concentration <= 0:
        raise ValueError(f"concentration must be > 0, got {concentration!r}")
    return th.full((n_locations, n_features, n_categories), float(concentration), dtype=dtype)


def update_learner(
    counts: th.Tensor, category: th.Tensor, locations: th.Tensor, features: th.Tensor
) -> th.Tensor:
    """The ideal learner's update after feedback (eq. 5.2, read as the conjugate count update): one count
    for every revealed feature-location pair in the column of the true category.

    :param counts: ``(..., L, F, C)`` concentrations lambda^(t-1).
    :param category: ``(...)`` true category of the trial (long).
    :param locations: ``(..., R)`` revealed locations (long).
    :param features: ``(..., R)`` the features they showed (long), -1 where omitted (no count).
    :return: lambda^t, a new tensor.
    """
    shown = features >= 0
    one_hot_loc = th.nn.functional.one_hot(locations, counts.shape[-3]).to(counts.dtype)
    one_hot_feat = th.nn.functional.one_hot(features.clamp(min=0), counts.shape[-2]).to(counts.dtype)
    one_hot_cat = th.nn.functional.one_hot(category, counts.shape[-1]).to(counts.dtype)
    pairs = th.einsum("...rl,...rf,...r->...lf", one_hot_loc, one_hot_feat, shown.to(counts.dtype))
    return counts + pairs[..., None] * one_hot_cat[..., None, None, :]


def feature_likelihood(counts: th.Tensor) -> th.Tensor:
    """Posterior-predictive ``p(f | l, c, lambda)``: the mean of each location's conditional Dirichlet.

    :param counts: ``(..., L, F, C)`` concentrations.
    :return: ``(..., L, F, C)`` probabilities summing to 1 over F.
    """
    return counts / counts.sum(-2, keepdim=True)


def observe(
    posterior: th.Tensor, likelihood: th.Tensor, location: th.Tensor, feature: th.Tensor
) -> th.Tensor:
    """The ideal observer's update of ``p(c | D)`` with one reveal (eq. 5.3, applied recursively).

    :param posterior: ``(..., C)`` current ``p(c | D)``.
    :param likelihood: ``(..., L, F, C)`` ``p(f | l, c)``.
    :param location: ``(...)`` fixated location (long).
    :param feature: ``(...)`` revealed feature (long), -1 if omitted: the posterior is then unchanged.
    :return: ``(..., C)`` ``p(c | D, f, l)``.
    """
    batch = posterior.shape[:-1]
    at_location = th.take_along_dim(likelihood, location.reshape(*batch, 1, 1, 1), dim=-3).squeeze(-3)
    row = th.take_along_dim(at_location, feature.clamp(min=0).reshape(*batch, 1, 1), dim=-2).squeeze(-2)
    row = th.where((feature >= 0)[..., None], row, th.ones_like(row))
    joint = posterior * row
    return joint / joint.sum(-1, keepdim=True)


def entropy_bits(p: th.Tensor, dim: int = -1) -> th.Tensor:
    """Shannon entropy in bits along ``dim`` (0 log 0 = 0)."""
    return -th.special.xlogy(p, p).sum(dim) / math.log(2)


def predictive_entropy(posterior: th.Tensor, likelihood: th.Tensor) -> th.Tensor:
    """``H[f | l, D]``: entropy of the feature expected at each location, ``sum_c p(c | D) p(f | l, c)``.

    :param posterior: ``(..., C)``.
    :param likelihood: ``(..., L, F, C)``.
    :return: ``(..., L)`` bits.
    """
    return entropy_bits(th.einsum("...lfc,...c->...lf", likelihood, posterior))


def expected_conditional_entropy(posterior: th.Tensor, likelihood: th.Tensor) -> th.Tensor:
    """``E_{p(c | D)} H[f | l, c, D]``: the posterior-weighted entropy of each category's feature.

    :param posterior: ``(..., C)``.
    :param likelihood: ``(..., L, F, C)``.
    :return: ``(..., L)`` bits.
    """
    return th.einsum("...lc,...c->...l", entropy_bits(likelihood, dim=-2), posterior)


def predictive_score(posterior: th.Tensor, likelihood: th.Tensor) -> th.Tensor:
    """Predictive sampling (eq. 5.4): ``1 - E_{p(c | D)} H[f | l, c, D]``, high where each category's
    feature is certain.

    :param posterior: ``(..., C)``.
    :param likelihood: ``(..., L, F, C)``.
    :return: ``(..., L)`` scores.
    """
    return 1.0 - expected_conditional_entropy(posterior, likelihood)


def uncertainty_score(posterior: th.Tensor, likelihood: th.Tensor) -> th.Tensor:
    """Uncertainty sampling (eq. 5.5): ``H[f | l, D]``, high where the expected feature is uncertain.

    :param posterior: ``(..., C)``.
    :param likelihood: ``(..., L, F, C)``.
    :return: ``(..., L)`` bits.
    """
    return predictive_entropy(posterior, likelihood)


def expected_information(posterior: th.Tensor, likelihood: th.Tensor) -> th.Tensor:
    """Expected information sampling (eq. 5.6): ``H[f | l, D] - E_{p(c | D)} H[f | l, c, D]``, the mutual
    information between the feature at ``l`` and the category, i.e. the expected drop of ``H[c | D]``
    from fixating ``l`` (eq. 5.7 in expectation); >= 0.

    :param posterior: ``(..., C)``.
    :param likelihood: ``(..., L, F, C)``.
    :return: ``(..., L)`` bits.
    """
    return predictive_entropy(posterior, likelihood) - expected_conditional_entropy(posterior, likelihood)


def score(name: str, posterior: th.Tensor, likelihood: th.Tensor) -> th.Tensor:
    """The score ``name`` (one of :data:`SCORES`) of every location.

    :param name: ``"predictive"`` (eq. 5.4), ``"uncertainty"`` (eq. 5.5) or ``"expected_information"``
        (eq. 5.6).
    :param posterior: ``(..., C)``.
    :param likelihood: ``(..., L, F, C)``.
    :return: ``(..., L)`` scores.
    """
    functions = dict(
        predictive=predictive_score, uncertainty=uncertainty_score, expected_information=expected_information
    )
    if name not in functions:
        raise ValueError(f"score must be one of {', '.join(SCORES)}, got {name!r}")
    return functions[name](posterior, likelihood)


def information_gain(before: th.Tensor, after: th.Tensor) -> th.Tensor:
    """Objective information gain of one reveal (eq. 5.7): ``H[c | D] - H[c | f, l, D]`` in bits.

    :param before: ``(..., C)`` posterior before the reveal.
    :param after: ``(..., C)`` posterior after it.
    :return: ``(...)`` bits (negative when a reveal makes the observer less sure).
    """
    return entropy_bits(before) - entropy_bits(after)


def maximisers(values: th.Tensor, allowed: th.Tensor, tol: float = 1e-9) -> th.Tensor:
    """Which entries attain the maximum of ``values`` over the ``allowed`` ones (ties within ``tol``).

    :param values: ``(..., L)`` scores.
    :param allowed: ``(..., L)`` bool, at least one True per row.
    :return: ``(..., L)`` bool.
    """
    masked = values.masked_fill(~allowed, -math.inf)
    return allowed & (masked >= masked.max(-1, keepdim=True).values - tol)


def choose(values: th.Tensor, allowed: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
    """The argmax of ``values`` over the ``allowed`` entries, ties broken uniformly at random.

    :param values: ``(..., L)`` scores (use zeros for a uniformly random choice).
    :param allowed: ``(..., L)`` bool, at least one True per row.
    :param generator: torch generator of the tie-breaking.
    :return: ``(...)`` long indices.
    """
    if not bool(allowed.any(-1).all()):
        raise ValueError("every row of allowed needs at least one True entry")
    best = maximisers(values, allowed).to(th.float64)
    flat = best.reshape(-1, best.shape[-1])
    return th.multinomial(flat, 1, generator=generator).reshape(best.shape[:-1])


def tie_agreement(a: th.Tensor, b: th.Tensor, allowed: th.Tensor) -> th.Tensor:
    """Probability that two scores' argmax choices coincide when each breaks its ties uniformly:
    ``|A & B| / (|A| |B|)`` for the sets A, B of maximisers.

    :param a: ``(..., L)`` first scores.
    :param b: ``(..., L)`` second scores.
    :param allowed: ``(..., L)`` bool, the candidate locations.
    :return: ``(...)`` probabilities.
    """
    best_a, best_b = maximisers(a, allowed), maximisers(b, allowed)
    both = (best_a & best_b).sum(-1).to(th.float64)
    return both / (best_a.sum(-1) * best_b.sum(-1)).to(th.float64)


class SamplingObserver:
    """A simulated participant (§5.3.3): the ideal learner and observer, fixating by one score.

    Each trial: :meth:`begin_trial`, then per reveal :meth:`fixate` (the best unrevealed location by the
    score, ties at random; ``"random"`` picks uniformly) and :meth:`see`, then :meth:`answer` (the most
    probable category) and, with the feedback, :meth:`learn`.

    :param strategy: one of :data:`SCORES` or ``"random"``.
    :param n_locations: locations L.
    :param n_features: features F.
    :param n_categories: categories C.
    :param concentration: the learner's prior count per cell.
    :param generator: torch generator of the tie-breaking (and of the random strategy).
    """

    def __init__(
        self,
        strategy: str,
        n_locations: int = 6,
        n_features: int = 4,
        n_categories: int = 4,
        concentration: float = 1.0,
        generator: th.Generator | None = None,
    ) -> None:
        if strategy not in (*SCORES, "random"):
            raise ValueError(f"strategy must be one of {', '.join(SCORES)} or 'random', got {strategy!r}")
        self.strategy, self.generator = strategy, generator
        self.counts = learner_prior(n_locations, n_features, n_categories, concentration)
        self.begin_trial()

    def begin_trial(self) -> None:
        """Uniform ``p(c)`` (eq. 5.1) and no reveals."""
        n_categories = self.counts.shape[-1]
        self.posterior = th.full((n_categories,), 1.0 / n_categories, dtype=self.counts.dtype)
        self.locations: list[int] = []
        self.features: list[int] = []

    def unrevealed(self) -> th.Tensor:
        """``(L,)`` bool: the locations not yet fixated this trial."""
        allowed = th.ones(self.counts.shape[-3], dtype=th.bool)
        allowed[self.locations] = False
        return allowed

    def scores(self, name: str | None = None) -> th.Tensor:
        """``(L,)`` scores of every location under the current beliefs.

        :param name: score name (default: the observer's strategy; zeros for ``"random"``).
        """
        name = name or self.strategy
        if name == "random":
            return th.zeros(self.counts.shape[-3], dtype=self.counts.dtype)
        return score(name, self.posterior, feature_likelihood(self.counts))

    def fixate(self) -> int:
        """The next location: the strategy's best unrevealed one, ties broken at random."""
        return int(choose(self.scores(), self.unrevealed(), self.generator))

    def see(self, location: int, feature: int) -> float:
        """Update ``p(c | D)`` with a reveal (eq. 5.3).

        :param location: the fixated location.
        :param feature: the feature it showed, -1 if omitted.
        :return: the reveal's information gain in bits (eq. 5.7).
        """
        before = self.posterior
        self.posterior = observe(
            before, feature_likelihood(self.counts), th.tensor(location), th.tensor(feature)
        )
        self.locations.append(location)
        self.features.append(feature)
        return float(information_gain(before, self.posterior))

    def answer(self) -> int:
        """The most probable category, ties broken at random."""
        return int(choose(self.posterior, th.ones_like(self.posterior, dtype=th.bool), self.generator))

    def learn(self, category: int) -> None:
        """The learner's update with the trial's reveals and the true ``category`` (eq. 5.2)."""
        if self.locations:
            self.counts = update_learner(
                self.counts, th.tensor(category), th.tensor(self.locations), th.tensor(self.features)
            )
