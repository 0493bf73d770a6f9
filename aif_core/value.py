"""A learned value of the imagined state past the planning horizon, in the objective's extrinsic units.

The planner sums the extrinsic value of H imagined steps (the thesis' eq. 3.18 for FEEF); whatever lies
further than H steps away does not enter the score. Where the goal is more decisions away than the
horizon, a plan toward it and a plan that idles score the same, and once the model knows the region the
information gain gives no reason to go there either. :class:`StateValueModel` extends the sum past the
horizon, as CHI's critic does (§6.2.3), but for any objective and without an actor: it regresses the
discounted sum of the *same* per-step extrinsic values, computed from the real rewards of the replay buffer
(:func:`extrinsic_returns`), on the states where those returns started. The planner then adds V(s_H) to
the extrinsic sum; the objective's weights are unchanged.

Targets are Monte Carlo returns of the behaviour that filled the buffer. After a terminal step its value
repeats for ever, v_T / (1 - gamma): a terminal state is absorbing in imagination too (the model keeps
predicting its reward). After a time limit, and after the buffer's newest row, the future is unknown: the
return is bootstrapped with the last fitted value of the state reached (before the first fit, the last
value repeated), as a truncated episode's return must be; a short episode's return is then not mostly
its last reward times 1 / (1 - gamma).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th
from torch import nn

from aif_core.reward import RewardModel
from aif_core.training import FitResult, fit_reward


def extrinsic_returns(
    step_values: th.Tensor, episode_ends: th.Tensor, gamma: float, tails: th.Tensor | None = None
) -> th.Tensor:
    """Discounted returns G_t = v_t + gamma G_{t+1} of per-step values, column by column.

    :param step_values: (T, B) per-step extrinsic values v_t, each column one env's steps in time order.
    :param episode_ends: (T, B) bool, True on the last step of an episode (terminated or truncated). The
        last row ends a column's data whatever it holds.
    :param gamma: discount in [0, 1).
    :param tails: (T, B) the value of what follows each end, G_end = v_end + gamma * tail (read at ends
        only), or None for v_end / (1 - gamma) at every end: the last value repeated for ever, which is
        an absorbing terminal state's.
    :return: (T, B) returns in ``step_values``' dtype.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(
            f"gamma must be in [0, 1): the tail v / (1 - gamma) is infinite otherwise, got {gamma}"
        )
    if step_values.shape != episode_ends.shape or step_values.dim() != 2:
        raise ValueError(
            f"step_values and episode_ends must be (T, B) of one shape, got {tuple(step_values.shape)} and "
            f"{tuple(episode_ends.shape)}"
        )
    if tails is None:
        tails = step_values / (1.0 - gamma)
    elif tails.shape != step_values.shape:
        raise ValueError(f"tails must have the shape {tuple(step_values.shape)}, got {tuple(tails.shape)}")
    returns = th.empty_like(step_values)
    ahead = tails[-1]
    for t in range(step_values.shape[0] - 1, -1, -1):
        ahead = step_values[t] + gamma * th.where(episode_ends[t], tails[t], ahead)
        returns[t] = ahead
    return returns


class StateValueModel(RewardModel):
    """V(s): an MLP of the state alone, regressed by squared error on :func:`extrinsic_returns`.

    It is a :class:`aif_core.RewardModel` without action inputs (the same normalised inputs and target),
    called as ``value(states)`` on (..., S) states, which is the planner's ``terminal_value`` signature.

    :param state_dim: size of the state.
    :param hidden_sizes: hidden widths.
    :param activation: hidden activation class.
    """

    def __init__(
        self, state_dim: int, hidden_sizes: Sequence[int] = (200, 200), activation: type[nn.Module] = nn.ReLU
    ) -> None:
        super().__init__(state_dim, 0, hidden_sizes, activation)

    def forward(self, states: th.Tensor) -> th.Tensor:  # type: ignore[override]
        """The value V(s) of (..., S) states, shape (...,), in the returns' units."""
        return super().forward(states, states[..., :0])

    def fit(self, states: th.Tensor, returns: th.Tensor, **fit_kwargs) -> FitResult:
        """Regress the (N,) ``returns`` on the (N, S) ``states`` (:func:`aif_core.fit_reward`'s keyword
        arguments: ``n_epochs``, ``batch_size``, ``learning_rate``, ``holdout_ratio``, ``cold_start``,
        ``patience``, ``make_optimizer``)."""
        return fit_reward(self, states, states[:, :0], returns, **fit_kwargs)
