"""Where Ant Maze's information gain comes from, claim 5's diagnostic: ``python -m
benchmarks.studies.ig_dimensions [--algorithm aif-info aif-info-place]``.

Claim 5 did not hold in the cpu-profile rerun: the reward-free agents (``aif-info``, and ``aif-info-place``
whose gain is measured on the torso's (x, y) alone) covered no more of the maze than random actions. This
experiment asks whether the gain points at the maze, and whether the plans it prefers move the torso. The
agent observes the torso's (x, y) and 27 dimensions of its own body; coverage depends on the first two.

1. Random actions for ``n_episodes`` episodes of the cpu profile's Ant Maze (on a seed the benchmark does
   not report), and the agent's ensemble, built and fitted as its jobs do it (same sizes, epochs, holdout
   and patience) on the first episodes' transitions.
2. On the held-out episodes' (familiar) inputs: the epistemic value (eq. 3.13's third term, with the
   agent's variance floor) computed from the torso (x, y) alone, from the body alone, and from all
   dimensions.
3. From the start state, ``n_candidates`` uniform action sequences of the agent's horizon: each one's
   summed gain as the agent's planner scores it, its imagined torso displacement (a reward of
   x_{t+1} - x_t, resp. y, summed by the same rollout), its real displacement (the sequence executed open
   loop in the env from the same start) and its mean squared action. Spearman rank correlations say what
   the gain prefers; the planner keeps the candidates with the highest gain. The maze's cells are
   ``maze_size_scaling`` wide, so a plan covers a new cell only when the torso moves about that far.

Writes ``results/ch3/cpu/ant_maze/ig_dimensions.{json,md}``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from aif_core import Objective, fit_ensemble, score_sequences
from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.store import now, write_report
from benchmarks.studies.samples import random_transitions, rank_correlation

RESULTS = Path(__file__).resolve().parents[1] / "results" / "ch3" / "cpu" / "ant_maze"
XY = slice(0, 2)  # the torso's (x, y) lead the observation (benchmarks/suites/task_envs.py)


def gain_by_dimensions(objective: Objective, mean: th.Tensor, logvar: th.Tensor) -> dict[str, th.Tensor]:
    """(M,) epistemic values from the torso (x, y), from the body and from all dimensions of (E, M, S)
    member moments, with ``objective``'s estimator and floor (whatever dimensions it restricts itself to)."""
    objective = replace(objective, ig_dims=None)
    body = slice(XY.stop, None)
    return {
        "xy": objective.epistemic_value(mean[..., XY], logvar[..., XY]),
        "body": objective.epistemic_value(mean[..., body], logvar[..., body]),
        "all": objective.epistemic_value(mean, logvar),
    }


def real_displacement(env: Any, actions: th.Tensor, seed: int) -> th.Tensor:
    """(N,) distance of the torso from its start after each of the (N, H, A) action sequences in [-1, 1],
    executed open loop from ``env.reset(seed=seed)``."""
    low, high = env.action_space.low, env.action_space.high
    moved = []
    for sequence in actions.double().numpy():
        obs, _ = env.reset(seed=seed)
        start = obs[XY].copy()
        for action in sequence:
            obs, _, terminated, truncated, _ = env.step(low + (action + 1) / 2 * (high - low))
            if terminated or truncated:
                break
        moved.append(float(np.linalg.norm(obs[XY] - start)))
    return th.tensor(moved)


def candidate_preferences(policy: Any, env: Any, n_candidates: int, seed: int) -> dict[str, float]:
    """What the planner's gain prefers among uniform candidates from the start state of
    ``env.reset(seed=seed)``: rank correlations of the summed gain with the imagined and the real torso
    displacement and with the mean squared action, and the displacements of the top tenth by gain against
    all."""
    start = th.as_tensor(env.reset(seed=seed)[0][None], dtype=th.float32)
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
    imagined = th.stack(moved).float().norm(dim=0)
    real = real_displacement(env, actions[0], seed)
    effort = actions[0].square().mean((-2, -1))
    top = gain.topk(max(1, n_candidates // 10)).indices
    return {
        "gain_vs_displacement": rank_correlation(gain, imagined),
        "gain_vs_real_displacement": rank_correlation(gain, real),
        "imagined_vs_real_displacement": rank_correlation(imagined, real),
        "gain_vs_effort": rank_correlation(gain, effort),
        "displacement_all": float(imagined.mean()),
        "displacement_top_gain": float(imagined[top].mean()),
        "real_displacement_all": float(real.mean()),
        "real_displacement_top_gain": float(real[top].mean()),
        "real_displacement_max": float(real.max()),
    }


def run(n_episodes: int = 25, n_holdout: int = 5, n_candidates: int = 500, seed: int = 100,
        profile: str = "cpu", algorithm: str = "aif-info") -> dict[str, Any]:  # fmt: skip
    """The experiment of the module docstring for one agent (``aif-info`` or ``aif-info-place``) on one
    seed; returns its figures."""
    from benchmarks.suites.algorithms import ALGORITHMS
    from benchmarks.suites.profiles import PROFILES
    from benchmarks.suites.tasks import TASKS, make_env

    prof, spec, algo = PROFILES[profile], TASKS["ant_maze"], ALGORITHMS[algorithm]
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
        preferences = candidate_preferences(policy, env, n_candidates, seed)
    cell = float(env.get_wrapper_attr("maze").maze_size_scaling)
    env.close()
    n_members = policy.ensemble.n_members
    settings = dict(profile=profile, algorithm=algorithm, seed=seed, cell_size=cell,
                    n_fit_episodes=n_episodes, n_holdout_episodes=n_holdout,
                    n_candidates=n_candidates, horizon=policy.planner.horizon, n_members=n_members,
                    ig_variance_floor=policy.objective.ig_variance_floor,
                    ig_dims=policy.objective.ig_dims)  # fmt: skip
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
    """The report of :func:`main`'s figures: one column per agent and seed."""
    runs = result["runs"]
    s = runs[0]["settings"]

    def row(name: str, values: list[float], digits: int = 2) -> str:
        return f"| {name} | " + " | ".join(f"{v:.{digits}f}" for v in values) + " |"

    def candidates(key: str) -> list[float]:
        return [r["candidates"][key] for r in runs]

    commit = result["commit"]
    head = (
        "| agent, seed | "
        + " | ".join(f"{r['settings']['algorithm']}, {r['settings']['seed']}" for r in runs)
        + " |"
    )
    rule = "|---|" + "---|" * len(runs)
    lines = [
        "# Ant Maze: where the information gain comes from, and where its plans go",
        "",
        f"`python -m benchmarks.studies.ig_dimensions`, profile {s['profile']}, seeds the benchmark does not "
        f"report, commit {commit['commit'][:7]}{' (dirty)' if commit['dirty'] else ''}, finished "
        f"{result['finished_at']}. Each agent's ensemble ({s['n_members']} members, variance floor "
        f"{s['ig_variance_floor']}) fitted as its jobs fit it on {runs[0]['fit']['n_transitions']} "
        f"transitions of {s['n_fit_episodes']} random-action episodes; the gain's inputs are "
        f"{s['n_holdout_episodes']} further random episodes; {s['n_candidates']} uniform action sequences of "
        f"{s['horizon']} decisions are scored from the start state and executed open loop in the env from "
        f"the same state. `aif-info` scores the gain of all dimensions, `aif-info-place` that of the torso's "
        f"(x, y). Displacements are distances of the torso from its start, in world units; a maze cell is "
        f"{s['cell_size']:g} wide.",
        "",
        head,
        rule,
        row("held-out normalised MSE of the fit", [r["fit"]["holdout_mse"] for r in runs], 3),
    ]
    for key, name in (("xy", "torso (x, y) alone"), ("body", "the body's 27 dimensions alone"),
                      ("all", "all dimensions")):  # fmt: skip
        shares = [r["held_out_gain_median"][key] / r["ln_members"] for r in runs]
        lines.append(row(f"median gain ÷ ln E, {name}", shares))
    lines += [
        row("rank correlation, the agent's summed gain vs imagined displacement",
            candidates("gain_vs_displacement")),
        row("rank correlation, the agent's summed gain vs real displacement",
            candidates("gain_vs_real_displacement")),
        row("rank correlation, imagined vs real displacement", candidates("imagined_vs_real_displacement")),
        row("rank correlation, the agent's summed gain vs mean squared action", candidates("gain_vs_effort")),
        row("imagined displacement, all candidates", candidates("displacement_all"), 3),
        row("imagined displacement, the tenth with the highest gain", candidates("displacement_top_gain"), 3),
        row("real displacement, all candidates", candidates("real_displacement_all"), 3),
        row("real displacement, the tenth with the highest gain",
            candidates("real_displacement_top_gain"), 3),
        row("real displacement, the farthest candidate", candidates("real_displacement_max"), 3),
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
    agents = ["aif-info", "aif-info-place"]
    parser.add_argument("--algorithm", nargs="+", default=agents, choices=agents, help="the agents studied")
    parser.add_argument("--profile", default="cpu", help="benchmark profile whose agent and task are used")
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder of ig_dimensions.{json,md}")
    args = parser.parse_args(argv)
    runs = [
        run(args.episodes, args.holdout_episodes, args.candidates, seed, args.profile, algorithm)
        for algorithm in args.algorithm
        for seed in args.seeds
    ]
    result = {"runs": runs, "machine": machine_info(), "commit": commit_info(), "finished_at": now()}
    write_report(args.out, "ig_dimensions", result, markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
