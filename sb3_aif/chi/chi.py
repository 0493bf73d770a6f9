"""CHI: control as hybrid inference (thesis §6.2) as a Stable-Baselines3 SAC whose actions are planned."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule, TrainFrequencyUnit

from aif_core import Objective, RewardFn
from aif_core.distillation import plan_distillation_loss, plan_distillation_nll
from aif_core.validation import check_int, check_nonnegative
from sb3_aif.chi.policies import PLANNER_ARGUMENTS, CHIPolicy, MlpPolicy
from sb3_aif.common.acting import PlannedActing
from sb3_aif.common.construction import (
    check_arguments,
    check_policy_kwargs,
    check_replay_buffer_class,
    check_train_freq,
    resolve_policy_and_env,
)

SelfCHI = TypeVar("SelfCHI", bound="CHI")

#: What the actor learns from the plans with ``distill_weight > 0``.
DISTILL_LOSSES = ("nll", "mse")
#: Constructor arguments that configure the policy; given through ``policy_kwargs`` they would be overwritten.
_POLICY_ARGUMENTS = ("objective", *PLANNER_ARGUMENTS)
#: ``policy_kwargs`` of the model part, dropped when exporting to a plain SAC.
_MODEL_POLICY_KWARGS = (
    *_POLICY_ARGUMENTS,
    "model_net_arch",
    "reward_net_arch",
    "model_activation_fn",
    "model_optimizer_class",
    "model_optimizer_kwargs",
)


class CHI(PlannedActing, SAC):
    """Control as hybrid inference (Tschantz 2022, §6.2): SAC is amortised inference, a model-based
    mirror-descent planner is iterative inference, and the first sets the initial conditions of the second.

    Acting (Algorithm 3): the SAC actor is rolled through the learned ensemble from the current state for
    H steps (eq. 6.25); the mean and spread of its squashed Gaussian at every imagined state (moment-matched,
    :mod:`aif_core.priors`) initialise the planner's diagonal Gaussian over the sequence; up to
    ``n_iterations`` mirror-descent refits (eq. 6.22, weights exp(R_k / beta) q(a_k)^-kappa in log space)
    follow, and the first mean action is executed. Early stopping (``kl_tol``, ``std_tol``) is described in
    :class:`sb3_aif.chi.policies.CHIPolicy`.

    Learning: SAC learns from the real transitions in the replay buffer exactly as SB3's SAC does (its
    ``train`` runs unchanged). The ensemble and the reward model are fitted by ``aif_core.training`` on the
    same buffer, all of it, after SAC's updates in ``train`` whenever ``model_train_freq`` has elapsed (and
    at the first call). Actions are uniformly random until ``learning_starts`` and until the first model fit,
    then planned.

    Every argument of SB3's ``SAC`` keeps SAC's meaning, default and position; ``learning_rate`` and
    ``batch_size`` are SAC's, the model's are ``model_learning_rate`` and ``model_batch_size``.
    ``CHI("MlpPolicy", env)``, the shorthand ``CHI(env)`` and env ids work.

    :param policy: "MlpPolicy" or a :class:`CHIPolicy` subclass; an env or env id here is the shorthand.
    :param env: the environment (Box actions of any shape with finite bounds, flat Box observations), or its
        id.
    :param learning_rate: SAC's learning rate, or a schedule.
    :param buffer_size: replay buffer size.
    :param learning_starts: steps of uniformly random actions before SAC (and the models) learn.
    :param batch_size: SAC's minibatch size.
    :param tau: SAC's soft target update coefficient.
    :param gamma: SAC's discount factor.
    :param train_freq: SAC's update frequency: an int of steps or a ``(n, "step" | "episode")`` tuple.
    :param gradient_steps: SAC's gradient steps per update (-1: as many as steps collected). With 0, SAC's
        ``train`` is never called, so neither are the model fits.
    :param action_noise: optional SB3 action noise added to the executed (planned) actions.
    :param replay_buffer_class: SAC's replay buffer class (None: chosen by SB3); as for AIF, a
        ``ReplayBuffer`` subclass that keeps its arrays, since the model fits read them.
    :param replay_buffer_kwargs: its keyword arguments.
    :param optimize_memory_usage: SB3's memory-efficient buffer; its episode-end rows, whose next state is
        not stored, are left out of the model fits.
    :param n_steps: SAC's n-step returns (the model is always fitted on one-step transitions).
    :param ent_coef: SAC's entropy coefficient, "auto" to learn it.
    :param target_update_interval: SAC's target update interval.
    :param target_entropy: SAC's target entropy.
    :param use_sde: gSDE for SAC's actor; the planner's spread is then the state-dependent std.
    :param sde_sample_freq: SAC's gSDE noise resampling frequency.
    :param use_sde_at_warmup: SAC's gSDE during warm-up (then the actor acts until the first model fit).
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: tensorboard log folder, or None.
    :param policy_kwargs: SAC's policy arguments (``net_arch``, ``activation_fn``, ``log_std_init``, ...) and
        the model's: ``model_net_arch`` (ensemble hidden sizes, default [200, 200, 200]),
        ``reward_net_arch`` (default [200, 200]), ``model_activation_fn`` (default SiLU),
        ``model_optimizer_class`` (default Adam) and ``model_optimizer_kwargs``.
    :param verbose: 0 silent, 1 info, 2 debug.
    :param seed: seed of Python, NumPy and torch (planning draws from torch's generator).
    :param device: torch device, "auto" picks CUDA where available.
    :param objective: the planner's score: "reward" (default; the expected return R_k, eq. 6.23),
        "feef" / "efe" (with ``info_weight > 0`` the information gain is added, making CHI an
        active-inference agent too), "variance" or "info"; see :class:`aif_core.Objective`.
    :param info_weight: weight of the information gain (or, for "variance", of the output variance).
    :param extrinsic_weight: weight of the extrinsic term.
    :param preferred_reward: mean of the preference prior for "feef"/"efe", or None for the expected reward.
    :param preferred_reward_std: standard deviation of the preference prior.
    :param ig_estimator: "kl" (default), "bhattacharyya", "renyi" or "knn"; see :mod:`aif_core.objectives`.
    :param ig_variance_floor: variance added to the members' predictions before the information gain is
        estimated (:class:`aif_core.Objective`); 0: none.
    :param ig_dims: the observation dimensions whose information gain is measured, or None: all.
    :param ensemble_size: members of the transition ensemble.
    :param horizon: planning horizon H.
    :param n_candidates: sequences K per iteration.
    :param n_iterations: most mirror-descent iterations I per step.
    :param n_particles: trajectory samples P per sequence in the expectation of eq. 6.23; None: one per
        member (``propagation`` "ts"/"mean") or 1 ("mixture").
    :param kappa: entropy weight kappa of eq. 6.22 (0: MPPI).
    :param beta: inverse step size beta of eq. 6.22 (> 0): weights exp(R_k / beta), in return units. Alone
        (``relative_beta=0``) it must be set on the scale of the imagined-return differences between
        candidates: far below them the weights pick one candidate and the plan collapses onto it (on
        Half-Cheetah run, beta=1 did; see the Notes of the CHI docs page).
    :param momentum: share of the previous mean and std kept at each refit.
    :param kl_tol: stop iterating once KL(q_i || q_{i-1}) per dimension is below this; None: never. Keep it
        well above the sampling floor 1 / n_candidates (e.g. 5 / n_candidates).
    :param std_tol: skip iterating where the mean amortised spread is below this; None: never.
    :param relative_beta: c >= 0: the mirror-descent temperature is max(beta, c x the standard deviation of
        the candidates' scores) at each iteration, so the weights never collapse onto one candidate
        whatever the reward's scale, while beta stays the return difference below which candidates count
        as equal (:class:`aif_core.SequencePlanner`); 0: the thesis' plain beta.
    :param keep_elites: share of the candidates replaced at each iteration by the last iteration's best.
    :param proposal: the planner's initial q: "amortised" (CHI: SAC's actor rolled through the model,
        eq. 6.25) or "previous" (no prior: the last plan shifted by a step with the planner's initial
        spread of 1, N(0, 1) at each episode's start; the thesis' MPC baseline of §6.2.5, which is CHI's
        iterative component alone; SAC still learns but never proposes) or "mixture" (the first iteration
        draws ``proposal_share`` of its candidates from the shifted previous plan, the rest from the
        amortised prior: the scores decide which proposal the plan follows, TD-MPC2's practice of mixing
        policy and warm-started samples).
    :param proposal_share: with "mixture", the share of the first iteration's candidates drawn from the
        shifted previous plan, in (0, 1]; the default 0.9 leaves a tenth to the actor, as TD-MPC2 mixes a
        few policy samples into many (the docs' CHI notes give the measurement).
    :param propagation: "mixture", "ts" or "mean" particles (:mod:`aif_core.rollout`); with "ts"/"mean",
        ``n_particles`` must be a multiple of ``ensemble_size``.
    :param terminal_value: add SAC's value of the imagined final state, min_i Q_i(s_H, actor mean), after
        the horizon, and discount the imagined rewards by ``gamma`` (the thesis' closing remark on CHI;
        TD-MPC's practice). True needs ``objective="reward"``; the default "auto" turns it on with that
        objective and a proposal that asks the actor, and off otherwise, so that ``proposal="previous"``
        stays the planner without SAC (the docs' CHI notes give the measurement).
    :param n_epochs: model training epochs per fit (thesis: 100); the most, with ``patience``.
    :param model_learning_rate: Adam learning rate of the model fits (thesis: 1e-3), or a schedule.
    :param model_batch_size: minibatch size of the model fits.
    :param holdout_ratio: share of the data held out to keep each member's best epoch; 0 trains for exactly
        ``n_epochs``.
    :param cold_start: re-initialise the models before every fit (thesis §3.4.6); False continues from the
        last fit's weights.
    :param patience: end a fit after this many epochs without a 1% gain in any member's held-out error
        (needs ``holdout_ratio > 0``); None: always ``n_epochs``.
    :param reward_next_state: learn the reward as a function of (s_t, a_t, s_{t+1}); False: of (s_t, a_t).
    :param n_elites: of the ``ensemble_size`` members trained, the ``n_elites`` best on the held-out split
        predict (PETS/MBPO's elites; needs ``holdout_ratio > 0``); None: all.
    :param compile_rollout: run the imagined rollout of "ts"/"mean" particles (the whole horizon), and the
        actor's rollout through the model for the prior (eq. 6.25), through ``torch.compile``
        (:class:`aif_core.CompiledRollout`): the same scores and prior up to float rounding, faster once
        compiled. True: always; False: never; "auto": from the first ``learn`` by whose end the model will
        have planned :data:`aif_core.compiled.AUTO_COMPILE_PLANS` times (about the plans that repay a compile
        with cold caches at the cpu profile's sizes; never for the mixture, which has no compiled form).
        Compiling takes 15-105 s at the first plan; a later process loads both graphs from disk, a first plan
        of about a second (the prior's file needs an actor without gSDE on flat states,
        :class:`sb3_aif.chi.policies.ActorMoments`; the docs' performance guide has the measurements and
        the cache's place). Each falls back to its eager form, with a warning, where compilation is
        unavailable.
    :param matmul_dtype: ``"bfloat16"`` or ``"float16"``: the planner's matmuls in that precision, as for
        :class:`sb3_aif.AIF` (the ensemble and the learned reward model; SAC's networks stay float32). None:
        float32.
    :param model_train_freq: how often the models are refitted: ``(1, "episode")`` (default, as the thesis'
        model-based agents), an int of steps, or ``(n, "step" | "episode")``; episodes of all envs count.
    :param reward_window: fit the reward model on each env's ``reward_window`` newest steps only (the
        ensemble still on the whole buffer), or None: all. Where the reward function changes but the
        observation does not say so (the point mass whose goal moves), the rows from before the change
        contradict those after it; outside the window they no longer count.
    :param distill_weight: w >= 0: SAC's actor loss also regresses the actor's mean action toward the
        actions the planner executed, w x mean|Q| x mean (mu(s) - a)^2 on a batch of the planned rows of the
        replay buffer (:func:`aif_core.distillation.plan_distillation_loss`; the amortised half learning
        to shortcut the iterative one, as hybrid predictive coding's bottom-up predictions do, thesis §6.1).
        Added to SAC's own actor loss in the same optimiser step, so SAC's update is otherwise unchanged;
        the rows of the random warm-up are left out, action noise is part of the target. 0: SAC's actor
        learns from rewards alone (the thesis' CHI).
    :param distill_loss: with ``distill_weight > 0``, what the actor learns from the plans: ``"nll"`` (the
        negative log-likelihood of the planned actions under the actor's moment-matched Gaussian, the one
        that initialises the plan: its mean and its spread, which then grows where the plans move away from
        the actor, :func:`aif_core.distillation.plan_distillation_nll`) or ``"mse"`` (the squared error of
        its mean action alone).
    :param reward_fn: a known reward ``fn(s, a, s_next) -> r`` on torch tensors in place of the learned
        reward model, or None.
    :param _init_setup_model: build the networks at construction (SB3 convention).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: CHIPolicy

    def __init__(
        self,
        policy: str | type[CHIPolicy] | GymEnv = "MlpPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        objective: str = "reward",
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
        n_iterations: int = 7,
        n_particles: int | None = None,
        kappa: float = 0.0,
        beta: float = 1.0,
        momentum: float = 0.0,
        kl_tol: float | None = None,
        std_tol: float | None = None,
        relative_beta: float = 1.0,
        keep_elites: float = 0.0,
        proposal: str = "mixture",
        proposal_share: float = 0.9,
        propagation: str = "mean",
        terminal_value: bool | str = "auto",
        n_epochs: int = 100,
        model_learning_rate: float | Schedule = 1e-3,
        model_batch_size: int = 64,
        holdout_ratio: float = 0.1,
        cold_start: bool = False,
        patience: int | None = 5,
        reward_next_state: bool = True,
        n_elites: int | None = None,
        compile_rollout: bool | str = "auto",
        matmul_dtype: str | None = None,
        model_train_freq: int | tuple[int, str] = (1, "episode"),
        reward_fn: RewardFn | None = None,
        reward_window: int | None = None,
        distill_weight: float = 0.0,
        distill_loss: str = "nll",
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
        if not self.objective_config.plans:
            raise ValueError("CHI plans every action: the 'random' objective is not available")
        check_arguments(
            self.objective_config,
            ensemble_size,
            n_epochs,
            holdout_ratio,
            counts=dict(buffer_size=buffer_size, batch_size=batch_size, model_batch_size=model_batch_size),
            learning_rates=dict(learning_rate=learning_rate, model_learning_rate=model_learning_rate),
            train_freqs=dict(train_freq=train_freq, model_train_freq=model_train_freq),
            patience=patience,
            n_elites=n_elites,
        )
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise,
            replay_buffer_class,
            replay_buffer_kwargs,
            optimize_memory_usage,
            n_steps,
            ent_coef,
            target_update_interval,
            target_entropy,
            use_sde,
            sde_sample_freq,
            use_sde_at_warmup,
            stats_window_size,
            tensorboard_log,
            # A copy: the model arguments are added to it in _setup_model, not to the caller's dict.
            dict(policy_kwargs or {}),
            verbose,
            seed,
            device,
            _init_setup_model=False,
        )
        for name in PLANNER_ARGUMENTS:
            setattr(self, name, given[name])
        self.n_epochs = n_epochs
        self.model_learning_rate = model_learning_rate
        self.model_batch_size = model_batch_size
        self.holdout_ratio = holdout_ratio
        self.cold_start = cold_start
        self.patience = patience
        if reward_window is not None:
            check_int("reward_window", reward_window)
        self.reward_window = reward_window
        self.distill_weight = check_nonnegative("distill_weight", distill_weight)
        if distill_loss not in DISTILL_LOSSES:
            raise ValueError(f"unknown distill_loss {distill_loss!r}; choose one of {DISTILL_LOSSES}")
        self.distill_loss = distill_loss
        # The replay buffer's first row of planned actions (None until the first model fit), and whether
        # SAC's actor step now adds the distillation term (only inside train).
        self._planned_rows_from: int | None = None
        self._distilling = False
        self._distill_losses: list[float] = []
        self.model_train_freq = check_train_freq("model_train_freq", model_train_freq)
        # Step and episode counts at the last model fit, for model_train_freq.
        self._model_fit_timestep = 0
        self._model_fit_episode = 0
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self.policy_kwargs.update(
            {name: getattr(self, name) for name in PLANNER_ARGUMENTS}, objective=self.objective_config
        )
        super()._setup_model()
        # The distillation term joins SAC's actor loss in its optimiser step: its gradient is added to the
        # one SAC's loss left, just before the step (SAC's train is run unchanged).
        self.actor.optimizer.register_step_pre_hook(self._add_distillation_gradient)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_distilling", "_distill_losses"]

    def _add_distillation_gradient(self, *_: Any) -> None:
        if not self._distilling:
            return
        buffer = self.replay_buffer
        assert buffer is not None and self._planned_rows_from is not None
        if buffer.full:
            batch = buffer.sample(self.batch_size, env=self._vec_normalize_env)
        else:
            rows = np.random.randint(self._planned_rows_from, buffer.pos, size=self.batch_size)
            batch = buffer._get_samples(rows, env=self._vec_normalize_env)
        # One pass of the actor: its squashed mean is its deterministic action, and the critic's scale is
        # read there.
        mean, std = self.policy.policy_moments(batch.observations)
        actions = th.tanh(mean)
        with th.no_grad():
            q_values = self.policy.min_q(batch.observations, actions)
        if self.distill_loss == "nll":
            loss = plan_distillation_nll(mean, std, batch.actions, q_values, self.distill_weight)
        else:
            loss = plan_distillation_loss(actions, batch.actions, q_values, self.distill_weight)
        loss.backward()
        self._distill_losses.append(loss.item())

    @property
    def n_model_fits(self) -> int:
        """Model fits so far (kept by the policy); actions are random until the first."""
        return int(self.policy.n_model_fits)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # The fit count is saved as a torch variable (like SAC's log_ent_coef), not among the weights.
        state_dicts, variables = super()._get_torch_save_params()
        return state_dicts, [*variables, "policy.n_model_fits"]

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if reset_num_timesteps:
            # SB3 restarts its step and episode counters; model_train_freq counts from there.
            self._model_fit_timestep = self._model_fit_episode = 0
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def _episode_counted_frequencies(self) -> list[tuple[str, Any, str]]:
        out = []
        if self.train_freq.unit == TrainFrequencyUnit.EPISODE:
            freq = (self.train_freq.frequency, "episode")
            out.append(("train_freq", freq, "SAC and the models were not updated in it"))
        if self.model_train_freq[1] == TrainFrequencyUnit.EPISODE.value and self.n_model_fits > 0:
            out.append(("model_train_freq", self.model_train_freq, "the models were not refitted in it"))
        return out

    def _random_until(self, learning_starts: int) -> int:
        # Random warm-up also lasts until the models have been fitted once (when actions are planned).
        if self.n_model_fits == 0 and self.policy.use_planner:
            return max(learning_starts, self.num_timesteps + 1)
        return learning_starts

    def _model_fit_due(self) -> bool:
        if self.n_model_fits == 0:
            return True
        n, unit = self.model_train_freq
        if unit == TrainFrequencyUnit.EPISODE.value:
            return self._episode_num - self._model_fit_episode >= n
        return self.num_timesteps - self._model_fit_timestep >= n

    def fit_models(self) -> None:
        """Fit the ensemble and the reward model on the whole replay buffer (``aif_core.training``)."""
        if not hasattr(self, "_logger"):
            # Called before learn(), which sets up SB3's logger: record into a silent one meanwhile.
            self._logger = Logger(folder=None, output_formats=[])
        lr = self.model_learning_rate
        lr = lr(self._current_progress_remaining) if callable(lr) else lr
        self._fit_world_models(self.model_batch_size, lr)
        if self.n_model_fits == 0 and self.replay_buffer is not None:
            # Actions are planned from the next step on.
            self._planned_rows_from = self.replay_buffer.pos
        self.policy.n_model_fits += 1
        self._model_fit_timestep, self._model_fit_episode = self.num_timesteps, self._episode_num
        self.logger.record("train/n_model_fits", self.n_model_fits)

    def _on_dones(self, dones: np.ndarray) -> None:
        self.policy.reset_plans(th.as_tensor(dones, dtype=th.bool))

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """SAC's gradient updates (with ``distill_weight``, plus the distillation term in the actor's), then
        a model fit when ``model_train_freq`` has elapsed."""
        buffer = self.replay_buffer
        planned_rows = (
            buffer is not None
            and self._planned_rows_from is not None
            and (buffer.full or buffer.pos > self._planned_rows_from)
        )
        self._distilling = self.distill_weight > 0 and planned_rows
        self._distill_losses = []
        try:
            super().train(gradient_steps, batch_size)
        finally:
            self._distilling = False
        if self._distill_losses:
            self.logger.record("train/distill_loss", float(np.mean(self._distill_losses)))
        if self._model_fit_due():
            self.fit_models()

    def predict_amortised(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Act with SAC's actor alone (amortised inference, no model or planning), as ``SAC.predict``."""
        return self.policy.predict_amortised(observation, state, episode_start, deterministic)

    def to_sac(self, path: str | None = None) -> SAC:
        """Export the amortised part as a plain SB3 ``SAC``: the same actor, critics, target critics,
        optimiser states and entropy coefficient, no model. It shares this model's replay buffer and has
        no env (``sac.set_env(env)`` before ``sac.learn``); ``SAC.load(path)`` loads the saved file.

        :param path: where to save it with ``SAC.save``, or None.
        :return: the SAC model.
        """
        sac_kwargs = {k: v for k, v in self.policy_kwargs.items() if k not in _MODEL_POLICY_KWARGS}
        sac = SAC(
            "MlpPolicy",
            None,  # type: ignore[arg-type]
            learning_rate=self.learning_rate,
            buffer_size=self.buffer_size,
            learning_starts=self.learning_starts,
            batch_size=self.batch_size,
            tau=self.tau,
            gamma=self.gamma,
            train_freq=self.train_freq,
            gradient_steps=self.gradient_steps,
            action_noise=self.action_noise,
            replay_buffer_class=self.replay_buffer_class,
            replay_buffer_kwargs=self.replay_buffer_kwargs,
            optimize_memory_usage=self.optimize_memory_usage,
            n_steps=self.n_steps,
            ent_coef=self.ent_coef,
            target_update_interval=self.target_update_interval,
            target_entropy=self.target_entropy,  # a float by now: SAC would read "auto" from the env
            use_sde=self.use_sde,
            sde_sample_freq=self.sde_sample_freq,
            use_sde_at_warmup=self.use_sde_at_warmup,
            stats_window_size=self._stats_window_size,
            tensorboard_log=self.tensorboard_log,
            policy_kwargs=sac_kwargs,
            verbose=self.verbose,
            seed=None,  # a seed would reseed the global generators in _setup_model
            device=self.device,
            _init_setup_model=False,
        )
        sac.observation_space, sac.action_space = self.observation_space, self.action_space
        sac.n_envs = self.n_envs
        sac.replay_buffer = self.replay_buffer
        sac._setup_model()
        sac.seed = self.seed
        own = self.policy.state_dict()
        sac.policy.load_state_dict({key: own[key] for key in sac.policy.state_dict()})
        sac.actor.optimizer.load_state_dict(self.actor.optimizer.state_dict())
        sac.critic.optimizer.load_state_dict(self.critic.optimizer.state_dict())
        if self.ent_coef_optimizer is not None:
            assert self.log_ent_coef is not None and sac.log_ent_coef is not None
            assert sac.ent_coef_optimizer is not None
            with th.no_grad():
                sac.log_ent_coef.copy_(self.log_ent_coef)
            sac.ent_coef_optimizer.load_state_dict(self.ent_coef_optimizer.state_dict())
        else:
            sac.ent_coef_tensor = self.ent_coef_tensor.clone()
        sac.num_timesteps, sac._n_updates = self.num_timesteps, self._n_updates
        if path is not None:
            sac.save(path)
        return sac

    def learn(
        self: SelfCHI,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "CHI",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCHI:
        """SAC's ``learn``, with planned actions (see the class docstring).

        :param total_timesteps: env steps to collect.
        :param callback: SB3 callback(s) called at every step.
        :param log_interval: episodes between log dumps. 1, as for ``AIF`` and ``DiscreteAIF`` (SAC's
            default is 4): a planning agent's episodes are few and slow, and with 4 a short run logs nothing.
        :param tb_log_name: name of the TensorBoard run.
        :param reset_num_timesteps: start the step count (and a new TensorBoard run) from zero.
        :param progress_bar: show a tqdm/rich progress bar.
        :return: the trained model.
        """
        return super().learn(
            total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar
        )
