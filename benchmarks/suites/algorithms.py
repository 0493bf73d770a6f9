"""Algorithms: how each agent is built from a task and a profile's hyperparameters.

An algorithm is a *variant* (``aif`` = AIF scoring FEEF) of a *family* whose sizes the profile sets
(``aif``, ``sac``). Builders return an SB3 ``BaseAlgorithm``; the job runner only calls
``learn(total_timesteps, callback, log_interval)``. A non-SB3 agent (``torchrl_aif``) plugs in with an
adapter object exposing the same ``learn`` and feeding :class:`benchmarks.harness.recording.EpisodeRecorder`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm

from benchmarks.suites.tasks import TaskSpec

#: ``build(env, task, kwargs, seed, device) -> model``.
Builder = Callable[[gym.Env, TaskSpec, dict[str, Any], int, str], BaseAlgorithm]


@dataclass(frozen=True)
class AlgorithmSpec:
    """A benchmark agent.

    :param name: registry key, also the results folder name.
    :param family: key of the profile's hyperparameters.
    :param description: one line for ``--help``.
    :param build: constructs the agent.
    """

    name: str
    family: str
    description: str
    build: Builder


def build_aif(
    env: gym.Env,
    task: TaskSpec,
    kwargs: dict[str, Any],
    seed: int,
    device: str,
    objective: str = "feef",
    fixed: dict[str, Any] | None = None,
) -> BaseAlgorithm:
    """AIF with ``objective``; FEEF and EFE prefer the task's maximum reward per decision (None for dense
    tasks). ``fixed``: arguments that define a variant, over the profile's (set by the variant, not by a
    profile, so that no profile builds the variant without them)."""
    from sb3_aif import AIF

    kwargs = {**kwargs, **(fixed or {})}
    if objective in ("feef", "efe"):
        preferred = task.max_reward
        if preferred is not None and task.reward_per_raw_step:
            preferred *= env.get_wrapper_attr("repeat")  # the per-decision maximum
        kwargs = {"preferred_reward": preferred, **kwargs}
    return AIF("MlpPolicy", env, objective=objective, seed=seed, device=device, **kwargs)


def build_sac(env: gym.Env, task: TaskSpec, kwargs: dict[str, Any], seed: int, device: str) -> BaseAlgorithm:
    """SB3's SAC, with its defaults unless the profile overrides them (``sac_zoo``: rl-zoo's tuned values)."""
    from stable_baselines3 import SAC

    return SAC("MlpPolicy", env, seed=seed, device=device, **kwargs)


def build_chi(
    env: gym.Env,
    task: TaskSpec,
    kwargs: dict[str, Any],
    seed: int,
    device: str,
    fixed: dict[str, Any] | None = None,
) -> BaseAlgorithm:
    """sb3_aif.CHI (SAC prior + mirror-descent planner on the learned model, thesis §6.2); ``fixed`` as for
    :func:`build_aif`."""
    from sb3_aif import CHI

    return CHI("MlpPolicy", env, seed=seed, device=device, **{**kwargs, **(fixed or {})})


def _variant(name: str, family: str, description: str, objective: str, **fixed: Any) -> AlgorithmSpec:
    """An AIF agent scoring ``objective``, with the AIF arguments ``fixed`` that define the variant."""
    return AlgorithmSpec(
        name, family, description, functools.partial(build_aif, objective=objective, fixed=fixed)
    )


ALGORITHMS: dict[str, AlgorithmSpec] = {
    a.name: a
    for a in (
        AlgorithmSpec("aif", "aif", "sb3_aif.AIF, free energy of the expected future (eq. 3.18)", build_aif),
        _variant("aif-reward", "aif", "AIF scoring the expected reward only (ch. 3.5 baseline)", "reward"),
        _variant(
            "aif-variance", "aif", "AIF: reward + transition-model output variance (ch. 3.5)", "variance"
        ),
        _variant("aif-info", "aif", "AIF scoring the information gain alone (reward-free, Ant Maze)", "info"),
        _variant(
            "aif-info-place",
            "aif",
            "AIF: the information gain of the torso's (x, y) alone (ig_dims=(0, 1); reward-free, Ant Maze)",
            "info",
            ig_dims=(0, 1),
        ),
        _variant("random", "random", "uniformly random actions (AIF objective 'random', ch. 3.5)", "random"),
        _variant(
            "cem-mpc",
            "cem_mpc",
            "CEM model-predictive control: AIF objective 'reward' on CHI's model sizes (no policy prior)",
            "reward",
        ),
        AlgorithmSpec("sac", "sac", "stable_baselines3.SAC", build_sac),
        AlgorithmSpec(
            "sac-zoo",
            "sac_zoo",
            "SAC with rl-zoo's tuned values for the task's env (MountainCarContinuous-v0, HalfCheetah)",
            build_sac,
        ),
        AlgorithmSpec(
            "chi",
            "chi",
            "sb3_aif.CHI, control as hybrid inference (thesis §6.2), with the mixture proposal (its default)",
            build_chi,
        ),
        AlgorithmSpec(
            "chi-es",
            "chi_es",
            "CHI with adaptive compute: KL early stopping of the iterations (§6.2.6)",
            build_chi,
        ),
        AlgorithmSpec(
            "chi-no-prior",
            "chi",
            "CHI's mirror descent from the shifted previous plan, no amortised prior and so no terminal "
            "value (proposal='previous', §6.2.5's MPC)",
            functools.partial(build_chi, fixed=dict(proposal="previous")),
        ),
    )
}
