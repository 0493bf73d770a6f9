"""Ch. 5's ideal learner, ideal observer and sampling scores against hand-worked cases, brute-force Bayes
and Monte Carlo."""

from __future__ import annotations

import math

import pytest
import torch as th

from aif_core.information_sampling import (
    SamplingObserver,
    choose,
    entropy_bits,
    expected_information,
    feature_likelihood,
    information_gain,
    learner_prior,
    observe,
    predictive_score,
    score,
    tie_agreement,
    uncertainty_score,
    update_learner,
)

th.set_num_threads(1)


def moth_or_butterfly() -> th.Tensor:
    """§5.1's example as ``(L, F, C)``: locations tail, head, wings; features 0 (present) and 1 (absent);
    categories moth, butterfly. Both have tails, only butterflies antennae, and the wings are unknown."""
    tail = [[1.0, 1.0], [0.0, 0.0]]
    head = [[0.0, 1.0], [1.0, 0.0]]
    wings = [[0.5, 0.5], [0.5, 0.5]]
    return th.tensor([tail, head, wings], dtype=th.float64)


def test_scores_of_the_moth_and_butterfly_example():
    # §5.1: predictive favours tail and head, uncertainty head and wings, expected information the head.
    likelihood, posterior = moth_or_butterfly(), th.tensor([0.5, 0.5], dtype=th.float64)
    assert predictive_score(posterior, likelihood).tolist() == pytest.approx([1.0, 1.0, 0.0])
    assert uncertainty_score(posterior, likelihood).tolist() == pytest.approx([0.0, 1.0, 1.0])
    assert expected_information(posterior, likelihood).tolist() == pytest.approx([0.0, 1.0, 0.0])


def test_scores_hand_worked_with_an_unequal_posterior():
    # One location: category 0 always shows feature 0, category 1 either feature; p(c) = (3/4, 1/4).
    likelihood = th.tensor([[[1.0, 0.5], [0.0, 0.5]]], dtype=th.float64)
    posterior = th.tensor([0.75, 0.25], dtype=th.float64)
    mixture = (0.75 + 0.125, 0.125)
    h_mix = -sum(p * math.log2(p) for p in mixture)
    h_cond = 0.75 * 0.0 + 0.25 * 1.0
    assert float(uncertainty_score(posterior, likelihood)[0]) == pytest.approx(h_mix)
    assert float(predictive_score(posterior, likelihood)[0]) == pytest.approx(1 - h_cond)
    assert float(expected_information(posterior, likelihood)[0]) == pytest.approx(h_mix - h_cond)
    assert float(score("expected_information", posterior, likelihood)[0]) == pytest.approx(0.29356, abs=1e-5)


def test_score_rejects_unknown_names():
    with pytest.raises(ValueError, match="score must be one of"):
        score("salience", th.ones(2) / 2, moth_or_butterfly())


def random_beliefs(gen: th.Generator, batch: int = 64, n_loc: int = 6, n_feat: int = 4, n_cat: int = 4):
    counts = th.rand(batch, n_loc, n_feat, n_cat, generator=gen, dtype=th.float64) * 3 + 0.05
    posterior = th.distributions.Dirichlet(th.ones(n_cat, dtype=th.float64)).sample((batch,))
    return posterior, feature_likelihood(counts)


def test_expected_information_is_the_expected_drop_in_category_entropy():
    # Exact enumeration over the feature at each location of H[c | D] - H[c | f, l, D] (eq. 5.7).
    th.manual_seed(0)
    posterior, likelihood = random_beliefs(th.Generator().manual_seed(1))
    eig = expected_information(posterior, likelihood)
    assert (eig >= -1e-12).all()
    batch, n_loc, n_feat, _ = likelihood.shape
    for loc in range(n_loc):
        expected = th.zeros(batch, dtype=th.float64)
        for f in range(n_feat):
            p_f = (likelihood[:, loc, f] * posterior).sum(-1)
            after = observe(posterior, likelihood, th.full((batch,), loc), th.full((batch,), f))
            expected += p_f * information_gain(posterior, after)
        assert th.allclose(eig[:, loc], expected, atol=1e-12)


def test_expected_information_matches_monte_carlo():
    gen = th.Generator().manual_seed(2)
    posterior, likelihood = random_beliefs(gen, batch=1)
    n = 200_000
    cat = th.multinomial(posterior[0], n, replacement=True, generator=gen)
    for loc in (0, 3):
        feat = th.multinomial(likelihood[0, loc].T[cat], 1, generator=gen).squeeze(-1)
        after = observe(posterior.expand(n, -1), likelihood.expand(n, -1, -1, -1), th.full((n,), loc), feat)
        gains = information_gain(posterior.expand(n, -1), after)
        exact = float(expected_information(posterior, likelihood)[0, loc])
        assert float(gains.mean()) == pytest.approx(exact, abs=4 * float(gains.std()) / math.sqrt(n))


def test_expected_information_is_zero_where_categories_agree():
    posterior = th.tensor([0.1, 0.2, 0.7], dtype=th.float64)
    same = th.tensor([0.2, 0.3, 0.5], dtype=th.float64)
    likelihood = same[None, :, None].expand(1, 3, 3)
    assert float(expected_information(posterior, likelihood)[0]) == pytest.approx(0.0, abs=1e-12)


def test_an_unlearned_location_scores_no_information_and_the_least_predictiveness():
    # Every category's conditional is uniform at a location never seen: eq. 5.6 gives exactly 0 and
    # eq. 5.4 its minimum 1 - log2(F), whatever the posterior, so neither score ever explores it.
    counts = learner_prior()
    counts = update_learner(counts, th.tensor(2), th.tensor([0, 3]), th.tensor([1, 2]))
    posterior = th.tensor([0.1, 0.2, 0.6, 0.1], dtype=th.float64)
    likelihood = feature_likelihood(counts)
    eig, pred = expected_information(posterior, likelihood), predictive_score(posterior, likelihood)
    assert eig[[1, 2, 4, 5]].abs().max() < 1e-12 and (eig[[0, 3]] > 0).all()
    assert pred[[1, 2, 4, 5]].tolist() == pytest.approx([1 - 2.0] * 4)
    assert (pred[[0, 3]] > -1.0).all()


def test_learner_update_hand_worked():
    counts = learner_prior(n_locations=2, n_features=2, n_categories=2)
    # Trial of category 1: feature 1 at location 0, an omission at location 1.
    after = update_learner(counts, th.tensor(1), th.tensor([0, 1]), th.tensor([1, -1]))
    expected = th.ones(2, 2, 2, dtype=th.float64)
    expected[0, 1, 1] = 2.0
    assert th.equal(after, expected)
    assert feature_likelihood(after)[0, :, 1].tolist() == pytest.approx([1 / 3, 2 / 3])
    assert feature_likelihood(after)[0, :, 0].tolist() == pytest.approx([0.5, 0.5])


def test_learner_prior_rejects_non_positive_concentration():
    with pytest.raises(ValueError, match="concentration"):
        learner_prior(concentration=0.0)


def test_observer_update_hand_worked_and_omission():
    likelihood = th.tensor([[[1.0, 0.5], [0.0, 0.5]]], dtype=th.float64)
    uniform = th.tensor([0.5, 0.5], dtype=th.float64)
    assert observe(uniform, likelihood, th.tensor(0), th.tensor(0)).tolist() == pytest.approx([2 / 3, 1 / 3])
    assert observe(uniform, likelihood, th.tensor(0), th.tensor(1)).tolist() == pytest.approx([0.0, 1.0])
    assert observe(uniform, likelihood, th.tensor(0), th.tensor(-1)).tolist() == pytest.approx([0.5, 0.5])


def test_observer_sequence_equals_brute_force_bayes():
    # Recursive eq. 5.3 over three reveals equals prior x product of likelihoods, normalised.
    _, likelihood = random_beliefs(th.Generator().manual_seed(3), batch=1)
    likelihood = likelihood[0]
    prior = th.tensor([0.1, 0.2, 0.3, 0.4], dtype=th.float64)
    reveals = [(4, 2), (0, 1), (2, 3)]
    posterior, joint = prior, prior.clone()
    for loc, f in reveals:
        posterior = observe(posterior, likelihood, th.tensor(loc), th.tensor(f))
        joint = joint * likelihood[loc, f]
    assert th.allclose(posterior, joint / joint.sum(), atol=1e-14)


def test_location_conditionals_of_the_dirichlet_are_independent_with_the_count_means():
    # Why eq. 5.3 with the means is exact: under theta ~ Dir(lambda) over the 24 pairs of one category,
    # E[theta_{f|l} theta_{f'|l'}] (l != l') = product of lambda[l, f] / sum_f lambda[l, :] and likewise.
    gen = th.Generator().manual_seed(4)
    counts = th.rand(6, 4, generator=gen, dtype=th.float64) * 4 + 0.5
    th.manual_seed(5)
    theta = th.distributions.Dirichlet(counts.reshape(-1)).sample((200_000,)).reshape(-1, 6, 4)
    conditional = theta / theta.sum(-1, keepdim=True)
    product = (conditional[:, 1, 2] * conditional[:, 4, 0]).mean()
    means = feature_likelihood(counts[..., None])[..., 0]
    assert float(product) == pytest.approx(float(means[1, 2] * means[4, 0]), rel=0.01)
    assert th.allclose(conditional.mean(0), means, atol=0.003)


def test_information_gain_and_entropy():
    assert float(entropy_bits(th.tensor([0.25] * 4))) == pytest.approx(2.0)
    assert float(information_gain(th.tensor([0.5, 0.5]), th.tensor([1.0, 0.0]))) == pytest.approx(1.0)


def test_choose_breaks_ties_uniformly_and_respects_the_mask():
    gen = th.Generator().manual_seed(6)
    values = th.tensor([1.0, 3.0, 3.0, 3.0]).expand(30_000, -1)
    allowed = th.tensor([True, True, False, True]).expand(30_000, -1)
    counts = th.bincount(choose(values, allowed, gen), minlength=4)
    assert counts[0] == 0 and counts[2] == 0
    assert abs(int(counts[1]) - int(counts[3])) < 600
    with pytest.raises(ValueError, match="at least one"):
        choose(values[:1], th.zeros(1, 4, dtype=th.bool))


def test_tie_agreement():
    allowed = th.ones(6, dtype=th.bool)
    a = th.tensor([0.0, 1, 0, 0, 0, 0])
    assert float(tie_agreement(a, a, allowed)) == 1.0
    assert float(tie_agreement(a, a.roll(1), allowed)) == 0.0
    assert float(tie_agreement(th.zeros(6), th.zeros(6), allowed)) == pytest.approx(1 / 6)
    b = th.tensor([0.0, 1, 1, 0, 0, 0])
    assert float(tie_agreement(a, b, allowed)) == pytest.approx(0.5)


def test_sampling_observer_identifies_a_known_category():
    # With the moth/butterfly model learned, expected information fixates the head first and is sure.
    obs = SamplingObserver("expected_information", n_locations=3, n_features=2, n_categories=2,
                           generator=th.Generator().manual_seed(7))  # fmt: skip
    obs.counts = moth_or_butterfly() * 100 + 1e-3
    assert obs.fixate() == 1
    gain = obs.see(1, 0)  # antenna: a butterfly
    assert gain == pytest.approx(1.0, abs=1e-3)
    assert obs.answer() == 1
    assert obs.unrevealed().tolist() == [True, False, True]
    obs.learn(1)
    assert float(obs.counts[1, 0, 1]) == pytest.approx(101 + 1e-3)
    with pytest.raises(ValueError, match="strategy"):
        SamplingObserver("greedy")
