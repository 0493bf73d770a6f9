"""Fitting the ensemble and the reward model to a data set of transitions (thesis eq. 3.21, §3.4.6).

With identity likelihood and recognition maps (fully observed case, §3.4.5) minimising free energy over
parameters is maximum likelihood: Gaussian NLL for the ensemble, each member on its own bootstrap of the
data, and squared error (= NLL of N(f, 1) up to a constant) for the reward model. Two schedules:

- ``cold_start=True, holdout_ratio=0``: the thesis' schedule, fresh weights and a fixed number of epochs.
- ``holdout_ratio > 0``: a held-out split is scored after every epoch and each member keeps the weights of
  its best epoch (PETS' validation), with or without a cold start.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch as th

from aif_core.ensemble import GaussianEnsemble
from aif_core.reward import RewardModel

#: Weight of PETS' log-variance bound penalty; small, so it only keeps the bounds from drifting.
LOGVAR_BOUND_WEIGHT = 0.01

#: Builds a fit's optimizer from the model's parameters and the learning rate, e.g. SB3's
#: ``optimizer_class(params, lr=lr, **optimizer_kwargs)``.
OptimizerFactory = Callable[[Iterator[th.nn.Parameter], float], th.optim.Optimizer]


@dataclass
class FitResult:
    """Losses of one fit: mean training loss of the last epoch and, with a holdout, the best holdout loss."""

    train_loss: float
    holdout_loss: float | None
    n_train: int


def check_finite(name: str, *tensors: th.Tensor) -> None:
    """Raise ``ValueError`` naming the data when any tensor holds NaN or inf."""
    for t in tensors:
        if not th.isfinite(t).all():
            raise ValueError(f"{name} contains NaN or inf values; refusing to fit a model on them")


def split_holdout(n: int, holdout_ratio: float, device: th.device) -> tuple[th.Tensor, th.Tensor]:
    """A random permutation of ``range(n)`` cut into training and held-out indices."""
    if not 0.0 <= holdout_ratio < 1.0:
        raise ValueError(f"holdout_ratio must be in [0, 1), got {holdout_ratio}")
    perm = th.randperm(n, device=device)
    n_hold = int(round(n * holdout_ratio)) if n > 1 else 0
    return perm[n_hold:], perm[:n_hold]


def _fit_optimizer(
    model: th.nn.Module, learning_rate: float, weight_decay: float, make_optimizer: OptimizerFactory | None
) -> th.optim.Optimizer:
    """Adam with ``weight_decay`` (the thesis' optimiser), or ``make_optimizer(parameters, learning_rate)``.

    A factory configures its own weight decay; a ``weight_decay`` beside it raises ``ValueError`` rather
    than being dropped.
    """
    if make_optimizer is None:
        return th.optim.Adam(model.parameters(), lr=learning_rate, weight_decay=weight_decay)
    if weight_decay != 0.0:
        raise ValueError(
            f"weight_decay={weight_decay} applies to the default Adam; with make_optimizer, give the "
            "weight decay to the optimizer it builds"
        )
    return make_optimizer(model.parameters(), learning_rate)


def _minibatches(index: th.Tensor, batch_size: int) -> Iterator[th.Tensor]:
    """Shuffle the last dimension of ``index`` (rows shuffled independently) and cut it into batches."""
    order = th.argsort(th.rand(index.shape, device=index.device), dim=-1)
    index = index.gather(-1, order)
    for start in range(0, index.shape[-1], batch_size):
        yield index[..., start : start + batch_size]


def gaussian_nll(mean: th.Tensor, logvar: th.Tensor, target: th.Tensor) -> th.Tensor:
    """Gaussian negative log-likelihood without the constant, averaged over the last two dims -> (E,)."""
    return 0.5 * ((target - mean).square() * (-logvar).exp() + logvar).mean((-2, -1))


def bootstrap_indices(index: th.Tensor, n_members: int, generator: th.Generator | None = None) -> th.Tensor:
    """Each member's bootstrap of the rows ``index`` (N,): resampled with replacement -> (E, N).

    Every member trains on its own resample, so the members are particles of p(theta | D) (§3.4.5).
    """
    draw = th.randint(len(index), (n_members, len(index)), device=index.device, generator=generator)
    return index[draw]


def ensemble_loss(
    model: GaussianEnsemble,
    states: th.Tensor,
    actions: th.Tensor,
    targets: th.Tensor,
    bound_weight: float = LOGVAR_BOUND_WEIGHT,
) -> tuple[th.Tensor, th.Tensor]:
    """Training loss of one minibatch: the members' summed Gaussian NLL plus the log-variance bound penalty.

    :param model: the ensemble.
    :param states: (E, B, S) one batch per member (e.g. rows of :func:`bootstrap_indices`), or (B, S).
    :param actions: (E, B, A) or (B, A), matching ``states``, scaled to [-1, 1].
    :param targets: normalised deltas (see :meth:`GaussianEnsemble.delta_targets`), shaped as ``states``.
    :param bound_weight: weight of PETS' log-variance bound penalty.
    :return: the scalar loss and the per-member NLL (E,).
    """
    mean, logvar = model(states, actions)
    member_loss = gaussian_nll(mean, logvar, targets)
    return member_loss.sum() + bound_weight * model.bound_penalty(), member_loss


def reward_loss(model: RewardModel, states: th.Tensor, actions: th.Tensor, rewards: th.Tensor) -> th.Tensor:
    """Squared error of the reward model on aligned (s_t, a_t) -> r_t, the NLL of N(f, 1) up to a constant.

    Measured in normalised reward units: the same minimiser, on a scale that suits Adam's step size.
    """
    targets = model.reward_normalizer(rewards[..., None])[..., 0]
    return 0.5 * (model.normalized(states, actions) - targets).square().mean()


def fit_ensemble(
    model: GaussianEnsemble,
    states: th.Tensor,
    actions: th.Tensor,
    next_states: th.Tensor,
    n_epochs: int = 100,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    weight_decay: float = 0.0,
    holdout_ratio: float = 0.0,
    cold_start: bool = True,
    make_optimizer: OptimizerFactory | None = None,
) -> FitResult:
    """Train every member on its own bootstrap of (s_t, a_t) -> s_{t+1} by Gaussian NLL.

    :param model: the ensemble, trained in place.
    :param states: (N, S) states s_t.
    :param actions: (N, A) actions a_t, scaled to [-1, 1].
    :param next_states: (N, S) states s_{t+1}.
    :param n_epochs: passes over the data (thesis: 100).
    :param batch_size: minibatch size per member.
    :param learning_rate: Adam step size (thesis: 1e-3).
    :param weight_decay: Adam weight decay.
    :param holdout_ratio: share of the data held out to select each member's best epoch; 0 disables it.
    :param cold_start: re-initialise the weights first (thesis §3.4.6).
    :param make_optimizer: builds the optimizer from the parameters and ``learning_rate`` in place of
        Adam (a ``weight_decay`` beside it raises ``ValueError``); None: Adam.
    :return: the losses of the fit.
    """
    check_finite("transition data", states, actions, next_states)
    if cold_start:
        model.reset_parameters()
    train_idx, hold_idx = split_holdout(states.shape[0], holdout_ratio, states.device)
    model.fit_normalizers(states[train_idx], actions[train_idx], next_states[train_idx])
    targets = model.delta_targets(states, next_states)
    n_members = model.ensemble_size
    # One bootstrap of the training rows per member: its own particle of p(theta | D).
    boot = bootstrap_indices(train_idx, n_members)
    optimizer = _fit_optimizer(model, learning_rate, weight_decay, make_optimizer)
    best_loss = th.full((n_members,), float("inf"), device=states.device)
    best_state = {k: v.detach().clone() for k, v in model.named_parameters()}
    train_loss = float("nan")
    for _ in range(n_epochs):
        losses = []
        for batch in _minibatches(boot, batch_size):
            loss, member_loss = ensemble_loss(model, states[batch], actions[batch], targets[batch])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(member_loss.detach().mean())
        train_loss = th.stack(losses).mean().item()
        if len(hold_idx) > 0:
            with th.no_grad():
                mean, logvar = model(states[hold_idx], actions[hold_idx])
                hold = gaussian_nll(mean, logvar, targets[hold_idx])
                better = hold < best_loss
                best_loss = th.where(better, hold, best_loss)
                for name, param in model.named_parameters():
                    best_state[name][better] = param[better]
    if len(hold_idx) > 0:
        with th.no_grad():
            for name, param in model.named_parameters():
                param.copy_(best_state[name])
        return FitResult(train_loss, best_loss.mean().item(), len(train_idx))
    return FitResult(train_loss, None, len(train_idx))


def fit_reward(
    model: RewardModel,
    states: th.Tensor,
    actions: th.Tensor,
    rewards: th.Tensor,
    n_epochs: int = 100,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    weight_decay: float = 0.0,
    holdout_ratio: float = 0.0,
    cold_start: bool = True,
    make_optimizer: OptimizerFactory | None = None,
) -> FitResult:
    """Train the reward model on aligned (s_t, a_t) -> r_t by squared error (NLL of N(f, 1)).

    The losses returned are in normalised reward units.

    Arguments as for :func:`fit_ensemble`, with ``rewards`` of shape (N,) the reward of step t.
    """
    check_finite("reward data", states, actions, rewards)
    if cold_start:
        model.reset_parameters()
    train_idx, hold_idx = split_holdout(states.shape[0], holdout_ratio, states.device)
    model.fit_normalizers(states[train_idx], actions[train_idx], rewards[train_idx])
    optimizer = _fit_optimizer(model, learning_rate, weight_decay, make_optimizer)
    best_loss, best_state = float("inf"), None
    train_loss = float("nan")
    for _ in range(n_epochs):
        losses = []
        for batch in _minibatches(train_idx, batch_size):
            loss = reward_loss(model, states[batch], actions[batch], rewards[batch])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.detach())
        train_loss = th.stack(losses).mean().item()
        if len(hold_idx) > 0:
            with th.no_grad():
                hold = reward_loss(model, states[hold_idx], actions[hold_idx], rewards[hold_idx])
            if hold.item() < best_loss:
                best_loss = hold.item()
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if best_state is not None:
        model.load_state_dict(best_state)
        return FitResult(train_loss, best_loss, len(train_idx))
    return FitResult(train_loss, None, len(train_idx))
