"""Hybrid predictive coding (thesis §6.1, Algorithm 2): iterative and amortised inference on one energy.

Layers are numbered ``0..L``: layer 0 holds the data ``x``, layer ``L`` the top (for classification, one
node per label). The generative (top-down) function ``f_theta_i`` predicts layer ``i-1`` from layer ``i``;
the amortised (bottom-up) function ``f_phi_i`` predicts layer ``i`` from layer ``i-1``. With unit
variances the free energy of beliefs ``mu`` is the sum of squared prediction errors (eq. 6.7, 6.10),

    F(mu) = 1/2 sum_{i=1..L} ||eps_i||^2,    eps_i = mu_{i-1} - f_theta_i(mu_i),    mu_0 = x,

and inference descends it (eq. 6.8): ``mu_i <- mu_i - kappa (eps_{i+1} - J_i^T eps_i)``, with
``J_i = d f_theta_i(mu_i) / d mu_i`` and no ``eps_{L+1}`` (the top has a flat prior). Learning (eq. 6.9)
moves theta down the same energy at the converged beliefs ``mu*``, and phi down the amortised errors
``mu*_i - f_phi_i(mu*_{i-1})``; both are local: each layer's gradient needs only its own error and input.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import EllipsisType

import torch as th
from torch import nn
from torch.nn.utils.parametrizations import weight_norm

#: The monotone safeguard's allowance for rounding: a step is refused where it raises an example's free
#: energy by more than this many machine epsilons, relative.
ROUNDING = 64


@dataclass
class Inference:
    """The result of :meth:`HybridPredictiveCoding.infer`.

    :param mu: beliefs of layers ``0..L`` (layer 0 is the data where it was given), each ``(batch, n_i)``.
    :param iterations: prediction-error iterations that ran (0: the initial sweep alone).
    :param initial_free_energy: :meth:`HybridPredictiveCoding.mean_squared_errors` of the initial beliefs.
    :param free_energy: the same at the returned beliefs.
    :param refused: steps refused by the monotone safeguard, summed over examples and iterations (0 without
        it, and wherever every step lowered its example's energy).
    """

    mu: list[th.Tensor]
    iterations: int
    initial_free_energy: float
    free_energy: float
    refused: int = 0

    @property
    def top(self) -> th.Tensor:
        """Beliefs of the top layer ``L``."""
        return self.mu[-1]


class HybridPredictiveCoding(nn.Module):
    """An L-layer hybrid predictive coding network (thesis §6.1.2, Algorithm 2).

    One class holds the three schemes the thesis compares: hybrid predictive coding (``amortised=True``),
    standard predictive coding (``amortised=False``: no phi; beliefs start from a top-down sweep) and the
    amortised component alone (``iterations=0``: one feedforward pass of phi). Labels are priors at the top
    layer: :meth:`learn` clamps it to one-hot labels when given (§6.1.3), :meth:`classify` leaves it free and
    reads its largest node, :meth:`generate` clamps it and reads out the bottom layer.

    Examples:
        >>> import torch as th
        >>> from aif_core.predictive_coding import HybridPredictiveCoding
        >>> _ = th.manual_seed(0)
        >>> net = HybridPredictiveCoding((16, 32, 3), iterations=50, step_size=0.1)
        >>> optimiser = th.optim.Adam(net.parameters(), lr=0.01)
        >>> x, y = th.rand(64, 16), th.randint(3, (64,))
        >>> for _ in range(20):
        ...     optimiser.zero_grad()
        ...     net.learn(x, th.nn.functional.one_hot(y, 3).float())[0].backward()
        ...     optimiser.step()
        >>> beliefs = net(x)  # amortised sweep, then iterations until the threshold: (64, 3)
        >>> beliefs.shape, net.classify(x).shape, net.generate(th.eye(3)).shape
        (torch.Size([64, 3]), torch.Size([64]), torch.Size([3, 16]))

    In front of a policy, the network is an encoder of observations: ``net(obs)`` (or
    ``net.infer(obs).mu[i]`` for a hidden layer) gives beliefs to the policy's input, fast once the
    amortised sweep alone is accurate and refined by iterations when it is not. The encoder learns from
    its own loss, ``net.learn(obs)`` with the top free (unsupervised), on the same batches as the policy,
    with its own optimiser; its beliefs reach the policy detached, as inference is not differentiated.

    Safeguard of the steps (``monotone``). Eq. 6.8 is integrated by explicit Euler steps, ``mu <- mu - kappa
    dF/dmu``, which lower F only while kappa times the largest curvature of F (which grows with the
    generative weights' gains) stays below 2; past it the iterates oscillate with growing amplitude. With
    ``monotone`` (the default), every iteration computes each example's F at its proposed step, in the same
    pass that gives the next gradient, and takes the step only if F did not rise by more than its rounding
    (a relative ``ROUNDING`` machine epsilons); otherwise that example keeps its previous beliefs and halves
    its own kappa. Each example's F is therefore non-increasing over the iterations, an iteration costs what
    a plain one costs, and wherever every step lowers F (kappa small enough for the energy at hand) the
    iterates are exactly the plain Euler ones. A refused step counts as an iteration.

    :param sizes: nodes per layer ``(n_0, ..., n_L)``, data first (thesis: 784, 500, 500, 10).
    :param amortised: whether the bottom-up functions phi exist and set the initial beliefs (hybrid) or
        not (standard predictive coding).
    :param iterations: most prediction-error iterations N of inference (thesis: 100).
    :param step_size: kappa of eq. 6.8 (thesis: 0.01).
    :param threshold: stop iterating once :meth:`mean_squared_errors` is below it (thesis: 0.005 for its
        adaptive runs); None: always run ``iterations``.
    :param weight_normalisation: weight normalisation of theta's weights (thesis: on).
    :param top_init: initial value of a free top layer in standard predictive coding (no amortised guess).
    :param monotone: the safeguard of explicit Euler steps (above): a step that would raise an
        example's free energy F is refused; that example keeps its beliefs and its step size is halved for
        the rest of the inference. Off: the plain Euler steps of eq. 6.8, which diverge once kappa times
        the energy's largest curvature exceeds 2.
    """

    def __init__(
        self,
        sizes: Sequence[int],
        amortised: bool = True,
        iterations: int = 100,
        step_size: float = 0.01,
        threshold: float | None = None,
        weight_normalisation: bool = True,
        top_init: float = 0.0,
        monotone: bool = True,
    ) -> None:
        super().__init__()
        sizes = tuple(int(n) for n in sizes)
        if len(sizes) < 2 or min(sizes) < 1:
            raise ValueError(f"sizes needs at least two layers of at least one node, got {sizes}")
        if iterations < 0 or step_size <= 0:
            raise ValueError(f"need iterations >= 0 and step_size > 0, got {iterations} and {step_size}")
        if threshold is not None and threshold < 0:
            raise ValueError(f"threshold must be >= 0 or None, got {threshold}")
        self.sizes, self.amortised, self.iterations = sizes, amortised, iterations
        self.step_size, self.threshold, self.top_init = step_size, threshold, top_init
        self.monotone = monotone
        norm = weight_norm if weight_normalisation else (lambda m: m)
        # generative[i - 1] is f_theta_i: layer i -> prediction of layer i-1 (tanh except towards the data)
        self.generative = nn.ModuleList(norm(nn.Linear(sizes[i], sizes[i - 1])) for i in range(1, len(sizes)))
        # amortised[i - 1] is f_phi_i: layer i-1 -> guess of layer i (tanh except into the top)
        self.amortised_layers = (
            nn.ModuleList(nn.Linear(sizes[i - 1], sizes[i]) for i in range(1, len(sizes)))
            if amortised
            else None
        )

    @property
    def n_layers(self) -> int:
        """L, the number of generative (and amortised) functions."""
        return len(self.sizes) - 1

    # -- the two sets of functions ---------------------------------------------------------------------

    def _theta(self) -> list[tuple[th.Tensor, th.Tensor]]:
        """The generative weights and biases (weight-normalised weights recomputed once), detached."""
        return [(g.weight.detach(), g.bias.detach()) for g in self.generative]

    @staticmethod
    def _predict_down(i: int, mu_i: th.Tensor, w: th.Tensor, b: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """f_theta_i(mu_i) and its activation's derivative at the pre-activation (ones for i = 1)."""
        a = mu_i @ w.T + b
        if i == 1:
            return a, th.ones_like(a)
        out = th.tanh(a)
        return out, 1.0 - out**2

    def predict_down(self, i: int, mu_i: th.Tensor) -> th.Tensor:
        """f_theta_i(mu_i), the top-down prediction of layer ``i - 1`` (differentiable in theta).

        :param i: layer ``1..L`` that predicts.
        :param mu_i: its beliefs ``(batch, n_i)``.
        """
        a = self.generative[i - 1](mu_i)
        return a if i == 1 else th.tanh(a)

    def predict_up(self, i: int, mu_below: th.Tensor) -> th.Tensor:
        """f_phi_i(mu_{i-1}), the amortised guess of layer ``i`` (differentiable in phi).

        :param i: layer ``1..L`` that is guessed.
        :param mu_below: beliefs of layer ``i - 1`` ``(batch, n_{i-1})``.
        """
        if self.amortised_layers is None:
            raise ValueError("standard predictive coding (amortised=False) has no bottom-up functions")
        a = self.amortised_layers[i - 1](mu_below)
        return a if i == self.n_layers else th.tanh(a)

    # -- energy ---------------------------------------------------------------------------------------

    def prediction_errors(self, mu: Sequence[th.Tensor]) -> list[th.Tensor]:
        """eps_i = mu_{i-1} - f_theta_i(mu_i) for i = 1..L (eq. 6.7, Algorithm 2), differentiable.

        :param mu: beliefs of layers ``0..L``.
        """
        return [mu[i - 1] - self.predict_down(i, mu[i]) for i in range(1, len(mu))]

    def energy(self, mu: Sequence[th.Tensor]) -> th.Tensor:
        """F(mu) per example: half the sum of squared prediction errors over layers and nodes (eq. 6.7 with
        unit variances and constants dropped), shape ``(batch,)``.

        :param mu: beliefs of layers ``0..L``.
        """
        return sum(0.5 * (e**2).sum(-1) for e in self.prediction_errors(mu))

    def mean_squared_errors(self, mu: Sequence[th.Tensor]) -> float:
        """The stopping statistic of §6.1.4: the sum over layers of the mean (over examples and nodes)
        squared prediction error.

        :param mu: beliefs of layers ``0..L``.
        """
        with th.no_grad():
            return float(sum((e**2).mean() for e in self.prediction_errors(mu)))

    def energy_gradient(self, mu: Sequence[th.Tensor]) -> list[th.Tensor]:
        """dF/dmu_i for every layer ``0..L`` by the hand-written rule of eq. 6.8,
        ``eps_{i+1} - J_i^T eps_i`` (a layer's own error minus the error below it sent up through the
        generative Jacobian); layer 0's has no second term, layer L's no first.

        :param mu: beliefs of layers ``0..L``.
        """
        with th.no_grad():
            return self._gradient(list(mu), self._theta())[0]

    @staticmethod
    def _gradient(
        mu: list[th.Tensor], theta: list[tuple[th.Tensor, th.Tensor]]
    ) -> tuple[list[th.Tensor], th.Tensor]:
        """The gradients of :meth:`energy_gradient` and each example's squared errors summed per layer,
        ``(batch, L)``, from one pass."""
        grads = [th.zeros_like(m) for m in mu]
        squared = []
        for i in range(1, len(mu)):
            w, b = theta[i - 1]
            pred, slope = HybridPredictiveCoding._predict_down(i, mu[i], w, b)
            eps = mu[i - 1] - pred
            grads[i - 1] += eps
            grads[i] -= (eps * slope) @ w
            squared.append((eps**2).sum(-1))
        return grads, th.stack(squared, -1)

    def _statistic(self, squared: th.Tensor) -> float:
        """:meth:`mean_squared_errors` from :meth:`_gradient`'s squared errors (one host sync)."""
        nodes = th.tensor(self.sizes[:-1], dtype=squared.dtype, device=squared.device)
        return float((squared.sum(0) / (squared.shape[0] * nodes)).sum())

    # -- inference ------------------------------------------------------------------------------------

    def initial_beliefs(self, x: th.Tensor | None, top: th.Tensor | None = None) -> list[th.Tensor]:
        """Beliefs before iterating: the amortised sweep ``mu_i = f_phi_i(mu_{i-1})`` from the data
        (Algorithm 2, "Amortised Inference"); without phi, or without data, a top-down sweep
        ``mu_{i-1} = f_theta_i(mu_i)`` from the top (``top``, else ``top_init``). A given ``top`` replaces
        the top layer's guess (a clamped label).

        :param x: data ``(batch, n_0)``, or None to generate.
        :param top: clamped top-layer values ``(batch, n_L)``, or None.
        """
        if x is None and top is None:
            raise ValueError("give the data x, the top layer, or both")
        with th.no_grad():
            if x is not None and self.amortised_layers is not None:
                mu = [x]
                for i in range(1, self.n_layers + 1):
                    mu.append(self.predict_up(i, mu[-1]))
                if top is not None:
                    mu[-1] = top
                return mu
            batch = (x if x is not None else top).shape[0]
            like = self.generative[-1].bias
            shape = (batch, self.sizes[-1])
            start = (
                th.full(shape, float(self.top_init), dtype=like.dtype, device=like.device)
                if top is None
                else top
            )
            mu = [start]
            for i in range(self.n_layers, 0, -1):
                mu.insert(0, self.predict_down(i, mu[0]))
            if x is not None:
                mu[0] = x
            return mu

    def infer(
        self,
        x: th.Tensor | None,
        top: th.Tensor | None = None,
        iterations: int | None = None,
        threshold: float | None | EllipsisType = ...,
    ) -> Inference:
        """Algorithm 2's inference: the initial beliefs (:meth:`initial_beliefs`), then up to ``iterations``
        steps of eq. 6.8 on every free layer, stopping before a step once :meth:`mean_squared_errors` is
        below ``threshold``. The data layer (when given) and a given top are clamped. With ``monotone``, a
        step that would raise an example's free energy is refused (class Notes).

        :param x: data ``(batch, n_0)``, or None to generate (the bottom layer is then free).
        :param top: clamped top-layer values ``(batch, n_L)``, or None for a free top.
        :param iterations: most iterations (default: the network's).
        :param threshold: stopping threshold (``...``, the default: the network's; None: no early stop).
        """
        iterations = self.iterations if iterations is None else iterations
        threshold = self.threshold if threshold is ... else threshold
        if iterations < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}")
        for name, t, n in (("x", x, self.sizes[0]), ("top", top, self.sizes[-1])):
            if t is not None and (t.dim() != 2 or t.shape[1] != n):
                raise ValueError(f"{name} must have shape (batch, {n}), got {tuple(t.shape)}")
        mu = self.initial_beliefs(x, top)
        clamped = {0} if x is not None else set()
        clamped |= {self.n_layers} if top is not None else set()
        free = [i for i in range(len(mu)) if i not in clamped]
        theta = self._theta()
        with th.no_grad():
            grads, squared = self._gradient(mu, theta)
            initial = current = self._statistic(squared)
            step = th.full((mu[0].shape[0], 1), self.step_size, dtype=mu[0].dtype, device=mu[0].device)
            refused, done = th.zeros((), dtype=th.long, device=mu[0].device), 0
            while done < iterations and (threshold is None or current >= threshold):
                trial = list(mu)
                for i in free:
                    trial[i] = mu[i] - (step if self.monotone else self.step_size) * grads[i]
                trial_grads, trial_squared = self._gradient(trial, theta)
                if self.monotone:
                    bound = squared.sum(-1) * (1.0 + ROUNDING * th.finfo(squared.dtype).eps)
                    worse = ~(trial_squared.sum(-1) <= bound)  # a non-finite energy is worse too
                    keep = worse[:, None]
                    trial = [th.where(keep, m, t) for m, t in zip(mu, trial)]
                    trial_grads = [th.where(keep, g, t) for g, t in zip(grads, trial_grads)]
                    trial_squared = th.where(keep, squared, trial_squared)
                    step = th.where(keep, 0.5 * step, step)
                    refused += worse.sum()
                mu, grads, squared = trial, trial_grads, trial_squared
                done += 1
                current = self._statistic(squared)
        return Inference(mu, done, initial, current, int(refused))

    def forward(self, x: th.Tensor, iterations: int | None = None) -> th.Tensor:
        """Top-layer beliefs of data ``x`` with a free top: the amortised sweep plus up to ``iterations``
        iterations (default: the network's), detached.

        :param x: data ``(batch, n_0)``.
        :param iterations: most iterations; 0 gives the amortised sweep alone.
        """
        return self.infer(x, iterations=iterations).top

    def classify(self, x: th.Tensor, iterations: int | None = None) -> th.Tensor:
        """Labels: the largest top node after inference with a free top (§6.1.3), shape ``(batch,)``.

        :param x: data ``(batch, n_0)``.
        :param iterations: most iterations (default: the network's); 0 gives the amortised prediction.
        """
        return self.forward(x, iterations).argmax(-1)

    def generate(self, top: th.Tensor, iterations: int | None = None) -> th.Tensor:
        """Data generated from a clamped top (§6.1.3): inference with the bottom layer free, read out at
        the bottom, shape ``(batch, n_0)``. From the top-down sweep every error is already zero, so the
        iterations stop at once unless the threshold is None.

        :param top: clamped top-layer values ``(batch, n_L)``, e.g. one-hot labels.
        :param iterations: most iterations (default: the network's).
        """
        return self.infer(None, top, iterations).mu[0]

    # -- learning -------------------------------------------------------------------------------------

    def local_losses(self, mu: Sequence[th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
        """The losses whose gradients are the learning rules at beliefs ``mu`` (held fixed): theta's is the
        energy's batch mean (its gradient is eq. 6.9, ``-eps_i f'`` times the layer's input), phi's half the
        squared amortised errors ``mu_i - f_phi_i(mu_{i-1})`` (zero without phi).

        :param mu: converged beliefs ``mu*`` of layers ``0..L``.
        """
        mu = [m.detach() for m in mu]
        theta_loss = self.energy(mu).mean()
        if self.amortised_layers is None:
            return theta_loss, th.zeros(())
        phi_loss = sum(
            0.5 * ((mu[i] - self.predict_up(i, mu[i - 1])) ** 2).sum(-1) for i in range(1, len(mu))
        ).mean()
        return theta_loss, phi_loss

    def learn(
        self, x: th.Tensor, top: th.Tensor | None = None, iterations: int | None = None
    ) -> tuple[th.Tensor, Inference]:
        """Algorithm 2 on a batch: inference with the data clamped (and the top, e.g. one-hot labels, when
        given), then the loss of :meth:`local_losses` at the converged beliefs. Call ``backward()`` on it
        and step an optimiser over :meth:`parameters` (thesis: Adam, learning rate 0.01).

        :param x: data ``(batch, n_0)``.
        :param top: clamped top-layer values ``(batch, n_L)``, or None to learn without labels.
        :param iterations: most iterations (default: the network's).
        """
        inference = self.infer(x, top, iterations)
        theta_loss, phi_loss = self.local_losses(inference.mu)
        return theta_loss + phi_loss, inference
