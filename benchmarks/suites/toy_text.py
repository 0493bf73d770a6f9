"""DiscreteAIF against SB3's DQN and PPO (their defaults) on gymnasium toy-text tasks at equal env steps.

Part of the ``ch4`` suite: an example of the discrete agent on standard envs, not a thesis claim. Every
algorithm learns for the same number of env steps per seed, with its defaults (DiscreteAIF: the recursive
planner, nothing set per task). Every ``steps / CHECKPOINTS`` env steps the learner is paused for
deterministic evaluation episodes on a separate env (DiscreteAIF carries its beliefs through ``predict``'s
state); the learning curve is their mean return, the threshold step the first checkpoint whose mean
reaches the task's threshold. Time per env step is learning time without the evaluations. The optimal
policy's expected return comes from value iteration on the env's own transition table, over the start
distribution; the mean over a finite set of evaluation starts can lie a little above it.
"""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor

from benchmarks.harness.machine import commit_info, describe_commit, describe_machine, machine_info
from sb3_aif import DiscreteAIF

#: task -> (gymnasium id, make kwargs, env steps of every run, threshold on the mean evaluation return).
#: FrozenLake's 0.5 is a success rate, about four fifths of the best any policy reaches in the slippery 8x8
#: lake's 100-step episodes (0.64, :func:`optimal_return`); Taxi's 0 is a positive-return delivery;
#: CliffWalking's -13 is the optimal return, and its episodes, which have no time limit of their own, end
#: after 200 steps (as Taxi's).
TASKS: dict[str, tuple[str, dict[str, Any], int, float]] = {
    "frozenlake8x8": ("FrozenLake-v1", {"map_name": "8x8"}, 20_000, 0.5),
    "taxi": ("Taxi-v4", {}, 10_000, 0.0),
    "cliffwalking": ("CliffWalking-v1", {"max_episode_steps": 200}, 2_000, -13.0),
}
ALGORITHMS = ("discrete_aif", "dqn", "ppo")
#: Evaluations per run (the learning curve's points after the start).
CHECKPOINTS = 10


def _build(algorithm: str, env: gym.Env, seed: int) -> Any:
    if algorithm == "discrete_aif":
        return DiscreteAIF(env, seed=seed)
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


@functools.cache
def optimal_return(task: str) -> float:
    """The best expected return of an episode of ``task``: finite-horizon value iteration on the env's own
    transition table ``P`` over its time limit, from its initial state distribution (a reference for the
    table, which no agent is given)."""
    env_id, kwargs, _, _ = TASKS[task]
    env = gym.make(env_id, **kwargs)
    table, limit = env.unwrapped.P, env.spec.max_episode_steps
    value = np.zeros(len(table))
    for _ in range(limit):
        value = np.array(
            [
                max(sum(p * (r + (0.0 if done else value[s2])) for p, s2, r, done in outcomes)
                    for outcomes in table[s].values())
                for s in range(len(table))
            ]
        )  # fmt: skip
    return float(env.unwrapped.initial_state_distrib @ value)


class _Curve(BaseCallback):
    """Evaluates every ``every`` env steps, times the evaluations, stops learning after ``steps``."""

    def __init__(self, make: Any, every: int, steps: int, episodes: int, seed: int) -> None:
        super().__init__()
        self.make, self.every, self.steps, self.episodes, self.seed = make, every, steps, episodes, seed
        self.points: list[list[float]] = []  # [env steps, mean return], as the JSON record loads them
        self.eval_seconds = 0.0

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            start = time.perf_counter()
            self.points.append(
                [self.num_timesteps, evaluate(self.model, self.make(), self.episodes, self.seed)]
            )
            self.eval_seconds += time.perf_counter() - start
        return self.num_timesteps < self.steps


def run_one(task: str, algorithm: str, seed: int, steps: int, eval_episodes: int) -> dict[str, Any]:
    """Learn ``steps`` env steps with evaluations at :data:`CHECKPOINTS` points; the record of one run."""
    env_id, kwargs, _, threshold = TASKS[task]

    def make() -> gym.Env:
        return gym.make(env_id, **kwargs)

    env = Monitor(make())
    model = _build(algorithm, env, seed)
    curve = _Curve(make, max(steps // CHECKPOINTS, 1), steps, eval_episodes, 10_000 + seed)
    start = time.perf_counter()
    model.learn(steps + 1, callback=curve)  # the callback stops at ``steps`` (PPO would finish a rollout)
    seconds = time.perf_counter() - start - curve.eval_seconds
    train = env.get_episode_rewards()
    reached = [s for s, r in curve.points if r >= threshold]
    return dict(
        task=task, algorithm=algorithm, seed=seed, steps=int(model.num_timesteps), learn_seconds=seconds,
        ms_per_step=1e3 * seconds / model.num_timesteps, train_episodes=len(train),
        train_return=float(np.mean(train)) if train else None, curve=curve.points,
        eval_return=curve.points[-1][1], eval_episodes=eval_episodes, threshold=threshold,
        threshold_step=reached[0] if reached else None,
        commit=commit_info(), machine=machine_info(),
    )  # fmt: skip


def run_toy_text(
    out: Path,
    seeds: tuple[int, ...],
    steps: int | None = None,
    tasks: tuple[str, ...] = tuple(TASKS),
    eval_episodes: int = 100,
) -> list[dict]:
    """Every task x algorithm x seed; each task into ``<out>/toy_text-<task>.json`` (a finished
    (algorithm, seed) already there is kept, so an interrupted run resumes).

    :param out: the results folder.
    :param seeds: seeds of every (task, algorithm).
    :param steps: env steps of every run, or None for each task's own (:data:`TASKS`).
    :param tasks: tasks to run.
    :param eval_episodes: deterministic evaluation episodes at each checkpoint.
    """
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for task in tasks:
        path = out / f"toy_text-{task}.json"
        n_steps = steps or TASKS[task][2]
        done = json.loads(path.read_text()) if path.exists() else []
        mine = []
        for algorithm in ALGORITHMS:
            for seed in seeds:
                key = (algorithm, seed, n_steps, eval_episodes)
                old = [
                    r for r in done if (r["algorithm"], r["seed"], r["steps"], r.get("eval_episodes")) == key
                ]
                mine.append(old[0] if old else run_one(task, algorithm, seed, n_steps, eval_episodes))
                print(json.dumps({k: v for k, v in mine[-1].items() if k != "curve"}), flush=True)
                path.write_text(json.dumps(mine, indent=1) + "\n")
        records += mine
    return records


def load(out: Path) -> list[dict]:
    """Every record under ``out``."""
    return [r for path in sorted(out.glob("toy_text-*.json")) for r in json.loads(path.read_text())]


def _pm(values: list[float | None]) -> str:
    v = np.array([x for x in values if x is not None], dtype=float)
    if not len(v):
        return "no episode ended"
    return f"{v.mean():.2f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.2f}"


def _threshold_steps(rs: list[dict]) -> str:
    reached = [r["threshold_step"] for r in rs if r["threshold_step"] is not None]
    if not reached:
        return "never"
    return f"{len(reached)}/{len(rs)} seeds, median {int(np.median(reached))}"


def markdown(records: list[dict], figure: str | None = None) -> str:
    """The comparison table (mean ± std over seeds) and, if given, the learning curves' figure."""
    lines = [
        "| task | algorithm | env steps | seeds | final eval return | optimal policy's expected return | "
        "train return | threshold | env steps to threshold | ms per env step |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task in TASKS:
        for algorithm in ALGORITHMS:
            rs = [r for r in records if r["task"] == task and r["algorithm"] == algorithm]
            if not rs:
                continue
            final, train = _pm([r["eval_return"] for r in rs]), _pm([r["train_return"] for r in rs])
            lines.append(
                f"| {task} | {algorithm} | {rs[0]['steps']} | {len(rs)} | {final} | "
                f"{optimal_return(task):.2f} | {train} | {rs[0]['threshold']:g} | {_threshold_steps(rs)} | "
                f"{np.mean([r['ms_per_step'] for r in rs]):.2f} |"
            )
    if figure:
        lines += ["", f"![learning curves]({figure})"]
    return "\n".join(lines) + "\n"


def plot(records: list[dict], path: Path) -> None:
    """Learning curves: mean evaluation return against env steps (± std over seeds), one panel per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in TASKS if any(r["task"] == t for r in records)]
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for algorithm in ALGORITHMS:
            rs = [r for r in records if r["task"] == task and r["algorithm"] == algorithm]
            if not rs:
                continue
            x = np.array([s for s, _ in rs[0]["curve"]])
            y = np.array([[v for _, v in r["curve"]] for r in rs])
            ax.plot(x, y.mean(0), marker="o", markersize=3, label=f"{algorithm} ({len(rs)} seeds)")
            ax.fill_between(x, y.mean(0) - y.std(0), y.mean(0) + y.std(0), alpha=0.2)
        ax.axhline(rs[0]["threshold"], color="grey", linestyle=":", label="threshold")
        ax.set(xlabel="env steps", ylabel="mean eval return (deterministic)", title=task)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(out: Path) -> Path | None:
    """Write ``toy_text.md`` (the table, without the figure, so that pages elsewhere can include it) and
    ``toy_text.png`` in ``out`` from its records; None without records."""
    records = load(out)
    if not records:
        return None
    plot(records, out / "toy_text.png")
    text = "\n".join(
        [
            " ".join(__doc__.split("\n\n")[1].split()),
            "",
            f"Seeds {sorted({r['seed'] for r in records})}; {CHECKPOINTS} checkpoints per run of "
            f"{', '.join(sorted({str(r.get('eval_episodes', 20)) for r in records}))} evaluation episodes; "
            "single-threaded torch; commits "
            f"{', '.join(sorted({describe_commit(r['commit']) for r in records}))}; "
            f"{describe_machine(records[0]['machine'])}.",
            "",
            markdown(records),
        ]
    )
    (out / "toy_text.md").write_text(text)
    return out / "toy_text.md"
