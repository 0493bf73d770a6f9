"""Profiles: episode lengths, budgets and agent hyperparameters sized for a machine (thesis §3.4.7, §6.2.5).

A profile maps each task to its :class:`TaskSettings` and each algorithm *family* (``aif``, ``sac``, later
``chi``) to constructor arguments, optionally refined per task with a ``"family@task"`` key. The same
settings build the environment of every agent in a job, so AIF and SAC always see the same env, wrappers,
episode length, action repeat and number of environment steps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class TaskSettings:
    """How long a task runs in one job.

    :param episode_steps: raw environment steps per episode (the time limit inside the action repeat).
    :param action_repeat: raw steps per agent decision.
    :param n_episodes: budget, in full-length episodes: every agent gets ``n_episodes * decisions`` agent
        steps. Episodes that end early (a reached goal) leave room for more episodes.
    :param env_kwargs: further env-factory arguments that depend on the budget (the point mass' goal
        change at half the episodes).
    :param eval_every: env steps (after action repeat, i.e. raw steps) between deterministic evaluations
        on a separate env instance (SB3's ``EvalCallback`` convention), or None for none; a multiple of
        ``episode_steps``.
    :param eval_episodes: episodes per evaluation.
    :param checkpoint_every: env steps (after action repeat) between checkpoints from which a killed job
        resumes (:mod:`benchmarks.harness.checkpoints`), or None (a killed job restarts); a multiple of
        ``episode_steps``, so that a checkpoint falls between two episodes.
    """

    episode_steps: int
    action_repeat: int
    n_episodes: int
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    eval_every: int | None = None
    eval_episodes: int = 10
    checkpoint_every: int | None = None

    def __post_init__(self) -> None:
        for name in ("eval_every", "checkpoint_every"):
            value = getattr(self, name)
            if value is not None and (value < 1 or value % self.episode_steps):
                raise ValueError(
                    f"{name}={value} must be a positive multiple of episode_steps={self.episode_steps}"
                )
        if self.eval_every is not None and self.eval_episodes < 1:
            raise ValueError(f"eval_episodes must be >= 1, got {self.eval_episodes}")

    @property
    def env_steps(self) -> int:
        """Env steps (after action repeat) of one job: the budget in the unit the field reports."""
        return self.n_episodes * self.episode_steps

    def to_decisions(self, env_steps: int) -> int:
        """Agent steps (SB3 timesteps) in ``env_steps`` env steps of whole episodes."""
        return env_steps // self.episode_steps * self.decisions

    @property
    def decisions(self) -> int:
        """Agent steps in a full-length episode."""
        return math.ceil(self.episode_steps / self.action_repeat)

    @property
    def total_timesteps(self) -> int:
        """Agent steps (SB3 timesteps) of one job."""
        return self.n_episodes * self.decisions


@dataclass(frozen=True)
class Profile:
    """A named set of task settings and hyperparameters.

    :param name: registry key.
    :param description: one line for ``--help``.
    :param device: torch device of the agents ("cpu", "auto" for CUDA when present).
    :param tasks: task name (or ``"suite@task"``, for one suite's budget) -> settings; a task missing here
        cannot run under this profile.
    :param hyperparameters: ``"family"`` or ``"family@task"`` -> constructor keyword arguments.
    """

    name: str
    description: str
    device: str
    tasks: Mapping[str, TaskSettings]
    hyperparameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def settings(self, task: str, suite: str | None = None) -> TaskSettings:
        """The settings of ``task`` (``"suite@task"`` first, when a suite needs other budgets);
        ``KeyError`` with the profile's tasks when it has none."""
        if suite is not None and f"{suite}@{task}" in self.tasks:
            return self.tasks[f"{suite}@{task}"]
        if task not in self.tasks:
            raise KeyError(
                f"profile {self.name!r} has no settings for task {task!r} (it has {sorted(self.tasks)})"
            )
        return self.tasks[task]

    def algorithm_kwargs(self, family: str, task: str) -> dict[str, Any]:
        """Family-wide arguments updated by the task-specific ones (deep copies of lists/dicts)."""
        merged: dict[str, Any] = {}
        for key in (family, f"{family}@{task}"):
            for name, value in self.hyperparameters.get(key, {}).items():
                merged[name] = _copy(value)
        return merged


def _copy(value: Any) -> Any:
    """Copy nested lists and dicts so that agents never share (and mutate) the profile's data."""
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_copy(v) for v in value]
    return value


#: How the cpu profile's models learn and plan (chosen on seeds 100-101, never on reported ones):
#: each fit continues from the last one's weights and stops once 10% held-out data stop improving (5 epochs
#: without a 1% gain, at most 100 epochs of batch 64), the reward model sees the state reached, and every
#: candidate is followed by one member-mean particle per member.
_CPU_MODEL = dict(
    n_epochs=100,
    holdout_ratio=0.1,
    patience=5,
    cold_start=False,
    reward_next_state=True,
    propagation="mean",
    n_particles=5,
)

#: AIF on a 2-core CPU: small networks and planner.
_CPU_AIF = dict(
    ensemble_size=5,
    horizon=20,
    n_candidates=200,
    top_k=20,
    n_iterations=4,
    ig_variance_floor=0.3,
    batch_size=64,
    **_CPU_MODEL,
    policy_kwargs=dict(net_arch=[64, 64], reward_net_arch=[64, 64]),
)

#: CHI on a 2-core CPU: AIF's small model, a shorter horizon and fewer candidates per mirror-descent step.
_CPU_CHI = dict(
    ensemble_size=5,
    horizon=15,
    n_candidates=200,
    n_iterations=4,
    relative_beta=True,
    model_batch_size=64,
    **_CPU_MODEL,
    policy_kwargs=dict(net_arch=[64, 64], model_net_arch=[64, 64], reward_net_arch=[64, 64]),
)

#: rl-baselines3-zoo's tuned SAC for MountainCarContinuous-v0 (as in the zoo's published model card:
#: n_timesteps 50000, normalize False); the zoo's learning_starts 0 is kept.
_ZOO_SAC = dict(
    learning_rate=3e-4,
    buffer_size=50_000,
    batch_size=512,
    ent_coef=0.1,
    train_freq=32,
    gradient_steps=32,
    gamma=0.9999,
    tau=0.01,
    learning_starts=0,
    use_sde=True,
    policy_kwargs=dict(log_std_init=-3.67, net_arch=[64, 64]),
)

#: Mountain Car's goal lies 23-50 decisions from rest, beyond the planner's horizon: its AIF agents (FEEF
#: and the ch. 3.5 baselines alike) add a learned value past the horizon. Chosen on unreported seeds: the
#: success rate after the first success was 0.75 without it and 0.99 with it (seeds 100-102); it lowered
#: Half-Cheetah run's returns, so it is not AIF's default (the side runs: benchmarks/results/side).
_FAR_GOAL = dict(terminal_value=True)

#: The random agent is AIF with objective "random": it never plans, so its model is kept tiny.
_RANDOM = dict(ensemble_size=2, horizon=1, n_candidates=2, top_k=1, n_iterations=1, n_epochs=1)


def _model_only(chi: Mapping[str, Any]) -> dict[str, Any]:
    """CHI's model and planner arguments as AIF arguments (AIF's ``net_arch`` is the ensemble's)."""
    shared = ("ensemble_size", "horizon", "n_candidates", "n_iterations", "n_epochs", *_CPU_MODEL)
    out = {k: v for k, v in chi.items() if k in shared}
    if "model_batch_size" in chi:
        out["batch_size"] = chi["model_batch_size"]
    arch = chi.get("policy_kwargs", {})
    out["policy_kwargs"] = dict(net_arch=arch["model_net_arch"], reward_net_arch=arch["reward_net_arch"])
    return out


CPU = Profile(
    name="cpu",
    description="small agents and short budgets that a 2-core CPU finishes in minutes",
    device="cpu",
    tasks={
        # 300 raw steps, action repeat 3: 100 decisions per episode (the original code: 500 raw steps).
        "mountain_car": TaskSettings(episode_steps=300, action_repeat=3, n_episodes=10),
        # Claim 2 reads the coverage at episode 20.
        "ch3@mountain_car": TaskSettings(episode_steps=300, action_repeat=3, n_episodes=20),
        # The original code's episodes and budget (claim 4: after 100 episodes).
        "half_cheetah_run": TaskSettings(episode_steps=100, action_repeat=2, n_episodes=100),
        "half_cheetah_flip": TaskSettings(episode_steps=100, action_repeat=2, n_episodes=100),
        # The goal moves at half the episodes (thesis Fig. 6.9: at episode 250 of a longer run).
        "point_mass": TaskSettings(100, 1, n_episodes=100, env_kwargs=dict(goal_change_episode=50)),
        "point_mass_goal": TaskSettings(100, 1, n_episodes=100, env_kwargs=dict(goal_change_episode=50)),
        # Validation of exploration on two sparse dm_control tasks the thesis does not use: 1000 raw steps,
        # action repeat 4 (250 decisions), 10 episodes.
        "cartpole_sparse": TaskSettings(episode_steps=1000, action_repeat=4, n_episodes=10),
        "reacher_hard": TaskSettings(episode_steps=1000, action_repeat=4, n_episodes=10),
        # The original code's 1000 raw steps, action repeat 4 (250 decisions); 20 episodes cover claim 3's
        # "asymptote in about 20 episodes".
        "cup_catch": TaskSettings(episode_steps=1000, action_repeat=4, n_episodes=20),
        # 400 raw steps (each 5 MuJoCo frames), action repeat 4: 100 decisions; 35 episodes as Fig. 3.3C.
        "ant_maze": TaskSettings(episode_steps=400, action_repeat=4, n_episodes=35),
    },
    hyperparameters={
        "aif": _CPU_AIF,
        "aif@mountain_car": _FAR_GOAL,
        # Random seed episodes before the first plan, as the original code (5 of 100 on Half-Cheetah; 3 of
        # this profile's 20 Cup Catch episodes, against the original's 5 of 50).
        "aif@cup_catch": dict(info_weight=0.1, horizon=12, learning_starts=3 * 250),
        "aif@half_cheetah_run": dict(info_weight=0.1, horizon=15, learning_starts=5 * 50),
        "aif@half_cheetah_flip": dict(info_weight=0.1, horizon=15, learning_starts=5 * 50),
        "sac": {},
        "sac_zoo@mountain_car": _ZOO_SAC,
        "random": _RANDOM,
        "chi": _CPU_CHI,
        "chi@half_cheetah_run": dict(learning_starts=5 * 50),
        # Adaptive compute (§6.2.6): stop once successive iterates differ by < 5 / n_candidates per dim.
        "chi_es": {**_CPU_CHI, "kl_tol": 5 / _CPU_CHI["n_candidates"]},
        # CEM-MPC plans with CHI's model sizes and budget, CEM instead of a SAC prior.
        "cem_mpc": {**_model_only(_CPU_CHI), "top_k": 20},
        "cem_mpc@half_cheetah_run": dict(learning_starts=5 * 50),
    },
)

#: The field's budget: 100k env steps after action repeat in 1000-step episodes, evaluated and checkpointed
#: every 10k env steps (10 episodes); the thesis profile runs the same budget at the thesis' sizes.
_STANDARD_TASKS = {
    f"standard@{task}": TaskSettings(
        episode_steps=1000, action_repeat=repeat, n_episodes=100, eval_every=10_000, checkpoint_every=10_000
    )
    for task, repeat in (("cheetah_run", 2), ("walker_walk", 2), ("cup_catch", 2), ("half_cheetah", 1))
}

#: rl-baselines3-zoo's tuned SAC for HalfCheetah-v4 (its hyperparams/sac.yml, ``mujoco-defaults``): SB3's
#: defaults with 10000 random steps before learning; the zoo has no DMC entries.
_ZOO_SAC_HALF_CHEETAH = dict(learning_starts=10_000)

_THESIS_CHI = dict(
    ensemble_size=5,
    horizon=30,
    n_candidates=700,
    n_iterations=7,
    n_epochs=100,
    policy_kwargs=dict(model_net_arch=[400, 400, 400], reward_net_arch=[400, 400]),
)

#: The original code's per-task values (thesis §3.4.7): ensemble, hidden width (3 ensemble layers, 2 reward
#: layers of that width), horizon, iterations, candidates/top, epochs, action repeat, info weight.
THESIS = Profile(
    name="thesis",
    description="the thesis' hyperparameters (thesis §3.4.7, §6.2.5), sized for a GPU",
    device="auto",
    tasks={
        # Original code: 500 raw steps with action repeat 3; thesis text: 25 episodes.
        "mountain_car": TaskSettings(episode_steps=500, action_repeat=3, n_episodes=25),
        # Original code: 100 raw steps, action repeat 2, 100 episodes.
        "half_cheetah_run": TaskSettings(episode_steps=100, action_repeat=2, n_episodes=100),
        "half_cheetah_flip": TaskSettings(episode_steps=100, action_repeat=2, n_episodes=100),
        # Not in the table: the env's default length; 300 episodes span the reward change at 250 (Fig. 6.9).
        # Fig. 6.9 moves the goal at episode 250; here it moves at half the episodes, so 500 episodes.
        "point_mass": TaskSettings(100, 1, n_episodes=500, env_kwargs=dict(goal_change_episode=250)),
        "point_mass_goal": TaskSettings(100, 1, n_episodes=500, env_kwargs=dict(goal_change_episode=250)),
        "cartpole_sparse": TaskSettings(episode_steps=1000, action_repeat=4, n_episodes=20),
        "reacher_hard": TaskSettings(episode_steps=1000, action_repeat=4, n_episodes=20),
        # Original code: 1000 raw steps, action repeat 4; Fig. 3.2B spans 50 episodes.
        "cup_catch": TaskSettings(episode_steps=1000, action_repeat=4, n_episodes=50),
        # AntMaze_UMaze-v5's default 700 raw steps, action repeat 4; Fig. 3.3C: 35 episodes.
        "ant_maze": TaskSettings(episode_steps=700, action_repeat=4, n_episodes=35),
        **_STANDARD_TASKS,
    },
    hyperparameters={
        # Thesis §3.4.6 defaults: hidden 400, lr 1e-3, 100 epochs, horizon 30, 700/70, 7 iterations.
        "aif": dict(
            ensemble_size=5,
            horizon=30,
            n_candidates=700,
            top_k=70,
            n_iterations=7,
            n_epochs=100,
            learning_rate=1e-3,
            policy_kwargs=dict(net_arch=[400, 400, 400], reward_net_arch=[400, 400]),
        ),
        "aif@mountain_car": dict(
            **_FAR_GOAL,
            ensemble_size=25,
            horizon=30,
            n_iterations=5,
            n_candidates=500,
            top_k=50,
            info_weight=1.0,
            policy_kwargs=dict(net_arch=[200, 200, 200], reward_net_arch=[200, 200]),
        ),
        **{
            f"aif@{task}": dict(ensemble_size=15, horizon=15, n_iterations=7, info_weight=0.1)
            for task in ("half_cheetah_run", "half_cheetah_flip")
        },
        "aif@cup_catch": dict(
            ensemble_size=10,
            horizon=12,
            n_iterations=5,
            n_candidates=500,
            top_k=50,
            info_weight=0.1,
            policy_kwargs=dict(net_arch=[200, 200, 200], reward_net_arch=[200, 200]),
        ),
        "aif@ant_maze": dict(ensemble_size=15, horizon=30, n_iterations=7, n_epochs=200, info_weight=1.0),
        "sac": {},
        "sac_zoo@mountain_car": _ZOO_SAC,
        "sac_zoo@half_cheetah": _ZOO_SAC_HALF_CHEETAH,
        "random": _RANDOM,
        # Thesis §6.2.5 gives no sizes of its own; the §3.4.6 defaults (hidden 400, horizon 30, 700
        # candidates, 7 iterations, 100 epochs) for the model and planner, SB3's SAC defaults otherwise.
        "chi": _THESIS_CHI,
        "chi_es": {**_THESIS_CHI, "kl_tol": 5 / _THESIS_CHI["n_candidates"]},
        "cem_mpc": {**_model_only(_THESIS_CHI), "top_k": 70},
    },
)

_TEST_CHI = dict(
    ensemble_size=2,
    horizon=3,
    n_candidates=16,
    n_iterations=2,
    n_epochs=2,
    learning_starts=10,
    batch_size=16,
    buffer_size=1000,
    model_batch_size=32,
    policy_kwargs=dict(net_arch=[16], model_net_arch=[16], reward_net_arch=[16]),
)

#: Tiny agents and episodes for the test suite: seconds per job, no meaningful numbers.
TEST = Profile(
    name="test",
    description="tiny agents and 10-decision episodes, for the harness' own tests",
    device="cpu",
    tasks={
        "mountain_car": TaskSettings(episode_steps=30, action_repeat=3, n_episodes=30),
        "point_mass": TaskSettings(10, 1, n_episodes=4, env_kwargs=dict(goal_change_episode=2)),
        "point_mass_goal": TaskSettings(10, 1, n_episodes=4, env_kwargs=dict(goal_change_episode=2)),
        "cartpole_sparse": TaskSettings(episode_steps=20, action_repeat=4, n_episodes=2),
        "reacher_hard": TaskSettings(episode_steps=20, action_repeat=4, n_episodes=2),
        "half_cheetah_run": TaskSettings(episode_steps=20, action_repeat=2, n_episodes=3),
        "half_cheetah_flip": TaskSettings(episode_steps=20, action_repeat=2, n_episodes=3),
        "cup_catch": TaskSettings(episode_steps=40, action_repeat=4, n_episodes=3),
        "ant_maze": TaskSettings(episode_steps=40, action_repeat=4, n_episodes=3),
        # The standard suite's shape in miniature: evaluations and checkpoints every two episodes.
        **{
            f"standard@{task}": TaskSettings(
                episode_steps=20,
                action_repeat=repeat,
                n_episodes=8,
                eval_every=40,
                eval_episodes=2,
                checkpoint_every=40,
            )
            for task, repeat in (
                ("cheetah_run", 2),
                ("walker_walk", 2),
                ("cup_catch", 2),
                ("half_cheetah", 1),
            )
        },  # fmt: skip
    },
    hyperparameters={
        "aif@mountain_car": _FAR_GOAL,
        "aif": dict(
            ensemble_size=2,
            horizon=3,
            n_candidates=16,
            top_k=4,
            n_iterations=1,
            n_epochs=2,
            batch_size=32,
            policy_kwargs=dict(net_arch=[16], reward_net_arch=[16]),
        ),
        "sac": dict(learning_starts=10, batch_size=16, buffer_size=1000, policy_kwargs=dict(net_arch=[16])),
        "sac_zoo": {
            **_ZOO_SAC,
            "buffer_size": 1000,
            "batch_size": 16,
            "train_freq": 4,
            "gradient_steps": 2,
            "policy_kwargs": dict(log_std_init=-3.67, net_arch=[16]),
        },  # fmt: skip
        "random": _RANDOM,
        "chi": _TEST_CHI,
        "chi_es": {**_TEST_CHI, "kl_tol": 5 / _TEST_CHI["n_candidates"]},
        "cem_mpc": {**_model_only(_TEST_CHI), "top_k": 4, "batch_size": 32},
    },
)

STANDARD = Profile(
    name="standard",
    description="the field's budget: 100k env steps (after action repeat), eval and checkpoint every 10k",
    device="cpu",
    tasks=_STANDARD_TASKS,
    hyperparameters={
        # AIF and CHI at the cpu profile's sizes, 5 random episodes before the first plan (as there).
        "aif": {**_CPU_AIF, "info_weight": 0.1, "horizon": 15},
        "chi": _CPU_CHI,
        **{
            f"{family}@{task}": dict(learning_starts=5 * 1000 // repeat)
            for family in ("aif", "chi")
            for task, repeat in (
                ("cheetah_run", 2),
                ("walker_walk", 2),
                ("cup_catch", 2),
                ("half_cheetah", 1),
            )
        },
        "sac": {},
        "sac_zoo@half_cheetah": _ZOO_SAC_HALF_CHEETAH,
    },
)

PROFILES: dict[str, Profile] = {p.name: p for p in (CPU, THESIS, TEST, STANDARD)}
