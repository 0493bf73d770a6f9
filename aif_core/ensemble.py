"""Probabilistic ensemble transition model p(s_{t+1} | s_t, a_t, theta) (thesis §3.4.5, eq. 3.19-3.21).

The E members are particles of p(theta | D). Every member predicts a diagonal Gaussian over the *state
delta* s_{t+1} - s_t. All members are evaluated together: weights are stacked along a leading ensemble
dimension and every layer is one batched matmul (``th.bmm``), never a Python loop over members.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch as th
from torch import nn
from torch.nn import functional as F

from aif_core.precision import CastableWeights, affine, cast_layers, set_for_block


class Normalizer(nn.Module):
    """Per-dimension affine normaliser whose statistics are fitted to data.

    :param dim: number of features.
    :param eps: lower bound of the standard deviation, so constant features do not divide by zero.
    """

    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("std", th.ones(dim))

    @th.no_grad()
    def fit(self, data: th.Tensor) -> None:
        """Set the statistics to those of ``data`` of shape (N, dim)."""
        self.mean.copy_(data.mean(0))
        std = data.std(0) if data.shape[0] > 1 else th.ones_like(self.std)
        self.std.copy_(std.clamp_min(self.eps))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x: th.Tensor) -> th.Tensor:
        return x * self.std + self.mean


class EnsembleLinear(CastableWeights, nn.Module):
    """E independent linear layers applied as one batched matmul.

    :param ensemble_size: number of members E.
    :param in_features: input size.
    :param out_features: output size.
    """

    def __init__(self, ensemble_size: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(th.empty(ensemble_size, in_features, out_features))
        self.bias = nn.Parameter(th.empty(ensemble_size, 1, out_features))
        #: The weights and biases of the first E' members, each repeated k times, while
        #: :meth:`GaussianEnsemble.thread_balanced` holds, else None. Set here, not as a class default: a
        #: compiled rollout guards on the instance's attributes, and the block's restore would otherwise
        #: add one after the first call (a recompilation at the second).
        self.split: tuple[th.Tensor, th.Tensor] | None = None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # The same scale as nn.Linear's default (Kaiming-uniform with a = sqrt(5)), member by member.
        bound = 1.0 / math.sqrt(self.weight.shape[1])
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: th.Tensor, columns: int | None = None, split: bool = False) -> th.Tensor:
        """(E', B, in) -> (E', B, out) with the first E' <= E members (views, no copy), or its first
        ``columns`` outputs alone; ``x`` in the weights' dtype. With ``split``, ``x`` is (E' k, B / k, in):
        each of the :attr:`split` members' rows as k batches (:meth:`GaussianEnsemble.thread_balanced`),
        and so is the output."""
        weight, bias = self.split if split else self.weights()
        weight, bias = first_members(weight, x.shape[0]), first_members(bias, x.shape[0])
        if columns is not None:
            weight, bias = weight[..., :columns], bias[..., :columns]
        return affine(x, weight, bias)


def first_members(tensor: th.Tensor, n: int) -> th.Tensor:
    """The first ``n`` members' entries of a per-member ``tensor`` (E, ...): a view where ``n < E``, the
    tensor itself otherwise, since an eager plan is bound by the operators it dispatches and a slice at
    every layer call is one more of them."""
    return tensor if tensor.shape[0] == n else tensor[:n]


#: The largest split of :func:`balanced_split`: the repeated weights take k times the predicting members'
#: memory (a bound, not a measured optimum: only 2 threads, k = 2, were timed).
MAX_SPLIT = 8


def balanced_split(n_members: int, n_threads: int) -> int:
    """The k <= :data:`MAX_SPLIT` whose ``n_members * k`` batches the threads share most evenly (batches
    over T times the batches of the busiest thread), the smallest of equals: T / gcd(E, T) where that is
    at most the cap (5 members: 2 on 2 threads, 4 on 4, 8 on 8; 3 on 16, 15 batches for 16 threads)."""

    def balance(k: int) -> float:
        batches = n_members * k
        return batches / (n_threads * -(-batches // n_threads))

    return max(range(1, MAX_SPLIT + 1), key=lambda k: (balance(k), -k))


class GaussianEnsemble(nn.Module):
    """Ensemble of Gaussian MLPs over the state delta, with normalised inputs and targets.

    Inputs (s, a) are normalised with data statistics; the network predicts the delta in normalised
    units, so that every state dimension is learned on the same scale. The log-variance is kept inside
    learnable bounds with PETS' soft clamp (``max - softplus(max - x)``, then ``min + softplus(x - min)``)
    and :meth:`bound_penalty` pulls the bounds inwards during training.

    :param state_dim: size of the state (= observation, fully observed case, §3.4.5).
    :param action_dim: size of the action.
    :param ensemble_size: number of members E.
    :param hidden_sizes: hidden layer widths (thesis: 400; the original code used 3 hidden layers).
    :param activation: hidden activation class (thesis: swish, i.e. SiLU).
    :param init_max_logvar: initial upper log-variance bound, in normalised units.
    :param init_min_logvar: initial lower log-variance bound, in normalised units.
    :param n_elites: members that predict (PETS/MBPO's elites): every member is trained, and after a fit
        with a held-out split the best ``n_elites`` by held-out error move to the front
        (:meth:`select_elites`) and alone make the predictions; None: all ``ensemble_size``.
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        ensemble_size: int = 5,
        hidden_sizes: Sequence[int] = (200, 200, 200),
        activation: type[nn.Module] = nn.SiLU,
        init_max_logvar: float = 0.5,
        init_min_logvar: float = -10.0,
        n_elites: int | None = None,
    ) -> None:
        super().__init__()
        if ensemble_size < 1:
            raise ValueError(f"ensemble_size must be >= 1, got {ensemble_size}")
        if n_elites is not None and not 1 <= n_elites <= ensemble_size:
            raise ValueError(f"n_elites must be in [1, ensemble_size={ensemble_size}], got {n_elites}")
        self.state_dim = state_dim
        self.action_dim = action_dim
        self.ensemble_size = ensemble_size
        #: Members that predict: the first ``n_members`` (the elites after :meth:`select_elites`).
        self.n_members = ensemble_size if n_elites is None else n_elites
        #: The CPU threads :meth:`thread_balanced` balances the matmuls for, and the batches per member of
        #: every matmul it makes (k): 1 and 1 outside that block.
        self.balanced_threads = self.row_split = 1
        self.init_max_logvar = init_max_logvar
        self.init_min_logvar = init_min_logvar
        sizes = [state_dim + action_dim, *hidden_sizes]
        self.hidden = nn.ModuleList(
            EnsembleLinear(ensemble_size, i, o) for i, o in zip(sizes[:-1], sizes[1:])
        )
        self.activation = activation()
        self.head = EnsembleLinear(ensemble_size, sizes[-1], 2 * state_dim)
        self.max_logvar = nn.Parameter(th.full((ensemble_size, 1, state_dim), init_max_logvar))
        self.min_logvar = nn.Parameter(th.full((ensemble_size, 1, state_dim), init_min_logvar))
        self.input_normalizer = Normalizer(state_dim + action_dim)
        self.delta_normalizer = Normalizer(state_dim)

    def reset_parameters(self) -> None:
        """Fresh weights for every member (the thesis' cold start); normalisers are kept."""
        for layer in [*self.hidden, self.head]:
            layer.reset_parameters()
        with th.no_grad():
            self.max_logvar.fill_(self.init_max_logvar)
            self.min_logvar.fill_(self.init_min_logvar)

    @property
    def widest_layer(self) -> int:
        """The largest output width of the layers (hidden or head): the widest activation per row."""
        return max(layer.weight.shape[-1] for layer in [*self.hidden, self.head])

    def fit_normalizers(self, states: th.Tensor, actions: th.Tensor, next_states: th.Tensor) -> None:
        """Fit the input and target statistics to a data set of transitions."""
        self.input_normalizer.fit(th.cat([states, actions], -1))
        self.delta_normalizer.fit(next_states - states)

    def delta_targets(self, states: th.Tensor, next_states: th.Tensor) -> th.Tensor:
        """Training targets: the state delta s_{t+1} - s_t in normalised units, shaped as ``states``."""
        return self.delta_normalizer(next_states - states)

    def forward(self, states: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Moments of every member's prediction of the normalised delta.

        :param states: (B, S), evaluated by every predicting member (same input for all members, Algorithm 1),
            or (E', B, S), one batch for each of the first E' members (training on bootstraps: all E).
        :param actions: (B, A) or (E', B, A), matching ``states``.
        :return: mean and log-variance, each (E', B, S) with E' = ``n_members`` for 2-D inputs, in
            normalised delta units.
        """
        return self.moments(self.features(states, actions))

    def features(self, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The last hidden layer's activations (E', B, H) of :meth:`forward`'s inputs, before the head, in
        the layers' dtype."""
        # Cast once to the dtype the layers multiply in (a lower one inside matmul_precision); they keep it.
        x = self.input_normalizer(th.cat([states, actions], -1)).to(self.head.weights()[0].dtype)
        if x.dim() == 2:
            x = x.expand(self.n_members, *x.shape)
        shape = x.shape[:2]
        # Split rows stay split through every layer and activation: a compiled step's fused bias and
        # activation pass then shares the E' k batches among the threads too, not the E' members.
        x, split = self._row_batches(x)
        for layer in self.hidden:
            x = self.activation(layer(x, split=split))
        return x.view(*shape, -1)

    def _row_batches(self, x: th.Tensor) -> tuple[th.Tensor, bool]:
        """(E', B, F) ``x`` as the (E' k, B / k, F) batches of :meth:`thread_balanced` and True, where they
        apply (every predicting member, k divides B); else ``x`` and False."""
        (n, rows), k = x.shape[:2], self.row_split
        if k == 1 or n != self.n_members or rows % k:
            return x, False
        return x.reshape(n * k, rows // k, x.shape[-1]), True

    def _head_output(self, features: th.Tensor, columns: int | None = None) -> th.Tensor:
        """The head on (E', B, H) ``features``, (E', B, out) (its first ``columns`` outputs alone)."""
        x, split = self._row_batches(features)
        return self.head(x, columns, split).view(*features.shape[:2], -1)

    def moments(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and soft-clamped log-variance (each (E', B, S), the parameters' dtype) of the head on
        (E', B, H) ``features``."""
        mean, logvar, max_logvar, min_logvar = self._head(features)
        logvar = max_logvar - F.softplus(max_logvar - logvar)
        logvar = min_logvar + F.softplus(logvar - min_logvar)
        return mean, logvar

    def mean_variance(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and variance (each (E', B, S)) of :meth:`moments`, the variance without logarithms: the soft
        clamps' exponential is exp(min + softplus(max - softplus(max - x) - min)) = e^min + e^max
        sigmoid(x - max) in closed form: one exponential per element instead of the clamps' two softplus
        and an exp (the information gain of every imagined step needs the variances alone)."""
        mean, logvar, max_logvar, min_logvar = self._head(features)
        return mean, min_logvar.exp() + max_logvar.exp() * th.sigmoid(logvar - max_logvar)

    def _head(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """The head's mean and raw log-variance on ``features``, and its members' log-variance bounds."""
        mean, logvar = self._head_output(features).to(self.max_logvar.dtype).chunk(2, dim=-1)
        n = features.shape[0]
        return mean, logvar, first_members(self.max_logvar, n), first_members(self.min_logvar, n)

    def head_mean(self, features: th.Tensor) -> th.Tensor:
        """The mean half of :meth:`moments` alone, (E', B, S): the head's mean columns, without the
        log-variance and its clamps (member-mean particles never use them)."""
        return self._head_output(features, self.state_dim).to(self.max_logvar.dtype)

    @contextmanager
    def matmul_precision(self, dtype: th.dtype) -> Iterator[None]:
        """Every layer multiplies in ``dtype`` for the block (weights cast once); inputs, states and the
        returned moments keep the parameters' dtype. For planning only (:mod:`aif_core.precision`)."""
        with cast_layers([*self.hidden, self.head], dtype):
            yield

    @contextmanager
    def thread_balanced(self, device: th.device) -> Iterator[None]:
        """For the block, every layer multiplies each predicting member's rows as k equal batches
        (:func:`balanced_split` of E' members on T torch threads of a CPU ``device``; k = 1, no change, on
        one thread or another device), so that the threads share the batches of every matmul evenly.

        MKL's batched matmul deals whole batches to the threads: 5 members on 2 threads run as 3 + 2, and a
        (5, 262, 400) x (5, 400, 400) product reached 251 GFLOP/s against 289-306 for 2 or 4 batches (one
        process, this machine's 2 threads); inductor's fused passes after them deal the outer dimension in
        the same way. The weights and biases are repeated once for the block (E' k copies, still
        differentiable), a member's rows are a view and stay split through the network (its hidden
        activations too); a batch of rows that k does not divide runs as before. :attr:`balanced_threads`
        is T and :attr:`row_split` k inside the block (read there, not from torch, by a compiled rollout:
        ``th.get_num_threads`` would break its graph). For planning (:func:`score_sequences` holds it,
        inside any :meth:`matmul_precision`); values are unchanged up to float rounding.
        """
        n_threads = th.get_num_threads() if th.device(device).type == "cpu" else 1
        split = balanced_split(self.n_members, n_threads)
        layers = [*self.hidden, self.head]
        members = self.n_members
        pairs = [  # each layer's weight and bias, every predicting member repeated k times; None: no split
            tuple(p[:members].repeat_interleave(split, 0) for p in layer.weights()) if split > 1 else None
            for layer in layers
        ]
        with (
            set_for_block([self], "balanced_threads", [n_threads]),
            set_for_block([self], "row_split", [split]),
            set_for_block(layers, "split", pairs),
        ):
            yield

    @th.no_grad()
    def select_elites(self, errors: th.Tensor) -> None:
        """Move the members with the lowest (E,) held-out ``errors`` to the front, in order, so that the
        first ``n_members`` are the elites."""
        order = th.argsort(errors)
        for param in self.parameters():
            param.copy_(param[order])

    def next_state_moments(self, states: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Per-member mean and variance of s_{t+1} in raw state units, each (E, B, S)."""
        mean, logvar = self(states, actions)
        std = self.delta_normalizer.std
        return states + self.delta_normalizer.inverse(mean), logvar.exp() * std.square()

    def sample_next_state(
        self,
        states: th.Tensor,
        mean: th.Tensor,
        logvar: th.Tensor,
        generator: th.Generator | None = None,
    ) -> th.Tensor:
        """Draw s_{t+1} from the ensemble's mixture: a uniformly chosen member, then its Gaussian.

        :param states: (B, S) input states the moments were computed from.
        :param mean: (E, B, S) normalised delta means from :meth:`forward`.
        :param logvar: (E, B, S) normalised delta log-variances.
        :param generator: optional torch generator (default: the global one, seeded by SB3).
        :return: (B, S) sampled next states in raw units.
        """
        n = states.shape[0]
        member = th.randint(mean.shape[0], (1, n, 1), device=states.device, generator=generator)
        member = member.expand(1, n, self.state_dim)
        mu = mean.gather(0, member)[0]
        std = (0.5 * logvar.gather(0, member)[0]).exp()
        noise = th.randn(mu.shape, device=mu.device, dtype=mu.dtype, generator=generator)
        return states + self.delta_normalizer.inverse(mu + std * noise)

    def sample_one_member(
        self, states: th.Tensor, actions: th.Tensor, generator: th.Generator | None = None
    ) -> th.Tensor:
        """Draw s_{t+1} from the mixture evaluating only the member each particle uses (E times cheaper).

        For objectives that need no member moments. A random permutation deals the M particles out to the
        E members in equal shares (the last share padded with repeats that are discarded), so each
        particle's member is uniform, as in :meth:`sample_next_state`, and every member is one batch of
        the same batched matmul.

        :param states: (M, S) particle states.
        :param actions: (M, A) actions in [-1, 1].
        :param generator: optional torch generator.
        :return: (M, S) sampled next states in raw units.
        """
        n = states.shape[0]
        share = -(-n // self.n_members)
        order = th.randperm(n, device=states.device, generator=generator)
        index = th.cat([order, order[: share * self.n_members - n]]).view(self.n_members, share)
        mean, logvar = self(states[index], actions[index])
        noise = th.randn(mean.shape, device=mean.device, dtype=mean.dtype, generator=generator)
        delta = self.delta_normalizer.inverse(mean + (0.5 * logvar).exp() * noise).reshape(-1, self.state_dim)
        next_states = th.empty_like(states)
        next_states[order] = states[order] + delta[:n]
        return next_states

    def bound_penalty(self) -> th.Tensor:
        """PETS' penalty that keeps the learned log-variance bounds tight."""
        return self.max_logvar.sum() - self.min_logvar.sum()

    def matmul_flops(self, n_rows: int, mean_only: bool = False) -> int:
        """Multiply-add FLOPs (2 per MAC) of one forward pass of the predicting members on ``n_rows``
        inputs each (with ``mean_only``, the head's mean columns alone, as :meth:`head_mean`)."""
        sizes = [tuple(layer.weight.shape[1:]) for layer in [*self.hidden, self.head]]
        if mean_only:
            sizes[-1] = (sizes[-1][0], self.state_dim)
        return 2 * self.n_members * n_rows * sum(i * o for i, o in sizes)
