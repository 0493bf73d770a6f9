"""DiscreteAIF against SB3's DQN and PPO (their defaults) on gymnasium toy-text tasks at equal env steps.

Part of the ``ch4`` suite: an example of the discrete agent on standard envs, not a thesis claim. Every
algorithm learns for the same number of env steps per seed; the table reports the mean return of all its
training episodes and of 20 deterministic evaluation episodes afterwards (DiscreteAIF carries its beliefs
through ``predict``'s state). DiscreteAIF runs with its defaults (EFE, xi = 1, flat priors of 1, delta 1,
preferences learned from rewards) and the policy length of each task; nothing was tuned.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.monitor import Monitor

from sb3_aif import DiscreteAIF

#: task -> (gymnasium id, make kwargs, DiscreteAIF policy_len, env steps of the cpu profile). Taxi gets
#: fewer steps because DiscreteAIF's dense 6 x 500 x 500 model costs ~15 ms per step here.
TASKS: dict[str, tuple[str, dict[str, Any], int, int]] = {
    "frozenlake8x8": ("FrozenLake-v1", {"map_name": "8x8"}, 3, 20_000),
    "taxi": ("Taxi-v4", {}, 1, 10_000),
}
ALGORITHMS = ("discrete_aif", "dqn", "ppo")


def _build(algorithm: str, env: gym.Env, policy_len: int, seed: int) -> Any:
    if algorithm == "discrete_aif":
        return DiscreteAIF(env, policy_len=policy_len, seed=seed)
    return {"dqn": DQN, "ppo": PPO}[algorithm]("MlpPolicy", env, seed=seed, device="cpu")


def evaluate(model: Any, env: gym.Env, episodes: int, seed: int) -> float:
    """Mean return of deterministic episodes (the policy's beliefs carried through ``state``)."""
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        state, done, total = None, False, 0.0
        while not done:
            action, state = model.predict(obs, state=state, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(int(action))
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def run_one(task: str, algorithm: str, seed: int, steps: int, eval_episodes: int) -> dict[str, Any]:
    """Learn ``steps`` env steps, then evaluate; returns the record of one run."""
    env_id, kwargs, policy_len, _ = TASKS[task]
    env = Monitor(gym.make(env_id, **kwargs))
    model = _build(algorithm, env, policy_len, seed)
    start = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - start
    train = env.get_episode_rewards()
    return dict(
        task=task, algorithm=algorithm, seed=seed, steps=steps, learn_seconds=seconds,
        train_episodes=len(train), train_return=float(np.mean(train)) if train else float("nan"),
        eval_return=evaluate(model, gym.make(env_id, **kwargs), eval_episodes, 10_000 + seed),
    )  # fmt: skip


def run_toy_text(
    out: Path,
    seeds: tuple[int, ...],
    steps: int | None = None,
    tasks: tuple[str, ...] = tuple(TASKS),
    eval_episodes: int = 20,
) -> list[dict]:
    """Every task x algorithm x seed; each task into ``<out>/toy_text-<task>.json``.

    :param out: the results folder.
    :param seeds: seeds of every (task, algorithm).
    :param steps: env steps of every run, or None for each task's own (:data:`TASKS`).
    :param tasks: tasks to run.
    :param eval_episodes: deterministic evaluation episodes after learning.
    """
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for task in tasks:
        mine = []
        for algorithm in ALGORITHMS:
            for seed in seeds:
                mine.append(run_one(task, algorithm, seed, steps or TASKS[task][3], eval_episodes))
                print(json.dumps(mine[-1]), flush=True)
        (out / f"toy_text-{task}.json").write_text(json.dumps(mine, indent=1) + "\n")
        records += mine
    return records


def load(out: Path) -> list[dict]:
    """Every record under ``out``."""
    return [r for path in sorted(out.glob("toy_text-*.json")) for r in json.loads(path.read_text())]


def _pm(records: list[dict], key: str) -> str:
    v = np.array([r[key] for r in records])
    return f"{v.mean():.3f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.3f}"


def markdown(records: list[dict]) -> str:
    """The comparison table: mean ± std over seeds."""
    lines = [
        "| task | algorithm | env steps | seeds | train return | eval return (20 episodes) | learn s |",
        "|---|---|---|---|---|---|---|",
    ]
    for task in TASKS:
        for algorithm in ALGORITHMS:
            rs = [r for r in records if r["task"] == task and r["algorithm"] == algorithm]
            if not rs:
                continue

            lines.append(
                f"| {task} | {algorithm} | {rs[0]['steps']} | {len(rs)} | {_pm(rs, 'train_return')} | "
                f"{_pm(rs, 'eval_return')} | {np.mean([r['learn_seconds'] for r in rs]):.0f} |"
            )
    return "\n".join(lines) + "\n"
