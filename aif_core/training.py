"""Fitting the ensemble and the reward model to a data set of transitions (thesis eq. 3.21, §3.4.6).

With identity likelihood and recognition maps (fully observed case, §3.4.5) minimising free energy over
parameters is maximum likelihood: Gaussian NLL for the ensemble, each member on its own bootstrap of the
data, and squared error (= NLL of N(f, 1) up to a constant) for the reward model. Schedules:

- ``cold_start=True, holdout_ratio=0``: the thesis' schedule, fresh weights and a fixed number of epochs.
- ``holdout_ratio > 0``: a held-out split is scored after every epoch by the mean's squared error (in
  normalised units, as PETS and MBPO select models) and each member keeps the weights of its best epoch.
  With ``patience`` the fit stops once no member has improved its held-out error by more than
  ``min_improvement`` (relative) for that many epochs, so the number of gradient steps grows with the data
  and with what is left to learn, up to ``n_epochs`` epochs. ``cold_start=False`` continues from the last
  fit's weights (MBPO's practice) instead of the thesis' fresh start.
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
    """Losses of one fit.

    :param train_loss: mean training loss of the last epoch.
    :param holdout_loss: with a holdout, the kept weights' held-out NLL (ensemble) or squared error
        (reward), members averaged; else None.
    :param n_train: training rows.
    :param holdout_mse: with a holdout, the kept weights' held-out squared error of the mean in normalised
        units, averaged over the predicting members (the elites; 1 is the error of predicting the data's
        mean); else None.
    :param n_epochs: epochs run (fewer than asked when patience stopped the fit).
    :param n_steps: gradient steps taken.
    """

    train_loss: float
    holdout_loss: float | None
    n_train: int
    holdout_mse: float | None = None
    n_epochs: int = 0
    n_steps: int = 0


class _Patience:
    """Early stopping on per-member held-out errors (MBPO's rule): an epoch counts as progress when some
    member improves its best error by more than ``min_improvement`` relative; ``patience`` epochs without
    progress stop the fit."""

    def __init__(
        self,
        n_members: int,
        patience: int | None,
        min_improvement: float,
        holdout_ratio: float,
        device: th.device,
    ) -> None:
        if patience is not None and holdout_ratio == 0:
            raise ValueError("patience needs a held-out split: set holdout_ratio > 0")
        if patience is not None and patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {patience}")
        if min_improvement < 0:
            raise ValueError(f"min_improvement must be >= 0, got {min_improvement}")
        self.patience = patience
        self.min_improvement = min_improvement
        self.best = th.full((n_members,), float("inf"), device=device)
        self.stale_epochs = 0

    def update(self, errors: th.Tensor) -> tuple[th.Tensor, bool]:
        """Record an epoch's (E,) errors; return which members improved on their best and whether to stop."""
        better = errors < self.best
        progress = bool((errors < self.best * (1 - self.min_improvement)).any())
        self.best = th.where(better, errors, self.best)
        self.stale_epochs = 0 if progress else self.stale_epochs + 1
        return better, self.patience is not None and self.stale_epochs >= self.patience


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


def reward_loss(
    model: RewardModel,
    states: th.Tensor,
    actions: th.Tensor,
    rewards: th.Tensor,
    next_states: th.Tensor | None = None,
    expectile: float = 0.5,
) -> th.Tensor:
    """Squared error of the reward model on aligned (s_t, a_t[, s_{t+1}]) -> r_t, the NLL of N(f, 1) up to a
    constant.

    Measured in normalised reward units: the same minimiser, on a scale that suits Adam's step size.
    With ``expectile`` tau other than 1/2 the error u = target - prediction is weighted |tau - 1(u < 0)|
    (expectile regression): the minimiser is the tau-expectile of the targets given the inputs, above their
    mean for tau > 1/2. At tau = 1/2 the weight is 1/2 everywhere, the plain squared error.
    """
    targets = model.reward_normalizer(rewards[..., None])[..., 0]
    error = targets - model.normalized(states, actions, next_states)
    if expectile == 0.5:
        return 0.5 * error.square().mean()
    weight = th.where(error < 0, 1.0 - expectile, expectile)
    return (weight * error.square()).mean()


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
    patience: int | None = None,
    min_improvement: float = 0.01,
    make_optimizer: OptimizerFactory | None = None,
) -> FitResult:
    """Train every member on its own bootstrap of (s_t, a_t) -> s_{t+1} by Gaussian NLL.

    :param model: the ensemble, trained in place.
    :param states: (N, S) states s_t.
    :param actions: (N, A) actions a_t, scaled to [-1, 1].
    :param next_states: (N, S) states s_{t+1}.
    :param n_epochs: passes over the data (thesis: 100); the most, with ``patience``.
    :param batch_size: minibatch size per member.
    :param learning_rate: Adam step size (thesis: 1e-3).
    :param weight_decay: Adam's L2 weight decay.
    :param holdout_ratio: share of the data held out to select each member's best epoch; 0 disables it.
    :param cold_start: re-initialise the weights first (thesis §3.4.6); False continues from the last fit.
    :param patience: with a holdout, stop after this many epochs without progress (see :class:`_Patience`);
        None runs ``n_epochs``.
    :param min_improvement: relative improvement of a member's held-out error that counts as progress.
    :param make_optimizer: builds the optimizer from the parameters and ``learning_rate`` in place of
        Adam (a ``weight_decay`` beside it raises ``ValueError``); None: Adam.
    :return: the losses of the fit.
    """
    check_finite("transition data", states, actions, next_states)
    n_members = model.ensemble_size
    stopper = _Patience(n_members, patience, min_improvement, holdout_ratio, states.device)
    if cold_start:
        model.reset_parameters()
    train_idx, hold_idx = split_holdout(states.shape[0], holdout_ratio, states.device)
    model.fit_normalizers(states[train_idx], actions[train_idx], next_states[train_idx])
    targets = model.delta_targets(states, next_states)
    # One bootstrap of the training rows per member: its own particle of p(theta | D).
    boot = bootstrap_indices(train_idx, n_members)
    optimizer = _fit_optimizer(model, learning_rate, weight_decay, make_optimizer)
    best_nll = th.full((n_members,), float("inf"), device=states.device)
    best_state = {k: v.detach().clone() for k, v in model.named_parameters()}
    train_loss, epochs, steps = float("nan"), 0, 0
    for _ in range(n_epochs):
        losses = []
        for batch in _minibatches(boot, batch_size):
            loss, member_loss = ensemble_loss(model, states[batch], actions[batch], targets[batch])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(member_loss.detach().mean())
            steps += 1
        epochs += 1
        train_loss = th.stack(losses).mean().item()
        if len(hold_idx) > 0:
            with th.no_grad():
                hold_s, hold_a = (x[hold_idx].expand(n_members, -1, -1) for x in (states, actions))
                mean, logvar = model(hold_s, hold_a)  # every member, elites or not
                mse = (mean - targets[hold_idx]).square().mean((-2, -1))
                better, stop = stopper.update(mse)
                best_nll = th.where(better, gaussian_nll(mean, logvar, targets[hold_idx]), best_nll)
                for name, param in model.named_parameters():
                    best_state[name][better] = param[better]
            if stop:
                break
    if len(hold_idx) > 0:
        with th.no_grad():
            for name, param in model.named_parameters():
                param.copy_(best_state[name])
        if model.n_members < n_members:
            model.select_elites(stopper.best)
        elites = stopper.best.sort().values[: model.n_members]
        holdout, mse = best_nll.mean().item(), elites.mean().item()
        return FitResult(train_loss, holdout, len(train_idx), mse, epochs, steps)
    return FitResult(train_loss, None, len(train_idx), None, epochs, steps)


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
    patience: int | None = None,
    min_improvement: float = 0.01,
    next_states: th.Tensor | None = None,
    make_optimizer: OptimizerFactory | None = None,
    expectile: float = 0.5,
) -> FitResult:
    """Train the reward model on aligned rows (s_t, a_t[, s_{t+1}]) -> r_t by squared error (NLL of N(f, 1)).

    The losses returned are in normalised reward units (``holdout_mse`` is twice ``holdout_loss``).

    Arguments as for :func:`fit_ensemble`, with ``rewards`` of shape (N,) the reward of step t and
    ``next_states`` (N, S) the states reached, needed by a model with ``next_state=True``, and
    ``expectile`` :func:`reward_loss`'s (1/2: the mean reward; the losses are then twice the weighted error).
    """
    if not 0.0 < expectile < 1.0:
        raise ValueError(f"expectile must be in (0, 1), got {expectile}")
    check_finite("reward data", states, actions, rewards)
    if next_states is not None:
        check_finite("reward data", next_states)
    stopper = _Patience(1, patience, min_improvement, holdout_ratio, states.device)
    if cold_start:
        model.reset_parameters()
    nxt = next_states if model.next_state else None
    train_idx, hold_idx = split_holdout(states.shape[0], holdout_ratio, states.device)
    # Statistics of all rows, held-out ones included: a sparse reward whose few non-zero rows all fall in
    # the held-out split would otherwise leave a constant training target, its std at the normaliser's
    # floor and held-out errors of order 1e10 in normalised units.
    model.fit_normalizers(states, actions, rewards, nxt)

    def loss_of(rows: th.Tensor) -> th.Tensor:
        reached = None if nxt is None else nxt[rows]
        return reward_loss(model, states[rows], actions[rows], rewards[rows], reached, expectile)

    optimizer = _fit_optimizer(model, learning_rate, weight_decay, make_optimizer)
    best_state = None
    train_loss, epochs, steps = float("nan"), 0, 0
    for _ in range(n_epochs):
        losses = []
        for batch in _minibatches(train_idx, batch_size):
            loss = loss_of(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.detach())
            steps += 1
        epochs += 1
        train_loss = th.stack(losses).mean().item()
        if len(hold_idx) > 0:
            with th.no_grad():
                better, stop = stopper.update(loss_of(hold_idx)[None])
            if better.item():
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            if stop:
                break
    if best_state is not None:
        model.load_state_dict(best_state)
        best = stopper.best.item()
        return FitResult(train_loss, best, len(train_idx), 2 * best, epochs, steps)
    return FitResult(train_loss, None, len(train_idx), None, epochs, steps)
