"""CEM and mirror-descent planners on problems with known solutions."""

import math

import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.distributions import Normal, kl_divergence

from aif_core import SequencePlanner, gaussian_kl, shift_plan


def quadratic(target: th.Tensor):
    """score(a) = -||a - target||^2 summed over the sequence; the optimum is ``target`` clipped to bounds."""

    def score(actions: th.Tensor) -> th.Tensor:
        return -(actions - target[:, None]).square().sum((-2, -1))

    return score


@pytest.mark.parametrize(("update", "n_iterations", "atol"), [("cem", 10, 0.05), ("mirror", 20, 0.1)])
def test_planner_finds_the_optimum_of_a_quadratic(update, n_iterations, atol):
    th.manual_seed(0)
    target = th.rand(3, 5, 2) * 1.6 - 0.8  # one target per start state: batched plans are independent
    planner = SequencePlanner(2, 5, 400, n_iterations, update=update, top_k=40, beta=0.3)
    mean, _ = planner.initial(3)
    result = planner.plan(quadratic(target), mean)
    th.testing.assert_close(result.mean, target, atol=atol, rtol=0)
    assert result.n_iterations == n_iterations


def test_planner_keeps_actions_in_bounds():
    th.manual_seed(0)
    target = th.full((2, 4, 1), 3.0)
    target[1] = -3.0
    planner = SequencePlanner(1, horizon=4, n_candidates=200, n_iterations=6, top_k=20)
    seen = []

    def score(actions):
        seen.append(actions)
        return quadratic(target)(actions)

    result = planner.plan(score, th.full((2, 4, 1), 5.0))  # the initial mean is out of bounds too
    assert all(a.abs().max() <= 1.0 for a in seen)
    th.testing.assert_close(result.mean[0], th.ones(4, 1), atol=0.02, rtol=0)
    th.testing.assert_close(result.mean[1], -th.ones(4, 1), atol=0.02, rtol=0)


def test_mirror_descent_weights_stay_finite_for_huge_returns():
    th.manual_seed(0)
    planner = SequencePlanner(
        2, horizon=3, n_candidates=64, n_iterations=3, update="mirror", kappa=0.5, beta=1e-3
    )

    def score(actions):
        return 1e30 * actions.sum((-2, -1))

    result = planner.plan(score, th.zeros(2, 3, 2))
    assert th.isfinite(result.mean).all() and th.isfinite(result.std).all()
    # beta -> 0 puts all weight on the best candidate: a feasible sequence with a positive return.
    assert (result.mean.sum((-2, -1)) > 0).all() and result.mean.abs().max() <= 1.0


def test_mirror_descent_ignores_non_finite_scores():
    th.manual_seed(0)
    planner = SequencePlanner(1, horizon=2, n_candidates=32, n_iterations=2, update="mirror")

    def score(actions):
        s = -actions.square().sum((-2, -1))
        s[:, ::2] = math.nan
        return s

    assert th.isfinite(planner.plan(score, th.zeros(1, 2, 1)).mean).all()


def test_low_temperature_mirror_descent_selects_the_best_candidate():
    th.manual_seed(0)
    candidates = []

    def score(actions):
        candidates.append(actions)
        return -(actions - 0.3).square().sum((-2, -1))

    planner = SequencePlanner(1, horizon=2, n_candidates=50, n_iterations=1, update="mirror", beta=1e-9)
    result = planner.plan(score, th.zeros(1, 2, 1))
    scores = score(candidates[0])
    th.testing.assert_close(result.mean[0], candidates[0][0, scores[0].argmax()])


def test_kappa_widens_the_refit():
    # The entropy bonus q(a)^-kappa flattens the weights, so the refitted spread is wider (eq. 6.22).
    def spread(kappa):
        th.manual_seed(0)
        planner = SequencePlanner(1, 4, 500, 1, update="mirror", kappa=kappa, beta=0.5)
        return planner.plan(quadratic(th.zeros(1, 4, 1)), th.zeros(1, 4, 1)).std.mean().item()

    assert spread(1.0) > spread(0.0)


def test_early_stopping_and_kl_diagnostic():
    th.manual_seed(0)
    common = dict(horizon=4, n_candidates=100, n_iterations=8, top_k=10)
    full = SequencePlanner(1, **common).plan(quadratic(th.zeros(1, 4, 1)), th.zeros(1, 4, 1))
    early = SequencePlanner(1, kl_tol=1e9, **common).plan(quadratic(th.zeros(1, 4, 1)), th.zeros(1, 4, 1))
    assert full.n_iterations == 8 and early.n_iterations == 1
    th.testing.assert_close(
        full.kl_init_final, gaussian_kl(th.zeros(1, 4, 1), th.ones(1, 4, 1), full.mean, full.std)
    )


def test_gaussian_kl_matches_torch_distributions():
    gen = th.Generator().manual_seed(0)
    mq, mp = th.randn(3, 4, 2, generator=gen), th.randn(3, 4, 2, generator=gen)
    sq, sp = th.rand(3, 4, 2, generator=gen) + 0.1, th.rand(3, 4, 2, generator=gen) + 0.1
    expected = kl_divergence(Normal(mq, sq), Normal(mp, sp)).sum((-2, -1))
    th.testing.assert_close(gaussian_kl(mq, sq, mp, sp), expected)


def test_shift_plan_drops_the_executed_step():
    mean = th.arange(6.0).view(1, 3, 2)
    th.testing.assert_close(shift_plan(mean), th.tensor([[[2.0, 3.0], [4.0, 5.0], [0.0, 0.0]]]))


def test_momentum_keeps_part_of_the_previous_mean():
    th.manual_seed(0)
    planner = SequencePlanner(1, 1, 100, 1, top_k=10, momentum=0.9)
    result = planner.plan(quadratic(th.ones(1, 1, 1)), th.zeros(1, 1, 1))
    assert 0.0 < result.mean.item() < 0.2  # 0.1 of a refit that lands near 1


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(update="adam"),
        dict(top_k=0),
        dict(top_k=1000),
        dict(beta=0.0),
        dict(momentum=1.0),
        dict(horizon=0),
    ],
)
def test_planner_rejects_bad_configuration(kwargs):
    with pytest.raises(ValueError):
        SequencePlanner(1, **{**dict(n_candidates=10, top_k=2), **kwargs})


@settings(max_examples=30, deadline=None)
@given(scale=st.floats(1e-30, 1e30), beta=st.floats(1e-6, 1e6), kappa=st.floats(0.0, 10.0))
def test_mirror_weights_finite_property(scale, beta, kappa):
    planner = SequencePlanner(1, 2, 16, 1, update="mirror", beta=beta, kappa=kappa)
    result = planner.plan(
        lambda a: scale * a.sum((-2, -1)), th.zeros(2, 2, 1), generator=th.Generator().manual_seed(0)
    )
    assert th.isfinite(result.mean).all() and th.isfinite(result.std).all()


def _weights_ess(planner: SequencePlanner, scores: th.Tensor) -> float:
    noise = th.zeros(1, scores.shape[1], 1, 1)
    w = planner._weights(noise, th.ones(1, 1, 1), scores)
    return (1.0 / w.square().sum()).item()


def test_relative_temperature_is_scale_free_and_keeps_the_sample_alive():
    scores = th.randn(1, 200, generator=th.Generator().manual_seed(0)) * 14.0
    plain = SequencePlanner(1, 2, 200, 1, update="mirror", beta=1.0)
    relative = SequencePlanner(1, 2, 200, 1, update="mirror", beta=1.0, relative_beta=1.0)
    # Returns spread by 14 on a temperature of 1: the plain weights pick a handful of candidates.
    assert _weights_ess(plain, scores) < 5
    # exp(z) on standardised scores: the same effective sample size whatever the scale, a sizeable share
    # of N (N / e in the limit of many normal scores; about N / 4 for this sample of 200).
    ess = [_weights_ess(relative, scale * scores) for scale in (1.0, 1e3, 1e6)]
    assert ess == pytest.approx([ess[0]] * 3, rel=1e-4)
    assert 200 / 6 < ess[0] < 200 / 2
    planner = SequencePlanner(1, 3, 64, 3, update="mirror", beta=1e-9, relative_beta=1.0)
    plans = [
        planner.plan(
            lambda a, s=scale: s * quadratic(th.full((1, 3, 1), 0.4))(a),
            th.zeros(1, 3, 1),
            generator=th.Generator().manual_seed(1),
        ).mean
        for scale in (1.0, 1e4)
    ]
    th.testing.assert_close(plans[0], plans[1], rtol=1e-5, atol=1e-6)


def test_beta_floors_the_relative_temperature():
    # Scores that differ far less than beta: the weights stay uniform, as with the plain beta.
    scores = 1e-3 * th.randn(1, 100, generator=th.Generator().manual_seed(0))
    planner = SequencePlanner(1, 2, 100, 1, update="mirror", beta=1.0, relative_beta=1.0)
    assert _weights_ess(planner, scores) == pytest.approx(100, rel=1e-3)
    with pytest.raises(ValueError, match="relative_beta"):
        SequencePlanner(1, 2, 100, 1, update="mirror", relative_beta=-1.0)


@pytest.mark.parametrize("update", ["cem", "mirror"])
def test_kept_elites_are_scored_again_so_the_best_score_never_drops(update):
    # A deterministic score: with the previous best among the candidates, the best cannot get worse.
    th.manual_seed(0)
    seen = []

    def score(actions):
        values = quadratic(th.full((2, 4, 1), 0.7))(actions)
        seen.append(values.max(1).values)
        return values

    planner = SequencePlanner(1, 4, 50, 6, update=update, top_k=10, beta=0.1, keep_elites=0.1)
    planner.plan(score, th.zeros(2, 4, 1))
    best = th.stack(seen)
    assert (best[1:] >= best[:-1] - 1e-6).all()
    with pytest.raises(ValueError, match="keep_elites"):
        SequencePlanner(1, 4, 50, 6, top_k=10, keep_elites=1.0)


@pytest.mark.parametrize("update", ["mirror", "cem"])
def test_a_second_proposal_rescues_a_confident_wrong_one(update):
    # The optimum is a* everywhere; the initial q sits confidently at -a*. Alone it cannot leave; with half
    # of the first draws from a broad N(0, 1) the scores pick the good half.
    a_star = th.tensor([0.6, -0.4])

    def score(actions):
        return -(actions - a_star).square().sum((-2, -1))

    planner = SequencePlanner(2, horizon=3, n_candidates=200, n_iterations=3, update=update, top_k=20)
    wrong = -a_star.expand(1, 3, 2).clone()
    confident = th.full_like(wrong, 0.01)
    broad = (th.zeros_like(wrong), th.ones_like(wrong))
    gen = th.Generator().manual_seed(0)
    alone = planner.plan(score, wrong, confident, generator=gen)
    mixed = planner.plan(score, wrong, confident, generator=gen, alternative=broad)
    assert (alone.mean - a_star).norm() > 1.5  # stuck near -a*
    assert (mixed.mean - a_star).norm() < 0.3
    # The KL is still measured from the initial q, which the plan has left.
    assert mixed.kl_init_final.item() > 10 * alone.kl_init_final.item()


def test_the_alternative_draws_only_replace_the_first_iterations_share():
    planner = SequencePlanner(1, horizon=2, n_candidates=10, n_iterations=2, update="cem", top_k=10)
    seen = []

    def score(actions):
        seen.append(actions.clone())
        return th.zeros(actions.shape[:2])

    mean, std = th.zeros(1, 2, 1), th.full((1, 2, 1), 1e-3)
    alternative = (th.full((1, 2, 1), 0.9), th.full((1, 2, 1), 1e-3))
    planner.plan(score, mean, std, th.Generator().manual_seed(1), alternative, alternative_share=0.3)
    first = seen[0][0, :, 0, 0]
    assert (first[:3] - 0.9).abs().max() < 0.01 and first[3:].abs().max() < 0.01
    with pytest.raises(ValueError, match="alternative_share"):
        planner.plan(score, mean, std, alternative=alternative, alternative_share=0.0)
