"""Data and rank statistics shared by the studies: random-action episodes, and rank correlation and the
probability of superiority of two samples."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th


def random_transitions(env: Any, n_episodes: int, seed: int) -> list[tuple[th.Tensor, th.Tensor, th.Tensor]]:
    """(s_t, a_t, s_{t+1}) of each of ``n_episodes`` episodes of uniform actions, the actions scaled to
    [-1, 1] as the agents' replay buffers store them; episode k resets the env with ``seed + k``."""
    env.action_space.seed(seed)
    low, high = env.action_space.low, env.action_space.high
    episodes = []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        done = False
        while not done:
            action = env.action_space.sample()
            next_obs, _, terminated, truncated, _ = env.step(action)
            rows.append((obs, 2 * (action - low) / (high - low) - 1, next_obs))
            obs, done = next_obs, terminated or truncated
        episodes.append(tuple(th.as_tensor(np.stack(x), dtype=th.float32) for x in zip(*rows, strict=True)))
    return episodes


def _ranks(x: th.Tensor) -> th.Tensor:
    """Ranks 0..N-1 of an (N,) sample, ties broken by order."""
    return x.argsort().argsort().double()


def rank_correlation(x: th.Tensor, y: th.Tensor) -> float:
    """Spearman's rank correlation of two (N,) samples (ties broken by order)."""
    rx, ry = _ranks(x), _ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    return float((rx * ry).sum() / (rx.square().sum() * ry.square().sum()).sqrt())


def superiority(x: th.Tensor, y: th.Tensor) -> float:
    """P(X > Y) + P(X = Y) / 2 for independent draws of the (N,) and (M,) samples (the Mann-Whitney AUC),
    counted over all N x M pairs."""
    if x.numel() == 0 or y.numel() == 0:
        return float("nan")
    diff = x.double()[:, None] - y.double()[None, :]
    return float(((diff > 0).double() + 0.5 * (diff == 0).double()).mean())
