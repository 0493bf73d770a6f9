"""Whether the information gain keeps a novel-above-familiar range on each sparse-reward task (the
exploration validation): ``python -m benchmarks.studies.gain_range``.

The gain (eq. 3.13's third term, estimated with the agent's variance floor) should be low where the
ensemble has seen data and high where it has not, on every task and not only on the one its floor was
chosen on: a floor above the whole disagreement that a task's novel inputs produce would leave the gain
flat there. For each task and seed (seeds the benchmark does not report):

1. The FEEF agent (``aif``) of the profile, built as its jobs build it, takes random actions for the
   job's random episodes (its ``learning_starts``, by default the first episode) and fits its models once,
   by the job's own ``train``.
2. Familiar inputs: the (s, a) of ``n_familiar`` further random episodes, the same distribution as the
   fitted data but not fitted.
3. Novel inputs: the (s, a) of one episode that the agent plans with those models (no refit), where the
   distance to the nearest fitted input exceeds the 95th percentile of the familiar inputs' distances
   (inputs standardised by the fitted data's mean and std).
4. At every input, the gain as a share of ln E, with the agent's floor and with none (the thesis'
   estimator): the medians over familiar and novel inputs, and the probability that a novel input's gain
   exceeds a familiar one's.

Writes ``results/validation/<profile>/gain_range.{json,md}``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.store import now, write_report
from benchmarks.studies.samples import random_transitions, superiority
from sb3_aif.common.model_learning import replay_transitions

RESULTS = Path(__file__).resolve().parents[1] / "results" / "validation"
TASKS = ("mountain_car", "cartpole_sparse", "reacher_hard", "cup_catch")
#: The percentile of the familiar inputs' distances to the fitted data above which an input is novel.
NOVEL_PERCENTILE = 95.0


def nearest_distance(queries: th.Tensor, data: th.Tensor, chunk: int = 1024) -> th.Tensor:
    """(N,) Euclidean distance of each of the (N, D) queries to its nearest row of the (M, D) data."""
    return th.cat([th.cdist(q, data).min(dim=1).values for q in queries.split(chunk)])


def planned_episode(model: Any, env: Any, seed: int) -> tuple[th.Tensor, th.Tensor, float]:
    """(s_t, a_t) of one episode that ``model`` plans from ``env.reset(seed=seed)`` (actions scaled to
    [-1, 1]), and its return."""
    obs, _ = env.reset(seed=seed)
    states, actions, total = [], [], 0.0
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=False)
        states.append(obs)
        actions.append(model.policy.scale_action(action))
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        done = terminated or truncated
    return _stacked(states), _stacked(actions), total


def _stacked(rows: list[np.ndarray]) -> th.Tensor:
    return th.as_tensor(np.stack(rows), dtype=th.float32)


def gain_share(objective: Any, moments: tuple[th.Tensor, th.Tensor], n_members: int) -> th.Tensor:
    """(N,) epistemic value of ``objective`` from the ensemble's (E, N, S) means and log-variances, divided
    by ln E (its maximum)."""
    return objective.epistemic_value(*moments) / float(np.log(n_members))


def run(task: str, seed: int, n_familiar: int = 2, profile: str = "cpu") -> dict[str, Any]:
    """The experiment of the module docstring on one task and seed; returns its figures."""
    from benchmarks.suites.algorithms import ALGORITHMS
    from benchmarks.suites.profiles import PROFILES
    from benchmarks.suites.tasks import TASKS as SPECS
    from benchmarks.suites.tasks import make_env

    prof, spec, algo = PROFILES[profile], SPECS[task], ALGORITHMS["aif"]
    settings = prof.settings(task)
    decisions = settings.episode_steps // settings.action_repeat
    kwargs = prof.algorithm_kwargs(algo.family, task)
    n_random = max(1, (kwargs.get("learning_starts") or decisions) // decisions)
    kwargs["learning_starts"] = n_random * decisions
    env = make_env(spec, settings)
    model = algo.build(env, spec, kwargs, seed, "cpu")
    model.learn(n_random * decisions)  # random actions only: no fit until learning_starts has passed
    model.train(1, model.batch_size)
    familiar = random_transitions(env, n_familiar, seed + 1000)
    familiar_s, familiar_a = (th.cat(x) for x in list(zip(*familiar, strict=True))[:2])
    planned_s, planned_a, planned_return = planned_episode(model, env, seed + 2000)
    env.close()

    fitted_s, fitted_a, _, _ = replay_transitions(model.replay_buffer, model.device)
    fitted = th.cat([fitted_s, fitted_a], 1)
    centre, scale = fitted.mean(0), fitted.std(0).clamp_min(1e-6)

    def standard(states: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return (th.cat([states, actions], 1) - centre) / scale

    fitted = standard(fitted_s, fitted_a)
    familiar_distance = nearest_distance(standard(familiar_s, familiar_a), fitted)
    planned_distance = nearest_distance(standard(planned_s, planned_a), fitted)
    threshold = float(np.percentile(familiar_distance.numpy(), NOVEL_PERCENTILE))
    novel = planned_distance > threshold

    policy = model.policy
    n_members = policy.ensemble.n_members
    with th.no_grad():
        familiar_moments = policy.ensemble(familiar_s, familiar_a)
        planned_moments = policy.ensemble(planned_s, planned_a)
    figures: dict[str, Any] = {}
    for name, objective in (
        ("floor", policy.objective),
        ("no_floor", replace(policy.objective, ig_variance_floor=0.0)),
    ):
        familiar_gain = gain_share(objective, familiar_moments, n_members)
        planned_gain = gain_share(objective, planned_moments, n_members)
        novel_gain = planned_gain[novel]
        figures[name] = dict(
            familiar_median=float(familiar_gain.median()),
            novel_median=float(novel_gain.median()) if novel.any() else float("nan"),
            planned_median=float(planned_gain.median()),
            novel_above_familiar=superiority(novel_gain, familiar_gain),
        )
    return {
        "settings": dict(
            profile=profile,
            task=task,
            seed=seed,
            n_random_episodes=n_random,
            n_familiar_episodes=n_familiar,
            decisions_per_episode=decisions,
            n_members=n_members,
            ig_variance_floor=policy.objective.ig_variance_floor,
            novel_percentile=NOVEL_PERCENTILE,
        ),  # fmt: skip
        "n_fitted": int(fitted.shape[0]),
        "n_familiar": int(familiar_s.shape[0]),
        "n_planned": int(planned_s.shape[0]),
        "n_novel": int(novel.sum()),
        "planned_return": planned_return,
        "gain": figures,
    }


def markdown(result: dict[str, Any]) -> str:
    """The report of :func:`main`'s figures: one row per task and seed."""
    runs = result["runs"]
    s = runs[0]["settings"]
    commit = result["commit"]

    def share(x: float) -> str:
        return "–" if x != x else f"{x:.2f}"

    lines = [
        "# The information gain's range on sparse-reward tasks",
        "",
        f"`python -m benchmarks.studies.gain_range`, profile {s['profile']}, seeds the benchmark does not "
        f"report, commit {commit['commit'][:7]}{' (dirty)' if commit['dirty'] else ''}, finished "
        f"{result['finished_at']}. The FEEF agent ({s['n_members']} members) fits its models once, as its "
        "job does, on the job's random episodes. Familiar inputs: further random episodes. Novel inputs: "
        "the steps of one episode it then plans (without a refit) that lie farther from every fitted input "
        f'than {s["novel_percentile"]:g}% of the familiar ones. Gains are shares of ln E; "novel > '
        "familiar\" is the probability that a novel input's gain exceeds a familiar one's. With the floor is "
        f"the agent's estimator (floor {s['ig_variance_floor']} in the ensemble's normalised units), without "
        "is the thesis'.",
        "",
        "| task | seed | fitted steps | planned steps novel | familiar gain, floor | novel gain, floor "
        "| novel > familiar, floor | familiar gain, no floor | novel gain, no floor "
        "| novel > familiar, no floor | planned episode's return |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        cells = [
            r["settings"]["task"],
            r["settings"]["seed"],
            r["n_fitted"],
            f"{r['n_novel']} of {r['n_planned']}",
        ]
        for estimator in ("floor", "no_floor"):
            g = r["gain"][estimator]
            cells += [share(g["familiar_median"]), share(g["novel_median"]), share(g["novel_above_familiar"])]
        cells.append(f"{r['planned_return']:.1f}")
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.studies.gain_range", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), help="sparse-reward tasks of the profile")
    seeds_help = "seeds of the agent, the data and the env (the benchmark reports 0-4)"
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102], help=seeds_help)
    parser.add_argument("--familiar-episodes", type=int, default=2, help="random episodes of familiar inputs")
    parser.add_argument("--profile", default="cpu", help="benchmark profile whose agent and tasks are used")
    parser.add_argument("--out", type=Path, default=None, help="folder of gain_range.{json,md}")
    args = parser.parse_args(argv)
    runs = [
        run(task, seed, args.familiar_episodes, args.profile) for task in args.tasks for seed in args.seeds
    ]
    result = {"runs": runs, "machine": machine_info(), "commit": commit_info(), "finished_at": now()}
    write_report(args.out or RESULTS / args.profile, "gain_range", result, markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
