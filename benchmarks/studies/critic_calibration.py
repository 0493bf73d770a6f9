"""Whether the critic that CHI's planner adds after the horizon rates states as they turn out:
``python -m benchmarks.studies.critic_calibration CHECKPOINT --task TASK --profile PROFILE``.

CHI scores each candidate with its imagined return plus gamma^H min_i Q_i(s_H, mu(s_H)), SAC's value of the
imagined last state under its actor's mean action (``terminal_value``, §6.2.6). SAC learns that critic
from the planner's transitions, while its own actor hardly ever acts: the actor's actions lie off the
data, where Q-learning extrapolates and the actor's updates seek out its errors (the extrapolation error
of offline RL). This study reads a job's checkpoint and sets the critic's value against the discounted
returns that real episodes gave from the same states:

- **Behaviour**: the buffer's last ``episodes`` episodes (the planner's own): the mean of Q(s, mu(s))
  over their first ``steps`` decisions, and of the discounted return that followed each.
- **Actor alone**: ``episodes`` deterministic episodes of SAC's actor on a fresh env of the task (env seeds
  100 and up): its return, the mean Q(s, mu(s)) and the mean discounted return that followed. A critic
  that rates its actor rightly gives the last two alike.

Only an episode's first ``steps`` decisions are averaged, so that the return that follows a state is not
cut short by the episode's end (the discount of the rest, gamma^(T - steps), is then small).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from aif_core.value import extrinsic_returns
from benchmarks.harness.checkpoints import read_model
from benchmarks.suites.profiles import PROFILES
from benchmarks.suites.tasks import TASKS, make_env

#: Env seeds of the actor's episodes: seeds the benchmark's jobs and evaluations do not use.
FIRST_SEED = 100


def discounted_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = sum_k gamma^k r_{t+k} to the episode's end, for every t: the core's
    :func:`aif_core.value.extrinsic_returns` with nothing after the end.

    :param rewards: one episode's (T,) rewards, in time order.
    :param gamma: the discount, in [0, 1).
    :return: (T,) returns.
    """
    values = th.as_tensor(rewards, dtype=th.float64)[:, None]
    returns = extrinsic_returns(values, th.zeros_like(values, dtype=th.bool), gamma, th.zeros_like(values))
    return returns[:, 0].numpy()


def buffer_episodes(model: BaseAlgorithm) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (observations, rewards) of each whole episode in the replay buffer (env 0), oldest first: the
    rows up to its last episode end, split at every end (``dones``, truncations included).

    :param model: an off-policy SB3 model with its replay buffer (``ValueError`` once it has wrapped).
    """
    buffer = model.replay_buffer
    if buffer.full:
        raise ValueError("the replay buffer has wrapped around: its oldest episodes are cut")
    ends = np.flatnonzero(buffer.dones[: buffer.pos, 0]) + 1
    starts = np.concatenate([[0], ends[:-1]])
    return [(buffer.observations[a:b, 0], buffer.rewards[a:b, 0]) for a, b in zip(starts, ends)]


def _mean_value(model: BaseAlgorithm, observations: np.ndarray) -> float:
    """The mean of min_i Q_i(s, mu(s)) over (N, S) observations."""
    with th.no_grad():
        states = th.as_tensor(observations, dtype=th.float32, device=model.device)
        return float(model.policy.value(states).mean())


def actor_episode(model: BaseAlgorithm, env: gym.Env, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """One episode of SAC's actor alone, acting with its deterministic, squashed mean action.

    :param model: the CHI model whose actor acts.
    :param env: an env of its task.
    :param seed: the env's seed for the episode's reset.
    :return: the episode's (T, S) observations and (T,) rewards.
    """
    obs, _ = env.reset(seed=seed)
    observations, rewards = [], []
    done = False
    while not done:
        observations.append(obs)
        with th.no_grad():
            state = th.as_tensor(obs[None], dtype=th.float32, device=model.device)
            action = model.policy.actor(state, deterministic=True)[0].cpu().numpy()
        obs, reward, terminated, truncated, _ = env.step(model.policy.unscale_action(action))
        rewards.append(reward)
        done = terminated or truncated
    return np.asarray(observations), np.asarray(rewards, dtype=np.float64)


def calibration(
    model: BaseAlgorithm, make: Callable[[], gym.Env], episodes: int = 3, steps: int = 200
) -> dict[str, Any]:
    """Critic against real discounted returns, on the buffer's last episodes and the actor's own.

    :param model: a CHI model (its policy's ``value`` is min_i Q_i(s, mu(s))) with its replay buffer.
    :param make: makes a fresh env of the model's task, for the actor's episodes.
    :param episodes: episodes of each kind.
    :param steps: the first decisions of each episode whose values are averaged.
    :return: ``gamma``, ``steps`` and per kind a list of rows: ``return``, ``value`` (mean Q(s, mu(s))) and
        ``real`` (mean discounted return that followed).
    """
    if not hasattr(model.policy, "value"):
        raise ValueError(f"{type(model).__name__} has no critic value to calibrate: pass a CHI model")
    gamma = float(model.gamma)

    def row(observations: np.ndarray, rewards: np.ndarray, **extra: Any) -> dict[str, Any]:
        head = slice(0, min(steps, len(rewards)))
        out = dict(extra, decisions=len(rewards))
        out["return"] = float(rewards.sum())
        out["value"] = _mean_value(model, observations[head])
        out["real"] = float(discounted_to_go(rewards, gamma)[head].mean())
        return out

    logged = buffer_episodes(model)
    behaviour = [
        row(o, r, episode=len(logged) - episodes + i + 1) for i, (o, r) in enumerate(logged[-episodes:])
    ]
    env = make()
    try:
        actor = [
            row(*actor_episode(model, env, FIRST_SEED + i), seed=FIRST_SEED + i) for i in range(episodes)
        ]
    finally:
        env.close()
    return dict(gamma=gamma, steps=steps, behaviour=behaviour, actor=actor)


def markdown(result: dict[str, Any], source: str) -> str:
    """The calibration as a markdown table.

    :param result: :func:`calibration`'s result.
    :param source: what was calibrated, for the title (task, profile, checkpoint).
    """
    lines = [
        f"# Critic calibration: {source}",
        "",
        f"Mean over each episode's first {result['steps']} decisions of SAC's value Q(s, mu(s)) and of the "
        f"discounted return (gamma {result['gamma']}) that followed in the episode.",
        "",
        "| episodes of | episode / env seed | decisions | return | Q(s, mu(s)) | real discounted return |",
        "|---|---|---|---|---|---|",
    ]
    for kind, key, label in (
        ("behaviour", "episode", "the planner (buffer)"),
        ("actor", "seed", "SAC's actor"),
    ):
        for r in result[kind]:
            lines.append(
                f"| {label} | {r[key]} | {r['decisions']} | {r['return']:.1f} | {r['value']:.1f} | "
                f"{r['real']:.1f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", type=Path, help="a CHI job's seed<k>.jsonl.ckpt (one you wrote)")
    parser.add_argument("--task", required=True, choices=sorted(TASKS))
    parser.add_argument("--profile", required=True, choices=sorted(PROFILES))
    parser.add_argument("--suite", default=None, help="the suite whose task settings the job ran with")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--out", type=Path, default=None, help="write <out>.md and <out>.json")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    settings = PROFILES[args.profile].settings(args.task, args.suite)
    result = calibration(
        read_model(args.checkpoint),
        lambda: make_env(TASKS[args.task], settings),
        args.episodes,
        args.steps,
    )
    text = markdown(result, f"{args.task}, profile {args.profile}, {args.checkpoint.name}")
    print(text)
    if args.out is not None:
        args.out.with_suffix(".md").write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
