"""Objective terms against independent computations: Monte Carlo, torch.distributions, limits."""

import math

import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.distributions import Normal, kl_divergence

from aif_core import (
    Objective,
    efe_log_preference,
    ensemble_variance,
    feef_extrinsic_kl,
    information_gain,
    information_gain_from_variance,
)
from aif_core.objectives import knn_information_gain, pairwise_bhattacharyya, pairwise_kl


def monte_carlo_mutual_information(mean: th.Tensor, logvar: th.Tensor, n_samples: int = 200_000) -> th.Tensor:
    """I(s; theta) = H[mixture] - mean_i H[p_i] with the mixture entropy by Monte Carlo, (E, M, S) -> (M,)."""
    gen = th.Generator().manual_seed(1)
    n_members, n_points, dim = mean.shape
    std = (0.5 * logvar).exp()
    member = th.randint(n_members, (n_samples, n_points), generator=gen)
    idx = th.arange(n_points)
    x = mean[member, idx] + std[member, idx] * th.randn(n_samples, n_points, dim, generator=gen)
    log_p = Normal(mean[:, None], std[:, None]).log_prob(x[None]).sum(-1)  # (E, n_samples, M)
    log_mix = th.logsumexp(log_p, 0) - math.log(n_members)
    mixture_entropy = -log_mix.mean(0)
    member_entropy = Normal(mean, std).entropy().sum(-1).mean(0)
    return mixture_entropy - member_entropy


def random_members(n_members: int, n_points: int, dim: int, spread: float, seed: int = 0):
    gen = th.Generator().manual_seed(seed)
    mean = spread * th.randn(n_members, n_points, dim, generator=gen)
    logvar = 0.5 * th.randn(n_members, n_points, dim, generator=gen)
    return mean, logvar


def test_pairwise_kl_matches_torch_distributions():
    mean, logvar = random_members(4, 3, 2, spread=1.0)
    std = (0.5 * logvar).exp()
    expected = th.empty(4, 4, 3)
    for i in range(4):
        for j in range(4):
            expected[i, j] = kl_divergence(Normal(mean[i], std[i]), Normal(mean[j], std[j])).sum(-1)
    th.testing.assert_close(pairwise_kl(mean, logvar.exp()), expected, rtol=1e-5, atol=1e-5)


def test_pairwise_bhattacharyya_by_quadrature():
    mean, logvar = random_members(3, 2, 1, spread=1.0)
    std = (0.5 * logvar).exp()
    grid = th.linspace(-15, 15, 60001, dtype=th.float64)
    for i in range(3):
        for j in range(3):
            for m in range(2):
                p = Normal(mean[i, m, 0].double(), std[i, m, 0].double()).log_prob(grid).exp()
                q = Normal(mean[j, m, 0].double(), std[j, m, 0].double()).log_prob(grid).exp()
                coefficient = th.trapezoid((p * q).sqrt(), grid)
                assert pairwise_bhattacharyya(mean, logvar.exp())[i, j, m].item() == pytest.approx(
                    -coefficient.log().item(), abs=1e-4
                )


@pytest.mark.parametrize("spread", [0.05, 0.5, 2.0])
def test_pairwise_estimators_bound_the_monte_carlo_mutual_information(spread):
    mean, logvar = random_members(5, 4, 2, spread=spread)
    mc = monte_carlo_mutual_information(mean, logvar)
    upper = information_gain(mean, logvar, "kl")
    lower = information_gain(mean, logvar, "bhattacharyya")
    tol = 0.01  # Monte Carlo error of the mixture entropy with 2e5 samples
    assert (lower <= mc + tol).all(), (lower, mc)
    assert (mc <= upper + tol).all(), (mc, upper)


def test_estimators_for_small_disagreements():
    # Two unit-variance members at distance d: I = d^2/8 to second order (Monte Carlo confirms);
    # the KL bound gives d^2/4, the Bhattacharyya bound d^2/16, Jensen-Renyi d^2/8.
    d = 0.2
    mean = th.tensor([[[0.0]], [[d]]])
    logvar = th.zeros(2, 1, 1)
    mc = monte_carlo_mutual_information(mean, logvar, n_samples=2_000_000)
    assert mc.item() == pytest.approx(d**2 / 8, abs=0.002)
    assert information_gain(mean, logvar, "kl").item() == pytest.approx(d**2 / 4, rel=0.02)
    assert information_gain(mean, logvar, "bhattacharyya").item() == pytest.approx(d**2 / 16, rel=0.02)
    assert information_gain(mean, logvar, "renyi").item() == pytest.approx(d**2 / 8, rel=0.02)


def test_jensen_renyi_by_quadrature():
    mean, logvar = random_members(3, 2, 1, spread=1.0)
    std = (0.5 * logvar).exp()
    grid = th.linspace(-20, 20, 80001, dtype=th.float64)
    for m in range(2):
        dens = th.stack(
            [Normal(mean[i, m, 0].double(), std[i, m, 0].double()).log_prob(grid).exp() for i in range(3)]
        )
        renyi2 = [-th.trapezoid(p.square(), grid).log() for p in (dens.mean(0), *dens)]
        expected = renyi2[0] - th.stack(renyi2[1:]).mean()
        assert information_gain(mean, logvar, "renyi")[m].item() == pytest.approx(expected.item(), abs=1e-4)


@pytest.mark.parametrize("estimator", ["kl", "bhattacharyya", "renyi"])
def test_information_gain_is_zero_when_members_agree(estimator):
    mean = th.randn(1, 6, 3).expand(5, 6, 3)
    logvar = th.randn(1, 6, 3).expand(5, 6, 3)
    th.testing.assert_close(information_gain(mean, logvar, estimator), th.zeros(6), atol=1e-5, rtol=0)


@pytest.mark.parametrize("estimator", ["kl", "bhattacharyya", "renyi"])
@pytest.mark.parametrize("n_members", [2, 5, 10])
def test_information_gain_tends_to_log_e_as_members_separate(estimator, n_members):
    values = []
    for separation in (0.1, 1.0, 10.0, 1000.0):
        mean = separation * th.arange(n_members, dtype=th.float32).view(n_members, 1, 1)
        values.append(information_gain(mean, th.zeros(n_members, 1, 1), estimator).item())
    assert values == sorted(values)
    assert values[-1] == pytest.approx(math.log(n_members), abs=1e-5)


def test_knn_estimator_tracks_the_mutual_information_on_average():
    # One sample per member as in the original code: unbiased-ish on average, noisy per call.
    mean = th.linspace(-3, 3, 32).view(32, 1, 1).expand(32, 4000, 1).contiguous()
    logvar = th.zeros_like(mean)
    knn = knn_information_gain(mean, logvar, k=1, generator=th.Generator().manual_seed(0))
    mc = monte_carlo_mutual_information(mean[:, :1], logvar[:, :1])
    assert knn.mean().item() == pytest.approx(mc.item(), abs=0.2)
    assert knn.std().item() > 0.1  # and noisy, which is why it is not the default


def test_knn_needs_more_members_than_k():
    with pytest.raises(ValueError, match="more members"):
        knn_information_gain(th.zeros(1, 3, 2), th.zeros(1, 3, 2))


def test_unknown_estimator_raises():
    with pytest.raises(ValueError, match="estimator"):
        information_gain(th.zeros(2, 1, 1), th.zeros(2, 1, 1), "entropy")


@pytest.mark.parametrize("estimator", ["kl", "bhattacharyya", "renyi"])
def test_information_gain_from_variances_equals_the_log_variance_form(estimator):
    mean, logvar = random_members(5, 7, 3, spread=0.7, seed=3)
    th.testing.assert_close(
        information_gain_from_variance(mean, logvar.exp(), estimator),
        information_gain(mean, logvar, estimator),
    )


@pytest.mark.parametrize("name", ["info", "variance"])
def test_epistemic_value_from_variances_adds_the_floor_to_the_variances(name):
    # The floor in log space, independently: ln(var + f) = logaddexp(logvar, ln f).
    mean, logvar = random_members(4, 6, 2, spread=0.5, seed=4)
    objective = Objective(name, ig_variance_floor=0.3)
    expected = (
        ensemble_variance(logvar)
        if name == "variance"
        else information_gain(mean, th.logaddexp(logvar, th.tensor(0.3).log()))
    )
    th.testing.assert_close(objective.epistemic_value_from_variance(mean, logvar.exp()), expected)
    th.testing.assert_close(objective.epistemic_value(mean, logvar), expected)


def test_feef_kl_matches_torch_distributions():
    reward = th.linspace(-3, 3, 7)
    expected = kl_divergence(Normal(reward, 1.0), Normal(th.tensor(1.0), th.tensor(0.5)))
    th.testing.assert_close(feef_extrinsic_kl(reward, 1.0, 0.5), expected)


def test_efe_log_preference_is_expected_log_density():
    # E_q[ln p] = -H[q] - KL(q || p), an identity independent of the closed form used.
    reward = th.linspace(-3, 3, 7)
    q, p = Normal(reward, 1.0), Normal(th.tensor(2.0), th.tensor(1.5))
    th.testing.assert_close(efe_log_preference(reward, 2.0, 1.5), -q.entropy() - kl_divergence(q, p))


def test_ensemble_variance_by_hand():
    logvar = th.log(th.tensor([[[1.0, 2.0]], [[3.0, 4.0]]]))  # (E=2, M=1, S=2)
    assert ensemble_variance(logvar).item() == pytest.approx((3.0 + 7.0) / 2)


def test_objective_terms_and_weights_applied_once():
    reward = th.tensor([0.0, 1.0])
    reward64 = reward.double()  # extrinsic values are float64, so that extreme rewards stay finite
    mean, logvar = random_members(3, 2, 2, spread=1.0)
    ig = information_gain(mean, logvar)
    feef = Objective("feef", info_weight=0.3, extrinsic_weight=2.0, preferred_reward=1.0)
    ext, epi = feef.step_values(reward, mean, logvar)
    th.testing.assert_close(ext, -feef_extrinsic_kl(reward64, 1.0))
    th.testing.assert_close(epi, ig)
    th.testing.assert_close(feef.combine(ext, epi), 2.0 * ext + 0.3 * ig)
    ext, epi = Objective("feef").step_values(reward, mean, logvar)  # no preference: expected reward
    th.testing.assert_close(ext, reward64)
    ext, epi = Objective("reward").step_values(reward, mean, logvar)
    assert th.equal(epi, th.zeros(2)) and th.equal(ext, reward64)
    ext, epi = Objective("info").step_values(reward, mean, logvar)
    assert th.equal(ext, th.zeros(2, dtype=th.float64))
    th.testing.assert_close(epi, ig)
    ext, epi = Objective("variance").step_values(reward, mean, logvar)
    th.testing.assert_close(epi, ensemble_variance(logvar))
    ext, epi = Objective("efe", preferred_reward=1.0).step_values(reward, mean, logvar)
    th.testing.assert_close(ext, efe_log_preference(reward64, 1.0))
    assert not Objective("random").plans


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(name="surprise"),
        dict(ig_estimator="entropy"),
        dict(preferred_reward_std=0.0),
        dict(info_weight=math.nan),
    ],
)
def test_objective_rejects_bad_configuration(kwargs):
    with pytest.raises(ValueError):
        Objective(**kwargs)


@settings(max_examples=60, deadline=None)
@given(
    scale=st.floats(1e-3, 1e6),
    log_sigma=st.floats(-20.0, 20.0),
    n_members=st.integers(2, 8),
    estimator=st.sampled_from(["kl", "bhattacharyya", "renyi"]),
)
def test_information_gain_stays_finite_and_bounded_for_extreme_inputs(scale, log_sigma, n_members, estimator):
    gen = th.Generator().manual_seed(0)
    mean = scale * th.randn(n_members, 4, 3, generator=gen)
    logvar = log_sigma + th.randn(n_members, 4, 3, generator=gen)
    ig = information_gain(mean, logvar, estimator)
    assert th.isfinite(ig).all()
    assert (ig >= 0).all() and (ig <= math.log(n_members) + 1e-4).all()


@settings(max_examples=40, deadline=None)
@given(reward=st.floats(-1e15, 1e15), preferred=st.floats(-1e3, 1e3), std=st.floats(1e-2, 1e2))
def test_extrinsic_terms_finite_for_extreme_rewards(reward, preferred, std):
    r = th.tensor([reward])
    assert th.isfinite(feef_extrinsic_kl(r, preferred, std)).all()
    assert th.isfinite(efe_log_preference(r, preferred, std)).all()


def test_information_gain_of_a_subset_of_dimensions_by_hand():
    # Two unit-variance members that disagree by d in dimension 0 and by 5 in dimension 2. The pairwise-KL
    # estimator of two members is ln 2 - ln(1 + exp(-KL)), KL = d^2 / 2 summed over the measured dimensions.
    d = 0.8
    mean = th.zeros(2, 1, 3)
    mean[1, 0, 0], mean[1, 0, 2] = d, 5.0
    logvar = th.zeros(2, 1, 3)

    def by_hand(kl: float) -> float:
        return math.log(2) - math.log(1 + math.exp(-kl))

    only_0 = Objective("feef", ig_dims=(0,)).epistemic_value(mean, logvar)
    assert only_0.item() == pytest.approx(by_hand(d**2 / 2), rel=1e-5)
    assert Objective("feef", ig_dims=[1]).epistemic_value(mean, logvar).item() == pytest.approx(0.0, abs=1e-6)
    both = Objective("feef", ig_dims=(2, 0)).epistemic_value(mean, logvar)
    assert both.item() == pytest.approx(by_hand(d**2 / 2 + 12.5), rel=1e-5)
    assert both.item() == pytest.approx(Objective("feef").epistemic_value(mean, logvar).item())
    # The "variance" baseline keeps every dimension.
    assert Objective("variance", ig_dims=(0,)).epistemic_value(mean, logvar).item() == pytest.approx(3.0)


@pytest.mark.parametrize("dims", [(), (0, 0), (-1,), (1.5,)])
def test_bad_ig_dims_raise(dims):
    with pytest.raises(ValueError, match="ig_dims"):
        Objective("feef", ig_dims=dims)
