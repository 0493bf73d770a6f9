"""Reward model p(o_r | s, a) = N(f_lambda(s, a), 1) (thesis §3.4.5, eq. 3.19-3.21).

The model is trained on aligned rows (s_t, a_t) -> r_t, or (s_t, a_t, s_{t+1}) -> r_t with
``next_state=True``, and queried with the same pairing in imagined rollouts. The thesis defines the reward
likelihood on the state reached, and the rewards of the MuJoCo tasks (Half-Cheetah's velocities, Cup
Catch's ball-in-cup) are functions of it: from (s_t, a_t) alone the model must also predict the dynamics.
Inputs and the target are normalised with data statistics, so rewards far from zero or on any scale are
learned as well as unit ones; the output is in raw reward units. A user-supplied function with the same
call signature can replace it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import torch as th
from torch import nn

from aif_core.ensemble import Normalizer
from aif_core.precision import CastableLinear, cast_layers

#: ``reward_fn(state, action, next_state) -> reward`` on (..., S), (..., A), (..., S) -> (...).
RewardFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]


class RewardModel(nn.Module):
    """MLP mean of a unit-variance Gaussian reward likelihood.

    :param state_dim: size of the state.
    :param action_dim: size of the action.
    :param hidden_sizes: hidden widths (thesis: two layers of 400).
    :param activation: hidden activation class (thesis: ReLU).
    :param next_state: model r_t as a function of (s_t, a_t, s_{t+1}) instead of (s_t, a_t).
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int] = (400, 400),
        activation: type[nn.Module] = nn.ReLU,
        next_state: bool = False,
    ) -> None:
        super().__init__()
        self.next_state = next_state
        in_features = (2 if next_state else 1) * state_dim + action_dim
        layers: list[nn.Module] = []
        sizes = [in_features, *hidden_sizes]
        for i, o in zip(sizes[:-1], sizes[1:]):
            layers += [CastableLinear(i, o), activation()]
        layers.append(CastableLinear(sizes[-1], 1))
        self.net = nn.Sequential(*layers)
        self.input_normalizer = Normalizer(in_features)
        self.reward_normalizer = Normalizer(1)

    def reset_parameters(self) -> None:
        """Fresh weights (cold start); the normalisers are kept."""
        for module in self.net:
            if isinstance(module, nn.Linear):
                module.reset_parameters()

    def inputs(self, states: th.Tensor, actions: th.Tensor, next_states: th.Tensor | None) -> th.Tensor:
        """The raw input rows: (s_t, a_t), or (s_t, a_t, s_{t+1}) for a model of the state reached."""
        if not self.next_state:
            return th.cat([states, actions], -1)
        if next_states is None:
            raise ValueError("this reward model scores the state reached: pass next_states")
        return th.cat([states, actions, next_states], -1)

    def fit_normalizers(
        self,
        states: th.Tensor,
        actions: th.Tensor,
        rewards: th.Tensor | None = None,
        next_states: th.Tensor | None = None,
    ) -> None:
        """Fit the input statistics to the input rows and, given the (N,) rewards, the target's."""
        self.input_normalizer.fit(self.inputs(states, actions, next_states))
        if rewards is not None:
            self.reward_normalizer.fit(rewards[:, None])

    def forward(
        self, states: th.Tensor, actions: th.Tensor, next_states: th.Tensor | None = None
    ) -> th.Tensor:
        """Mean reward f of shape (...,), of (s_t, a_t) or, with ``next_state=True``, (s_t, a_t, s_{t+1})
        (``next_states`` is ignored otherwise)."""
        normalized = self.normalized(states, actions, next_states)
        return self.reward_normalizer.inverse(normalized[..., None])[..., 0]

    def normalized(
        self, states: th.Tensor, actions: th.Tensor, next_states: th.Tensor | None = None
    ) -> th.Tensor:
        """The network's output, the mean reward in normalised units, (...,)."""
        x = self.input_normalizer(self.inputs(states, actions, next_states))
        # Cast once to the dtype the layers multiply in (a lower one inside matmul_precision), and back.
        x = x.to(self.net[0].weights()[0].dtype)
        return self.net(x).to(self.reward_normalizer.mean.dtype).squeeze(-1)

    @contextmanager
    def matmul_precision(self, dtype: th.dtype) -> Iterator[None]:
        """Every linear layer multiplies in ``dtype`` for the block (weights cast once); the reward keeps
        the parameters' dtype. For planning only (:mod:`aif_core.precision`)."""
        with cast_layers([m for m in self.net if isinstance(m, CastableLinear)], dtype):
            yield

    def matmul_flops(self, n_rows: int) -> int:
        """Multiply-add FLOPs of one forward pass on ``n_rows`` inputs."""
        return 2 * n_rows * sum(m.in_features * m.out_features for m in self.net if isinstance(m, nn.Linear))
