"""AIF: the deep active-inference agent of thesis ch. 3 as a Stable-Baselines3 off-policy algorithm."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from aif_core import Objective, RewardFn
from aif_core.validation import check_int
from sb3_aif.aif.policies import PLANNER_ARGUMENTS, AIFPolicy, MlpPolicy
from sb3_aif.common.acting import PlannedActing
from sb3_aif.common.construction import (
    check_arguments,
    check_policy_kwargs,
    check_replay_buffer_class,
    resolve_policy_and_env,
)
from sb3_aif.common.model_learning import replay_returns

SelfAIF = TypeVar("SelfAIF", bound="AIF")

#: Constructor arguments that configure the policy; given through ``policy_kwargs`` they would be overwritten.
_POLICY_ARGUMENTS = ("objective", *PLANNER_ARGUMENTS)


class AIF(PlannedActing, OffPolicyAlgorithm):
    """Active inference: a probabilistic ensemble and CEM over expected free energy (Tschantz 2022, ch. 3).

    Each step plans an action sequence that maximises -F~_pi = sum_tau [info_weight * IG_tau -
    extrinsic_weight * KL_tau] (eq. 3.18) through the learned models and executes its first action.
    Learning (§3.4.6): random actions for ``learning_starts`` steps (default: the first episode), then after
    every ``train_freq`` the ensemble and the reward model are fitted on the whole replay buffer (by
    default until a held-out 10% stops improving, continuing from the last fit's weights: the Notes of the
    AIF docs page say why these defaults depart from the thesis' 100 epochs from scratch); actions are
    planned once the models have been fitted.

    ``AIF("MlpPolicy", env)``, the shorthand ``AIF(env)`` and env ids (``AIF("Pendulum-v1")``) all work.

    :param policy: "MlpPolicy" or a policy class; an env or env id here is the shorthand ``AIF(env)``.
    :param env: the environment (Box actions of any shape with finite bounds, flat Box observations), or its
        id.
    :param objective: "feef" (eq. 3.18, default), "efe" (eq. 3.13), "reward", "variance", "info"
        (reward-free exploration) or "random" (ch. 3.5 baselines); see :class:`aif_core.Objective`.
    :param info_weight: weight of the information gain (or, for "variance", of the output variance).
    :param extrinsic_weight: weight of the extrinsic term.
    :param preferred_reward: mean of the preference prior p^Phi(o_r), the task's maximum reward (§3.4.5
        "Global prior"); None scores the expected reward instead (thesis eq. 3.13-3.18, dense rewards).
    :param preferred_reward_std: standard deviation of the preference prior (thesis: 1).
    :param ig_estimator: "kl" (default), "bhattacharyya", "renyi" or "knn" (the original code's); see
        :mod:`aif_core.objectives`.
    :param ig_variance_floor: variance, in the ensemble's normalised units, added to every member's
        prediction before the information gain is estimated, so that it measures disagreement against a
        fixed resolution (see :class:`aif_core.Objective`); 0: none (the thesis).
    :param ig_dims: the observation dimensions whose information gain is measured (e.g. a robot's position,
        so that the gain pays for new places, not new joint motions), or None: all (the thesis).
    :param ensemble_size: members of the transition ensemble (thesis: 5 samples of q(theta); original
        code 10-25 per task).
    :param horizon: planning horizon H (thesis: 30).
    :param n_candidates: CEM candidates N (thesis: 700).
    :param top_k: CEM elites M (thesis: 70).
    :param n_iterations: CEM iterations I (thesis: 7).
    :param n_particles: particles P per candidate, the scores averaged over them; None: one per member
        (``propagation`` "ts"/"mean") or 1 ("mixture").
    :param momentum: CEM momentum in [0, 1).
    :param min_std: floor of CEM's refitted spread, so that q never collapses onto one sequence.
    :param keep_elites: share of the candidates replaced at each CEM iteration by the last iteration's best
        elites (iCEM), in [0, 1).
    :param propagation: how particles move through the ensemble: "mixture" (the thesis: a new member each
        step), "ts" (each particle keeps one member, PETS' trajectory sampling) or "mean" (each keeps one
        member's mean); see :mod:`aif_core.rollout`. With "ts"/"mean", ``n_particles`` must be a multiple of
        ``ensemble_size``.
    :param n_epochs: model training epochs per fit (thesis: 100); the most, with ``patience``.
    :param learning_rate: Adam learning rate of the model fits (thesis: 1e-3), or a schedule.
    :param batch_size: minibatch size of the model fits.
    :param holdout_ratio: share of the data held out to keep each member's best epoch; 0 (thesis) trains
        for exactly ``n_epochs``.
    :param cold_start: re-initialise the models before every fit (thesis §3.4.6 "cold start"); False
        continues from the last fit's weights.
    :param patience: end a fit after this many epochs without a 1% gain in any member's held-out error
        (needs ``holdout_ratio > 0``); ``n_epochs`` is then the most. None: always ``n_epochs``.
    :param reward_next_state: learn the reward as a function of (s_t, a_t, s_{t+1}), the state reached,
        and score it on the imagined next state; False: of (s_t, a_t).
    :param n_elites: of the ``ensemble_size`` members trained, the ``n_elites`` best on the held-out split
        predict (PETS/MBPO's elites; needs ``holdout_ratio > 0``); None: all.
    :param compile_rollout: run the imagined rollout of "ts"/"mean" particles (the whole horizon) through
        ``torch.compile`` (:class:`aif_core.CompiledRollout`): the same scores up to float rounding, faster
        once compiled. True: always; False: never; "auto": from the first ``learn`` by whose end the model
        will have planned :data:`aif_core.compiled.AUTO_COMPILE_PLANS` times (about the plans that repay a
        compile with cold caches at the cpu profile's sizes; never for the mixture, which has no compiled
        form). Compiling takes 15-105 s at the first plan; a later process loads the compiled graph from
        disk in about a second (the docs' performance guide has the measurements and the cache's place).
        Falls back to the eager rollout, with a warning, where compilation is unavailable.
    :param matmul_dtype: ``"bfloat16"`` or ``"float16"``: the planner's matmuls (ensemble and learned
        reward model) in that precision, states and scores in float32 (:mod:`aif_core.precision`); several
        times faster on GPUs and on CPUs with AMX at the thesis' model sizes, slower where the matmuls are
        small or the hardware lacks it (the docs' performance guide has the measurements). None:
        float32.
    :param buffer_size: replay buffer size.
    :param learning_starts: steps of random actions before the first fit; None: the first episode.
    :param train_freq: how often the models are fitted: ``(1, "episode")`` (thesis), an int of steps or a
        ``(n, "step" | "episode")`` tuple. With several envs SB3 only collects by steps: an episode
        frequency is then converted to ``n * episode length`` steps, read from the env's spec.
    :param reward_window: fit the reward model on each env's ``reward_window`` newest steps only (the
        ensemble still on the whole buffer), or None: all. Where the reward function changes but the
        observation does not say so (the point mass whose goal moves), the rows from before the change
        contradict those after it; outside the window they no longer count.
    :param reward_fn: a known reward ``fn(s, a, s_next) -> r`` on torch tensors in place of the learned
        reward model (thesis §3.4.5), or None.
    :param terminal_value: add a learned value of the imagined final state, V(s_H), to each trajectory's
        extrinsic sum: the discounted sum of the objective's per-step extrinsic values past the horizon
        (for FEEF, -KL of eq. 3.18 per step), regressed after every model fit on the Monte Carlo returns of
        the replay buffer's real rewards (:mod:`aif_core.value`). It lets the plan head for a goal further
        away than ``horizon`` steps; the objective's weights are unchanged. False (the thesis): the plain
        H-step sum.
    :param gamma: the discount of that value (used only with ``terminal_value``).
    :param value_expectile: the expectile tau of the returns that the value regresses (used only with
        ``terminal_value``); 1/2, the default, is their mean. The returns are the behaviour's, mostly
        exploring; tau > 1/2 leans toward the best of them (IQL's in-sample value), optimism that the
        bootstrapped tails then carry from fit to fit.
    :param action_noise: optional SB3 action noise added to planned actions while learning.
    :param replay_buffer_class: SB3's replay buffer class: None (``ReplayBuffer``) or a ``ReplayBuffer``
        subclass that keeps its arrays; others raise ``ValueError`` (the model fits read every stored
        transition, :func:`sb3_aif.common.model_learning.replay_transitions`).
    :param replay_buffer_kwargs: its keyword arguments.
    :param optimize_memory_usage: SB3's memory-efficient buffer (with
        ``replay_buffer_kwargs=dict(handle_timeout_termination=False)``, as SB3 requires); its episode-end
        rows, whose next state is not stored, are left out of the model fits.
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: tensorboard log folder, or None.
    :param policy_kwargs: policy arguments: ``net_arch`` (ensemble hidden sizes, a list, default
        [200, 200, 200]), ``reward_net_arch`` (default [200, 200]), ``activation_fn``, ``optimizer_class``
        and ``optimizer_kwargs`` (of the model fits; default Adam).
    :param verbose: 0 silent, 1 info, 2 debug.
    :param seed: seed of Python, NumPy and torch (planning draws from torch's generator).
    :param device: torch device, "auto" picks CUDA where available.
    :param _init_setup_model: build the networks at construction (SB3 convention).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: AIFPolicy

    def __init__(
        self,
        policy: str | type[AIFPolicy] | GymEnv = "MlpPolicy",
        env: GymEnv | str | None = None,
        objective: str = "feef",
        info_weight: float = 1.0,
        extrinsic_weight: float = 1.0,
        preferred_reward: float | None = None,
        preferred_reward_std: float = 1.0,
        ig_estimator: str = "kl",
        ig_variance_floor: float = 0.3,
        ig_dims: Sequence[int] | None = None,
        ensemble_size: int = 5,
        horizon: int = 30,
        n_candidates: int = 700,
        top_k: int = 70,
        n_iterations: int = 7,
        n_particles: int | None = None,
        momentum: float = 0.0,
        min_std: float = 0.0,
        keep_elites: float = 0.0,
        propagation: str = "mean",
        n_epochs: int = 100,
        learning_rate: float | Schedule = 1e-3,
        batch_size: int = 64,
        holdout_ratio: float = 0.1,
        cold_start: bool = False,
        patience: int | None = 5,
        reward_next_state: bool = True,
        n_elites: int | None = None,
        compile_rollout: bool | str = "auto",
        matmul_dtype: str | None = None,
        buffer_size: int = 1_000_000,
        learning_starts: int | None = None,
        train_freq: int | tuple[int, str] = (1, "episode"),
        reward_fn: RewardFn | None = None,
        reward_window: int | None = None,
        terminal_value: bool = False,
        gamma: float = 0.99,
        value_expectile: float = 0.5,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        given = locals()
        policy, env = resolve_policy_and_env(
            type(self).__name__, self.policy_aliases, policy, env, verbose, _init_setup_model
        )
        check_policy_kwargs(type(self).__name__, policy_kwargs, _POLICY_ARGUMENTS)
        check_replay_buffer_class(type(self).__name__, replay_buffer_class)
        self.objective_config = Objective(
            objective, info_weight, extrinsic_weight, preferred_reward, preferred_reward_std, ig_estimator,
            ig_variance_floor, None if ig_dims is None else tuple(ig_dims),
        )  # fmt: skip
        check_arguments(
            self.objective_config,
            ensemble_size,
            n_epochs,
            holdout_ratio,
            counts=dict(buffer_size=buffer_size, batch_size=batch_size),
            learning_rates=dict(learning_rate=learning_rate),
            train_freqs=dict(train_freq=train_freq),
            patience=patience,
            n_elites=n_elites,
        )
        if not 0.0 < value_expectile < 1.0:
            raise ValueError(f"value_expectile must be in (0, 1), got {value_expectile}")
        super().__init__(
            policy,
            env,
            learning_rate,
            gamma=gamma,
            buffer_size=buffer_size,
            learning_starts=0 if learning_starts is None else learning_starts,
            batch_size=batch_size,
            train_freq=train_freq,
            gradient_steps=1,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            policy_kwargs=dict(policy_kwargs or {}),  # a copy: _setup_model adds the planner arguments
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            sde_support=False,
        )
        for name in PLANNER_ARGUMENTS:
            setattr(self, name, given[name])
        self.n_epochs = n_epochs
        self.holdout_ratio = holdout_ratio
        self.cold_start = cold_start
        self.patience = patience
        if reward_window is not None:
            check_int("reward_window", reward_window)
        self.reward_window = reward_window
        self.value_expectile = value_expectile
        #: Number of model fits so far; actions are random until the first.
        self.n_model_fits = 0
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self.policy_kwargs.update(
            {name: getattr(self, name) for name in PLANNER_ARGUMENTS}, objective=self.objective_config
        )
        super()._setup_model()
        if self.n_envs > 1 and self.train_freq.unit.value == "episode":
            self.train_freq = (self.train_freq.frequency * self._episode_steps(), "step")
            self._convert_train_freq()

    def _episode_steps(self) -> int:
        """Decisions per episode, from the env's spec, for turning an episode train_freq into steps."""
        spec = self.env.get_attr("spec", [0])[0] if self.env is not None else None
        steps = getattr(spec, "max_episode_steps", None)
        if not steps:
            raise ValueError(
                "with n_envs > 1 SB3 collects by steps, and the episode length could not be read from the "
                "env's spec: pass train_freq=(n, 'step')"
            )
        return int(steps)

    def _episode_counted_frequencies(self) -> list[tuple[str, Any, str]]:
        if self.train_freq.unit.value != "episode":
            return []
        return [("train_freq", (self.train_freq.frequency, "episode"), "the models were not fitted in it")]

    def _random_until(self, learning_starts: int) -> int:
        # Random actions until the models have been fitted once (and learning_starts has passed).
        if self.n_model_fits == 0 or not self.objective_config.plans:
            return self.num_timesteps + 1
        return learning_starts

    def _on_dones(self, dones: np.ndarray) -> None:
        self.policy.reset_plans(th.as_tensor(dones, dtype=th.bool))

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """Fit the ensemble and the reward model on the whole replay buffer (``gradient_steps`` is unused:
        one call is one fit of ``n_epochs``)."""
        if not self.objective_config.plans:
            return
        self.policy.set_training_mode(True)
        learning_rate = self.lr_schedule(self._current_progress_remaining)
        self._fit_world_models(batch_size, learning_rate)
        if self.policy.value_model is not None:
            self._fit_value(batch_size, learning_rate)
        self.policy.set_training_mode(False)
        self.n_model_fits += 1
        self.logger.record("train/n_model_fits", self.n_model_fits)

    def _fit_value(self, batch_size: int, learning_rate: float) -> None:
        """Fit ``policy.value_model`` to the discounted extrinsic returns of the whole replay buffer
        (:func:`sb3_aif.common.model_learning.replay_returns`), with the model fits' settings."""
        policy = self.policy
        fitted = policy.value_model if policy.value_fits > 0 else None
        states, returns = replay_returns(
            self.replay_buffer, policy.objective, self.gamma, self.device, self._vec_normalize_env, fitted
        )
        fit = policy.value_model.fit(
            states, returns, n_epochs=self.n_epochs, batch_size=batch_size, learning_rate=learning_rate,
            holdout_ratio=self.holdout_ratio, cold_start=self.cold_start, patience=self.patience,
            make_optimizer=policy.make_model_optimizer, expectile=self.value_expectile,
        )  # fmt: skip
        policy.value_fits += 1
        self.logger.record("train/value_loss", fit.train_loss)
        if fit.holdout_mse is not None:
            self.logger.record("train/value_holdout_mse", fit.holdout_mse)

    def learn(
        self: SelfAIF,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int = 1,
        tb_log_name: str = "AIF",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfAIF:
        """Collect ``total_timesteps`` env steps, fitting the models and planning every action (see the
        class docstring).

        :param total_timesteps: env steps to collect.
        :param callback: SB3 callback(s) called at every step.
        :param log_interval: episodes between log dumps (1: every episode, as for ``CHI`` and
            ``DiscreteAIF``).
        :param tb_log_name: name of the TensorBoard run.
        :param reset_num_timesteps: start the step count (and a new TensorBoard run) from zero.
        :param progress_bar: show a tqdm/rich progress bar.
        :return: the trained model.
        """
        return super().learn(
            total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar
        )
