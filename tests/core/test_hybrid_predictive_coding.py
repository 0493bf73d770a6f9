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
