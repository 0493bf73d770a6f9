"""Timing :class:`~torchrl_aif.EFEPlanner` against TorchRL's own ``CEMPlanner`` on the same world model.

Both planners use the same :class:`~torchrl_aif.AIFModelEnv` (same ensemble, same reward model), horizon,
candidates, elites and iterations, and EFEPlanner scores with the ``"reward"`` objective, so both do the
same model evaluations per candidate; the difference is that CEMPlanner rolls out the env (a TensorDict per
imagined step) while EFEPlanner calls :func:`aif_core.score_sequences` on plain tensors.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence

import torch as th
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.modules.planners import CEMPlanner

from aif_core import GaussianEnsemble, RewardModel
from torchrl_aif.envs import AIFModelEnv
from torchrl_aif.planners import EFEPlanner
from torchrl_aif.world_model import EnsembleWorldModel


def _call_seconds(planner: th.nn.Module, tensordict, device: th.device) -> float:
    if device.type == "cuda":
        th.cuda.synchronize(device)
    start = time.perf_counter()
    planner(tensordict.clone())
    if device.type == "cuda":
        th.cuda.synchronize(device)
    return time.perf_counter() - start


def time_planners(
    state_dim: int = 2,
    action_dim: int = 1,
    hidden: Sequence[int] = (32, 32),
    ensemble_size: int = 5,
    horizon: int = 30,
    n_candidates: int = 500,
    top_k: int = 50,
    n_iterations: int = 5,
    repeats: int = 5,
    *,
    reward_hidden: Sequence[int] | None = None,
    warmup: int = 1,
    device: str | th.device = "cpu",
    seed: int = 0,
) -> dict:
    """Per-call seconds of EFEPlanner (reward objective, CEM update) and CEMPlanner on one world model.

    The ensemble and the reward model are freshly initialised (the cost does not depend on weights); a
    planning call plans for one start state (batch size []), under ``torch.no_grad()`` as a collector
    would run it.

    :param state_dim: state size S.
    :param action_dim: action size A (actions bounded in [-1, 1]).
    :param hidden: hidden widths of the ensemble members.
    :param ensemble_size: members E.
    :param horizon: planning horizon H.
    :param n_candidates: candidates N per iteration.
    :param top_k: CEM elites M.
    :param n_iterations: refit iterations I.
    :param repeats: timed calls per planner.
    :param reward_hidden: hidden widths of the reward model; defaults to ``hidden``.
    :param warmup: untimed calls per planner before timing.
    :param device: device of the models.
    :param seed: torch seed of the initialisation.
    :return: ``{"efe_planner_s", "cem_planner_s", "speedup"}``: median seconds per call of the two
        planners (timed in alternation) and CEMPlanner's over EFEPlanner's (> 1 when EFEPlanner is
        faster); also ``*_min_s`` (best call), the configuration and ``torch_threads``.

    Examples:
        >>> from torchrl_aif.benchmarking import time_planners
        >>> result = time_planners(horizon=3, n_candidates=20, top_k=4, n_iterations=2, repeats=1)
        >>> sorted(k for k in result if k.endswith("_s"))
        ['cem_planner_min_s', 'cem_planner_s', 'efe_planner_min_s', 'efe_planner_s']
    """
    device = th.device(device)
    th.manual_seed(seed)
    world_model = EnsembleWorldModel(
        GaussianEnsemble(state_dim, action_dim, ensemble_size=ensemble_size, hidden_sizes=tuple(hidden)),
        RewardModel(
            state_dim, action_dim, hidden_sizes=tuple(hidden if reward_hidden is None else reward_hidden)
        ),
    )
    env = AIFModelEnv(
        world_model,
        observation_spec=Composite(observation=Unbounded((state_dim,))),
        action_spec=Composite(action=Bounded(-1.0, 1.0, (action_dim,))),
        device=device,
    )
    efe = EFEPlanner(
        env,
        objective="reward",
        update="cem",
        planning_horizon=horizon,
        optim_steps=n_iterations,
        num_candidates=n_candidates,
        top_k=top_k,
    )
    cem = CEMPlanner(env, horizon, n_iterations, n_candidates, top_k)
    tensordict = env.reset()
    times: dict[str, list[float]] = {"efe": [], "cem": []}
    with th.no_grad():
        for _ in range(warmup):
            efe(tensordict.clone())
            cem(tensordict.clone())
        # Interleaved calls, so that a change of load on a shared machine hits both planners alike.
        for _ in range(repeats):
            times["efe"].append(_call_seconds(efe, tensordict, device))
            times["cem"].append(_call_seconds(cem, tensordict, device))
    efe_s, cem_s = statistics.median(times["efe"]), statistics.median(times["cem"])
    return {
        "efe_planner_s": efe_s,
        "cem_planner_s": cem_s,
        "speedup": cem_s / efe_s,
        "efe_planner_min_s": min(times["efe"]),
        "cem_planner_min_s": min(times["cem"]),
        "state_dim": state_dim,
        "action_dim": action_dim,
        "hidden": tuple(hidden),
        "reward_hidden": tuple(hidden if reward_hidden is None else reward_hidden),
        "ensemble_size": ensemble_size,
        "horizon": horizon,
        "n_candidates": n_candidates,
        "top_k": top_k,
        "n_iterations": n_iterations,
        "repeats": repeats,
        "device": str(device),
        "torch_threads": th.get_num_threads(),
    }
