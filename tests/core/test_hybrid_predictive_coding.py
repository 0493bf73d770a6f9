"""Hybrid predictive coding (thesis §6.1, Algorithm 2) against independent computations."""

from __future__ import annotations

import doctest

import pytest
import torch as th

from aif_core import predictive_coding
from aif_core.predictive_coding import HybridPredictiveCoding


def _net(amortised: bool = True, **kw) -> HybridPredictiveCoding:
    th.manual_seed(0)
    return HybridPredictiveCoding((6, 5, 4, 3), amortised=amortised, **kw).double()


def _data(batch: int = 7) -> tuple[th.Tensor, th.Tensor]:
    gen = th.Generator().manual_seed(1)
    x = th.rand(batch, 6, generator=gen, dtype=th.float64)
    top = th.nn.functional.one_hot(th.randint(3, (batch,), generator=gen), 3).double()
    return x, top


@pytest.mark.parametrize("amortised", [True, False])
@pytest.mark.parametrize("clamp_top", [True, False])
def test_every_iteration_lowers_the_free_energy(amortised: bool, clamp_top: bool) -> None:
    net = _net(amortised, step_size=0.02)
    x, top = _data()
    energies = [
        float(
            net.energy(net.infer(x, top if clamp_top else None, iterations=n, threshold=None).mu)
            .sum()
            .detach()
        )
        for n in range(30)
    ]
    assert all(b < a for a, b in zip(energies, energies[1:])), energies


def test_hand_written_update_is_autograds_gradient_of_the_energy() -> None:
    net = _net()
    x, _ = _data()
    gen = th.Generator().manual_seed(2)
    mu = [x] + [th.randn(7, n, generator=gen, dtype=th.float64) for n in (5, 4, 3)]
    leaves = [m.clone().requires_grad_(True) for m in mu]
    net.energy(leaves).sum().backward()
    for hand, auto in zip(net.energy_gradient(mu), leaves):
        th.testing.assert_close(hand, auto.grad)


def test_linear_gaussian_two_layers_converge_to_the_closed_form_posterior_mean() -> None:
    """x = W z + b + noise, z ~ N(0, I) (a clamped zero top predicting z): the posterior mean is
    (I + W^T W)^-1 W^T (x - b), solved here by linear algebra, not by the network."""
    th.manual_seed(3)
    net = HybridPredictiveCoding((4, 3, 2), amortised=False, step_size=0.1, weight_normalisation=False)
    net = net.double()
    with th.no_grad():  # layer 2 -> 1 predicts z = tanh(0) = 0: the standard-normal prior
        net.generative[1].weight.zero_()
        net.generative[1].bias.zero_()
    w, b = net.generative[0].weight.detach(), net.generative[0].bias.detach()
    x = th.randn(5, 4, dtype=th.float64)
    top = th.zeros(5, 2, dtype=th.float64)
    z = net.infer(x, top, iterations=2000, threshold=None).mu[1]
    posterior = th.linalg.solve(th.eye(3, dtype=th.float64) + w.T @ w, (w.T @ (x - b).T)).T
    th.testing.assert_close(z, posterior, atol=1e-8, rtol=1e-6)


def _steep(monotone: bool, amortised: bool = False) -> HybridPredictiveCoding:
    """A network whose generative gains (weights times 6) put kappa 0.1 past explicit Euler's stability
    limit: kappa times the energy's largest curvature, about 1 + ||W_1||^2, exceeds 2."""
    th.manual_seed(0)
    net = HybridPredictiveCoding(
        (6, 5, 4, 3), amortised, step_size=0.1, weight_normalisation=False, monotone=monotone
    ).double()
    with th.no_grad():
        for layer in net.generative:
            layer.weight.mul_(6.0)
    assert 0.1 * (1 + th.linalg.matrix_norm(net.generative[0].weight, 2) ** 2) > 2
    return net


@pytest.mark.parametrize("amortised", [True, False])
def test_monotone_safeguard_never_raises_the_energy_where_plain_euler_diverges(amortised: bool) -> None:
    x, _ = _data()
    runs = {}
    for monotone in (False, True):
        net = _steep(monotone, amortised)
        runs[monotone] = th.stack(
            [net.energy(net.infer(x, iterations=n, threshold=None).mu).detach() for n in range(40)]
        )  # (iterations, batch): each example's energy F after n iterations
    plain, safe = runs[False], runs[True]
    assert not th.isfinite(plain[-1]).all() or (plain[-1] > 1e6 * plain[0]).any()  # plain Euler diverges
    rounding = 1 + predictive_coding.ROUNDING * th.finfo(th.float64).eps
    assert (safe[1:] <= safe[:-1] * rounding).all()  # every example's F, at every iteration
    assert (safe[-1] < 0.5 * safe[0]).all()  # and it still descends
    assert _steep(True, amortised).infer(x, iterations=40, threshold=None).refused > 0


def test_monotone_iterates_equal_plain_euler_at_a_small_step() -> None:
    x, top = _data()
    plain = _net(False, step_size=0.02, monotone=False).infer(x, iterations=50, threshold=None)
    safe = _net(False, step_size=0.02).infer(x, iterations=50, threshold=None)
    euler = _net(False, step_size=0.02).initial_beliefs(x)  # eq. 6.8 written out, autograd's gradient
    for _ in range(50):
        leaves = [m.clone().requires_grad_(i > 0) for i, m in enumerate(euler)]
        _net(False).energy(leaves).sum().backward()
        euler = [euler[0]] + [m.detach() - 0.02 * m.grad for m in leaves[1:]]
    assert safe.refused == 0 and plain.refused == 0 and safe.iterations == 50
    for a, b, c in zip(safe.mu, plain.mu, euler):
        th.testing.assert_close(a, b, rtol=1e-13, atol=1e-13)
        th.testing.assert_close(a, c)


def test_monotone_steps_follow_autograds_gradient() -> None:
    """Each safeguarded step is -kappa_b dF/dmu with one kappa_b per example, either kappa / 2^k (taken)
    or 0 (refused), for every free layer."""
    net = _steep(True)
    x, _ = _data()
    for n in (0, 3, 10):
        before = net.infer(x, iterations=n, threshold=None).mu
        after = net.infer(x, iterations=n + 1, threshold=None).mu
        leaves = [m.clone().requires_grad_(True) for m in before]
        net.energy(leaves).sum().backward()
        grad = th.cat([m.grad for m in leaves[1:]], -1)
        move = th.cat([a - b for a, b in zip(after[1:], before[1:])], -1)
        ratio = -(move * grad).sum(-1) / (grad**2).sum(-1)  # the least-squares kappa_b of each example
        th.testing.assert_close(move, -ratio[:, None] * grad)
        halvings = th.log2(0.1 / ratio[ratio > 0])
        th.testing.assert_close(halvings, halvings.round())


def test_monotone_safeguard_reaches_the_closed_form_where_plain_euler_diverges() -> None:
    """The linear-Gaussian case of the test above with gains that put kappa 0.1 past Euler's limit."""
    th.manual_seed(3)
    nets = {}
    for monotone in (False, True):
        net = HybridPredictiveCoding(
            (4, 3, 2), amortised=False, step_size=0.1, weight_normalisation=False, monotone=monotone
        ).double()
        with th.no_grad():
            net.load_state_dict(nets[False].state_dict()) if nets else net.generative[0].weight.mul_(6.0)
            net.generative[1].weight.zero_()
            net.generative[1].bias.zero_()
        nets[monotone] = net
    w, b = nets[True].generative[0].weight.detach(), nets[True].generative[0].bias.detach()
    assert 0.1 * (1 + th.linalg.matrix_norm(w, 2) ** 2) > 2
    x, top = th.randn(5, 4, dtype=th.float64), th.zeros(5, 2, dtype=th.float64)
    posterior = th.linalg.solve(th.eye(3, dtype=th.float64) + w.T @ w, (w.T @ (x - b).T)).T
    diverged = nets[False].infer(x, top, iterations=200, threshold=None).mu[1]
    assert not th.isfinite(diverged).all() or (diverged - posterior).abs().max() > 1e3
    z = nets[True].infer(x, top, iterations=3000, threshold=None).mu[1]
    th.testing.assert_close(z, posterior, atol=1e-8, rtol=1e-6)


def test_amortised_only_is_one_feedforward_pass() -> None:
    net = _net()
    x, _ = _data()
    h = x
    for i, layer in enumerate(net.amortised_layers):  # an independent forward pass through the layers
        a = h @ layer.weight.T + layer.bias
        h = a if i == len(net.amortised_layers) - 1 else th.tanh(a)
    res = net.infer(x, iterations=0)
    assert res.iterations == 0
    th.testing.assert_close(res.top, h)
    th.testing.assert_close(net(x, iterations=0), h)


def test_threshold_stops_inference_once_below_it() -> None:
    net = _net(step_size=0.05)
    x, _ = _data()
    free = net.infer(x, iterations=300, threshold=None)
    level = 0.5 * (free.initial_free_energy + free.free_energy)
    stopped = net.infer(x, iterations=300, threshold=level)
    assert 0 < stopped.iterations < 300 and stopped.free_energy < level
    one_less = net.infer(x, iterations=stopped.iterations - 1, threshold=None)
    assert one_less.free_energy >= level
    assert stopped.free_energy == pytest.approx(net.mean_squared_errors(stopped.mu))


def test_clamped_layers_stay_and_standard_pc_starts_from_a_top_down_sweep() -> None:
    net = _net(amortised=False)
    x, top = _data()
    res = net.infer(x, top, iterations=5)
    assert th.equal(res.mu[0], x) and th.equal(res.top, top)
    start = net.initial_beliefs(x, top)
    th.testing.assert_close(start[2], net.predict_down(3, top).detach())
    th.testing.assert_close(start[1], net.predict_down(2, start[2]).detach())
    with pytest.raises(ValueError, match="no bottom-up"):
        net.predict_up(1, x)


def test_generation_clamps_the_top_and_reads_a_zero_error_bottom() -> None:
    net = _net()
    _, top = _data()
    image = net.generate(top)
    res = net.infer(None, top, iterations=10, threshold=None)
    assert th.equal(res.top, top)
    th.testing.assert_close(image, res.mu[0])
    assert res.free_energy == pytest.approx(0.0, abs=1e-20)


def test_learning_rules_are_local_and_reduce_their_errors() -> None:
    """theta's gradient at the converged beliefs is eq. 6.9, -eps_i f'(a_i) times the layer's input
    (batch mean), and phi's steps shrink the amortised errors towards the converged beliefs."""
    th.manual_seed(0)
    net = HybridPredictiveCoding((6, 5, 4, 3), weight_normalisation=False).double()
    x, top = _data()
    loss, inference = net.learn(x, top)
    loss.backward()
    mu = inference.mu
    for i, layer in enumerate(net.generative, start=1):
        a = mu[i] @ layer.weight.detach().T + layer.bias.detach()
        slope = th.ones_like(a) if i == 1 else 1 - th.tanh(a) ** 2
        eps = mu[i - 1] - (a if i == 1 else th.tanh(a))
        th.testing.assert_close(layer.weight.grad, -(eps * slope).T @ mu[i] / x.shape[0])
    opt = th.optim.SGD(net.amortised_layers.parameters(), lr=0.05)
    before = net.local_losses(mu)[1].item()
    for _ in range(20):
        opt.zero_grad()
        net.local_losses(mu)[1].backward()
        opt.step()
    assert net.local_losses(mu)[1].item() < before


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="two layers"):
        HybridPredictiveCoding((4,))
    with pytest.raises(ValueError, match="step_size"):
        HybridPredictiveCoding((4, 2), step_size=0.0)
    net = HybridPredictiveCoding((4, 2))
    with pytest.raises(ValueError, match="shape"):
        net.infer(th.zeros(3, 5))
    with pytest.raises(ValueError, match="data x"):
        net.infer(None)


def test_docstring_example_runs() -> None:
    result = doctest.testmod(predictive_coding, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
