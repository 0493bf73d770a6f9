"""Deterministic evaluations on an env instance of their own, as the published anchors report returns.

SB3's ``EvalCallback`` convention: every ``eval_every`` env steps the agent's deterministic policy runs
``eval_episodes`` whole episodes on a separate env (not the training env, whose episode and replay
buffer it would disturb); the ``eval`` record holds each episode's return. Each evaluation seeds its env
from the job's seed and the evaluation's index, so an evaluation does not depend on the ones before it
and a resumed job evaluates as an uninterrupted one.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from benchmarks.suites.profiles import TaskSettings
from benchmarks.suites.tasks import TaskSpec, make_env


def make_eval_env(task: TaskSpec, settings: TaskSettings) -> DummyVecEnv:
    """A second instance of the task's env (same wrappers as training's), vectorised for SB3."""
    return DummyVecEnv([lambda: make_env(task, settings)])


def eval_seed(job_seed: int, index: int) -> int:
    """The env seed of evaluation ``index`` (1-based) of the job with seed ``job_seed``."""
    return int(np.random.SeedSequence([job_seed, index]).generate_state(1)[0])


def evaluate(
    model: BaseAlgorithm, env: DummyVecEnv, settings: TaskSettings, job_seed: int, index: int
) -> dict[str, Any]:
    """Run one evaluation; the fields of its ``eval`` record.

    :param model: the learning agent (``predict(obs, deterministic=True)``).
    :param env: its evaluation env (:func:`make_eval_env`).
    :param settings: the task's settings (episodes per evaluation, action repeat).
    :param job_seed: the job's seed.
    :param index: the evaluation's number (1-based).
    :return: ``decisions`` and ``env_steps_after_repeat`` so far, the episodes' returns and
        lengths (decisions), their mean return and the evaluation's wall time.
    """
    start = time.perf_counter()
    env.seed(eval_seed(job_seed, index))
    returns, lengths = evaluate_policy(
        model, env, n_eval_episodes=settings.eval_episodes, deterministic=True, return_episode_rewards=True
    )
    decisions = int(model.num_timesteps)
    return dict(
        eval=index,
        decisions=decisions,
        env_steps_after_repeat=decisions * settings.action_repeat,
        returns=[float(r) for r in returns],
        lengths=[int(n) for n in lengths],
        mean_return=float(np.mean(returns)),
        eval_time=time.perf_counter() - start,
    )
