"""Learning the generative model from SB3's replay buffer (thesis §3.4.6), shared by AIF and CHI."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecNormalize

from aif_core import GaussianEnsemble, Objective, RewardModel, check_finite, fit_ensemble, fit_reward
from aif_core.training import OptimizerFactory
from aif_core.value import StateValueModel, extrinsic_returns


def check_step(
    step: int,
    n_envs: int,
    observation: np.ndarray,
    reward: np.ndarray | None = None,
    infos: Sequence[dict[str, Any]] = (),
    source: str = "",
) -> None:
    """Raise ``ValueError`` naming the env and the step when an env returned NaN or inf.

    :param step: the step, for the message.
    :param n_envs: number of envs (rows of ``observation`` and ``reward``).
    :param observation: the observations returned by ``step`` or ``reset``.
    :param reward: the rewards, or None (after a reset).
    :param infos: the step's infos: the last observation of an ended episode, which SB3 moves to
        ``infos[i]["terminal_observation"]`` (``observation`` then holds the next episode's first), is
        checked as that env's observation.
    :param source: appended to the message, e.g. where the observation came from.
    """

    def non_finite(value: Any) -> np.ndarray:
        return ~np.isfinite(np.asarray(value, dtype=np.float64)).reshape(n_envs, -1).all(-1)

    bad_obs = non_finite(observation)
    for i, info in enumerate(infos):
        if "terminal_observation" in info:
            bad_obs[i] |= not np.isfinite(np.asarray(info["terminal_observation"], dtype=np.float64)).all()
    checks = [("observation", bad_obs)] + ([] if reward is None else [("reward", non_finite(reward))])
    for name, bad in checks:
        if bad.any():
            envs = np.flatnonzero(bad).tolist()
            raise ValueError(f"non-finite {name} from env index {envs} at step {step}{source}")


def replay_transitions(
    buffer: ReplayBuffer,
    device: th.device,
    vec_normalize: VecNormalize | None = None,
    recent: int | None = None,
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """All stored one-step (s_t, a_t, s_{t+1}, r_t), aligned row by row, as float tensors on ``device``.

    Observations and rewards are in the scale the policy sees (VecNormalize's, when the env has one).
    Actions are the buffer's, scaled to [-1, 1]. With ``recent``, only each env's ``recent`` newest steps.
    """
    n = buffer.buffer_size if buffer.full else buffer.pos
    obs = buffer.observations[:n]
    valid = np.ones(obs.shape[:2], dtype=bool)
    if recent is not None:
        age = (buffer.pos - 1 - np.arange(n)) % buffer.buffer_size  # 0: the newest row
        valid &= (age < recent)[:, None]
    if buffer.optimize_memory_usage:
        # The next state is the next row's state; at an episode end that row holds the reset state, and in
        # a full buffer row ``pos`` lost its state to the newest row's next state.
        next_obs = buffer.observations[(np.arange(n) + 1) % buffer.buffer_size]
        valid &= buffer.dones[:n] == 0
        if buffer.full:
            valid[buffer.pos] = False
    else:
        next_obs = buffer.next_observations[:n]
    rewards = buffer.rewards[:n]
    if vec_normalize is not None:
        obs = vec_normalize.normalize_obs(obs)
        next_obs = vec_normalize.normalize_obs(next_obs)
        rewards = vec_normalize.normalize_reward(rewards)

    def rows(array: np.ndarray) -> th.Tensor:
        return th.as_tensor(np.asarray(array)[valid], dtype=th.float32, device=device)

    return rows(obs), rows(buffer.actions[:n]), rows(next_obs), rows(rewards)


def replay_returns(
    buffer: ReplayBuffer,
    objective: Objective,
    gamma: float,
    device: th.device,
    vec_normalize: VecNormalize | None = None,
    value: StateValueModel | None = None,
) -> tuple[th.Tensor, th.Tensor]:
    """Every stored state s_t with the discounted return of the objective's extrinsic values from it
    (:func:`aif_core.value.extrinsic_returns`): the targets of a :class:`aif_core.value.StateValueModel`.

    The buffer is read in time order per env (oldest row first when it has wrapped). The rewards are the
    buffer's, in the scale the policy sees, turned into per-step values by
    :meth:`aif_core.Objective.extrinsic_value`, the planner's conversion of an imagined reward. A terminal
    step's value repeats for ever (an absorbing state). After a time limit (SB3's ``timeouts``) and after
    each env's newest row the return is bootstrapped with ``value`` of the state reached, when a fitted
    value is given; else, and where the buffer keeps no next states (``optimize_memory_usage``, which also
    keeps no timeouts), the last value repeats there too.

    :return: (N, S) float32 states and (N,) float32 returns on ``device``.
    """
    n = buffer.buffer_size if buffer.full else buffer.pos
    order = (np.arange(n) + buffer.pos) % buffer.buffer_size if buffer.full else np.arange(n)
    obs, rewards = buffer.observations[order], buffer.rewards[order]
    if vec_normalize is not None:
        obs, rewards = vec_normalize.normalize_obs(obs), vec_normalize.normalize_reward(rewards)
    values = objective.extrinsic_value(th.as_tensor(np.asarray(rewards), device=device))
    dones = buffer.dones[order] > 0
    tails = values / (1.0 - gamma)
    if value is not None and not buffer.optimize_memory_usage:
        unfinished = (dones & (buffer.timeouts[order] > 0)) | (np.arange(n) == n - 1)[:, None]
        reached = buffer.next_observations[order][unfinished]
        if vec_normalize is not None:
            reached = vec_normalize.normalize_obs(reached)
        with th.no_grad():
            bootstrap = value(th.as_tensor(np.asarray(reached), dtype=th.float32, device=device))
        tails[th.as_tensor(unfinished, device=device)] = bootstrap.to(tails.dtype)
    returns = extrinsic_returns(values, th.as_tensor(dones, device=device), gamma, tails)
    states = th.as_tensor(np.asarray(obs), dtype=th.float32, device=device).flatten(0, 1)
    return states, returns.flatten().float()


def fit_models(
    ensemble: GaussianEnsemble,
    reward_model: RewardModel | None,
    transitions: tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor],
    logger: Logger,
    n_epochs: int,
    batch_size: int,
    learning_rate: float,
    holdout_ratio: float,
    cold_start: bool,
    patience: int | None = None,
    make_optimizer: OptimizerFactory | None = None,
    reward_transitions: tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor] | None = None,
) -> None:
    """Fit the ensemble (and the reward model, unless a known reward replaces it) and log the losses.

    :param ensemble: the transition model, fitted in place.
    :param reward_model: the learned reward model, or None when a reward function is given.
    :param transitions: (s_t, a_t, s_{t+1}, r_t) from :func:`replay_transitions`.
    :param logger: SB3 logger receiving ``train/model_nll``, ``train/model_holdout_mse``,
        ``train/reward_loss``, ``train/reward_holdout_mse``, ``train/model_epochs`` and friends.
    :param n_epochs: epochs per fit (the most, with ``patience``).
    :param batch_size: minibatch size.
    :param learning_rate: the optimizer's step size.
    :param holdout_ratio: held-out share for best-epoch selection (0: none).
    :param cold_start: re-initialise before fitting.
    :param patience: epochs without held-out progress that end a fit (needs ``holdout_ratio > 0``), or None.
    :param make_optimizer: builds each fit's optimizer from the parameters and the learning rate (the
        policy's ``optimizer_class`` and ``optimizer_kwargs``); None: Adam.
    :param reward_transitions: the rows the reward model is fitted on, in the same form, or None: the
        ensemble's ``transitions``.
    """
    start = time.perf_counter()
    states, actions, next_states, rewards = transitions
    check_finite("replay buffer", states, actions, next_states, rewards)
    fit = dict(n_epochs=n_epochs, batch_size=batch_size, learning_rate=learning_rate)
    fit.update(holdout_ratio=holdout_ratio, cold_start=cold_start, patience=patience)
    fit.update(make_optimizer=make_optimizer)
    dynamics = fit_ensemble(ensemble, states, actions, next_states, **fit)
    logger.record("train/model_nll", dynamics.train_loss)
    logger.record("train/model_epochs", dynamics.n_epochs)
    logger.record("train/model_grad_steps", dynamics.n_steps)
    if dynamics.holdout_loss is not None:
        logger.record("train/model_holdout_nll", dynamics.holdout_loss)
        logger.record("train/model_holdout_mse", dynamics.holdout_mse)
    if reward_model is not None:
        if reward_transitions is not None:
            states, actions, next_states, rewards = reward_transitions
            check_finite("replay buffer", states, actions, next_states, rewards)
        reward = fit_reward(reward_model, states, actions, rewards, next_states=next_states, **fit)
        logger.record("train/reward_loss", reward.train_loss)
        if reward.holdout_mse is not None:
            logger.record("train/reward_holdout_mse", reward.holdout_mse)
    logger.record("train/n_transitions", states.shape[0])
    logger.record("train/model_fit_s", time.perf_counter() - start)
