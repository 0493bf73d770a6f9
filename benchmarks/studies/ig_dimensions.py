"""Where Ant Maze's information gain comes from, claim 5's diagnostic: ``python -m
benchmarks.studies.ig_dimensions``.

Claim 5 did not hold in the cpu-profile rerun: the reward-free agent (``aif-info``) covered less of the
maze than random actions, although the chosen plans' gain moved as the floor intends. This experiment asks
whether that gain points at the maze at all. The agent observes the torso's (x, y) and 27 dimensions of
its own body; coverage depends on the first two only.

1. Random actions for ``n_episodes`` episodes of the cpu profile's Ant Maze (on a seed the benchmark does
   not report), and the ``aif-info`` agent's ensemble, built and fitted as its jobs do it (same sizes,
   epochs, holdout and patience) on the first episodes' transitions.
2. On the held-out episodes' (familiar) inputs: the agent's epistemic value (eq. 3.13's third term, with
   its variance floor) computed from the torso (x, y) alone, from the body alone, and from all dimensions.
3. From the start state, ``n_candidates`` uniform action sequences of the agent's horizon: each one's
   summed gain as the planner scores it, its imagined torso displacement (a reward of x_{t+1} - x_t, resp.
   y, summed by the same rollout) and its mean squared action. Spearman rank correlations say what the
   gain prefers; the planner keeps the candidates with the highest gain.

Writes ``results/ch3/cpu/ant_maze/ig_dimensions.{json,md}``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from aif_core import Objective, fit_ensemble, score_sequences
from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.store import now, write_report

RESULTS = Path(__file__).resolve().parents[1] / "results" / "ch3" / "cpu" / "ant_maze"
XY = slice(0, 2)  # the torso's (x, y) lead the observation (benchmarks/suites/task_envs.py)


def random_transitions(env: Any, n_episodes: int, seed: int) -> list[tuple[th.Tensor, th.Tensor, th.Tensor]]:
    """(s_t, a_t, s_{t+1}) of each of ``n_episodes`` episodes of uniform actions scaled to [-1, 1]."""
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


def rank_correlation(x: th.Tensor, y: th.Tensor) -> float:
    """Spearman's rank correlation of two (N,) samples (ties broken by order)."""
    rx, ry = (v.argsort().argsort().double() for v in (x, y))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    return float((rx * ry).sum() / (rx.square().sum() * ry.square().sum()).sqrt())


def gain_by_dimensions(objective: Objective, mean: th.Tensor, logvar: th.Tensor) -> dict[str, th.Tensor]:
    """(M,) epistemic values from the torso (x, y), from the body and from all dimensions of (E, M, S)
    member moments."""
    body = slice(XY.stop, None)
    return {
        "xy": objective.epistemic_value(mean[..., XY], logvar[..., XY]),
        "body": objective.epistemic_value(mean[..., body], logvar[..., body]),
        "all": objective.epistemic_value(mean, logvar),
    }


def candidate_preferences(policy: Any, start: th.Tensor, n_candidates: int, seed: int) -> dict[str, float]:
    """What the planner's gain prefers among uniform candidates from ``start`` (1, S): rank correlations of
    the summed gain with the imagined torso displacement and with the mean squared action, and the
    displacement of the top tenth by gain against all."""
    generator = th.Generator().manual_seed(seed)
    shape = (1, n_candidates, policy.planner.horizon, policy.action_space.shape[0])
    actions = th.rand(shape, generator=generator) * 2 - 1
    gain = policy.score_sequences(start, actions, generator).epistemic[0]
    moved = []
    for dim in (0, 1):

        def delta(s: th.Tensor, a: th.Tensor, s_next: th.Tensor, dim: int = dim) -> th.Tensor:
            return s_next[:, dim] - s[:, dim]

        scores = score_sequences(
            policy.ensemble, delta, Objective("reward"), start, actions, policy.n_particles, generator,
            policy.propagation,
        )  # fmt: skip
        moved.append(scores.extrinsic[0])
    displacement = th.stack(moved).float().norm(dim=0)
    effort = actions[0].square().mean((-2, -1))
    top = gain.topk(max(1, n_candidates // 10)).indices
    return {
        "gain_vs_displacement": rank_correlation(gain, displacement),
        "gain_vs_effort": rank_correlation(gain, effort),
        "displacement_all": float(displacement.mean()),
        "displacement_top_gain": float(displacement[top].mean()),
    }


def run(n_episodes: int = 25, n_holdout: int = 5, n_candidates: int = 500, seed: int = 100,
        profile: str = "cpu") -> dict[str, Any]:  # fmt: skip
    """The experiment of the module docstring on one seed; returns its figures."""
    from benchmarks.suites.algorithms import ALGORITHMS
    from benchmarks.suites.profiles import PROFILES
    from benchmarks.suites.tasks import TASKS, make_env

    prof, spec, algo = PROFILES[profile], TASKS["ant_maze"], ALGORITHMS["aif-info"]
    env = make_env(spec, prof.settings("ant_maze"))
    model = algo.build(env, spec, prof.algorithm_kwargs(algo.family, "ant_maze"), seed, "cpu")
    policy = model.policy
    th.manual_seed(seed)
    episodes = random_transitions(env, n_episodes + n_holdout, seed)
    fit_rows = [th.cat(x) for x in zip(*episodes[:n_episodes], strict=True)]
    held_s, held_a, _ = (th.cat(x) for x in zip(*episodes[n_episodes:], strict=True))
    fit = fit_ensemble(
        policy.ensemble, *fit_rows, n_epochs=model.n_epochs, batch_size=model.batch_size,
        learning_rate=model.lr_schedule(1.0), holdout_ratio=model.holdout_ratio, cold_start=True,
        patience=model.patience, make_optimizer=policy.make_model_optimizer,
    )  # fmt: skip
    with th.no_grad():
        gains = gain_by_dimensions(policy.objective, *policy.ensemble(held_s, held_a))
        start = th.as_tensor(env.reset(seed=seed)[0][None], dtype=th.float32)
        preferences = candidate_preferences(policy, start, n_candidates, seed)
    env.close()
    n_members = policy.ensemble.n_members
    settings = dict(profile=profile, seed=seed, n_fit_episodes=n_episodes, n_holdout_episodes=n_holdout,
                    n_candidates=n_candidates, horizon=policy.planner.horizon, n_members=n_members,
                    ig_variance_floor=policy.objective.ig_variance_floor)  # fmt: skip
    return {
        "settings": settings,
        "fit": dict(
            n_transitions=int(fit_rows[0].shape[0]), holdout_mse=fit.holdout_mse, epochs=fit.n_epochs
        ),
        "held_out_gain_median": {k: float(v.median()) for k, v in gains.items()},
        "ln_members": float(np.log(n_members)),
        "candidates": preferences,
    }


def markdown(result: dict[str, Any]) -> str:
    """The report of :func:`main`'s figures: one column per seed."""
    runs = result["runs"]
    s = runs[0]["settings"]

    def row(name: str, values: list[float], digits: int = 2) -> str:
        return f"| {name} | " + " | ".join(f"{v:.{digits}f}" for v in values) + " |"

    commit = result["commit"]
    head = "| seed | " + " | ".join(str(r["settings"]["seed"]) for r in runs) + " |"
    rule = "|---|" + "---|" * len(runs)
    lines = [
        "# Ant Maze: which dimensions the information gain comes from",
        "",
        f"`python -m benchmarks.studies.ig_dimensions`, profile {s['profile']}, seeds the benchmark does not "
        f"report, commit {commit['commit'][:7]}{' (dirty)' if commit['dirty'] else ''}, finished "
        f"{result['finished_at']}. The `aif-info` agent's ensemble ({s['n_members']} members, variance "
        f"floor {s['ig_variance_floor']}) fitted as its jobs fit it on {runs[0]['fit']['n_transitions']} "
        f"transitions of {s['n_fit_episodes']} random-action episodes; the gain's inputs are "
        f"{s['n_holdout_episodes']} further random episodes; {s['n_candidates']} uniform action sequences of "
        f"{s['horizon']} steps are "
        "scored from the start state.",
        "",
        head,
        rule,
        row("held-out normalised MSE of the fit", [r["fit"]["holdout_mse"] for r in runs], 3),
    ]
    for key, name in (("xy", "torso (x, y) alone"), ("body", "the body's 27 dimensions alone"),
                      ("all", "all dimensions (what the agent scores)")):  # fmt: skip
        shares = [r["held_out_gain_median"][key] / r["ln_members"] for r in runs]
        lines.append(row(f"median gain ÷ ln E, {name}", shares))
    lines += [
        row("rank correlation, summed gain vs imagined torso displacement",
            [r["candidates"]["gain_vs_displacement"] for r in runs]),
        row("rank correlation, summed gain vs mean squared action",
            [r["candidates"]["gain_vs_effort"] for r in runs]),
        row("imagined displacement, all candidates", [r["candidates"]["displacement_all"] for r in runs], 3),
        row("imagined displacement, the tenth with the highest gain",
            [r["candidates"]["displacement_top_gain"] for r in runs], 3),
        "",
    ]  # fmt: skip
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.studies.ig_dimensions", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--episodes", type=int, default=25, help="random episodes the ensemble is fitted on")
    parser.add_argument("--holdout-episodes", type=int, default=5, help="random episodes of familiar inputs")
    parser.add_argument("--candidates", type=int, default=500, help="uniform candidate sequences scored")
    seeds_help = "seeds of the env, the data and the fit (the benchmark reports 0-4)"
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102], help=seeds_help)
    parser.add_argument("--profile", default="cpu", help="benchmark profile whose agent and task are used")
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder of ig_dimensions.{json,md}")
    args = parser.parse_args(argv)
    runs = [
        run(args.episodes, args.holdout_episodes, args.candidates, seed, args.profile) for seed in args.seeds
    ]
    result = {"runs": runs, "machine": machine_info(), "commit": commit_info(), "finished_at": now()}
    write_report(args.out, "ig_dimensions", result, markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
