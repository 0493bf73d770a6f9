"""Hooks AIF and CHI share on top of SB3's off-policy loop: env output checks, plan logging, model fits."""

from __future__ import annotations

import io
import math
import pathlib
import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    RolloutReturn,
    TrainFreq,
    TrainFrequencyUnit,
)
from stable_baselines3.common.vec_env import VecEnv

from aif_core import CompiledRollout
from sb3_aif.common.model_learning import check_step, fit_models, replay_transitions


class PlannedActing:
    """Mixin for an ``OffPolicyAlgorithm`` whose policy plans and keeps its statistics in ``last_plan``.

    Actions are random until :meth:`_random_until` says otherwise (SB3's warm-up, extended until the models
    have been fitted); only the plan of the step being taken is logged (not, say, an evaluation's). Every
    stored step, the episodes' last observations and the first ``reset()`` are checked for NaN or inf (a
    ``ValueError`` naming the env and the step, rather than a model fitted on NaN), and :meth:`_on_dones` lets
    the algorithm react to episode ends. With ``compile_rollout="auto"`` the first ``learn`` by whose end the
    model will have planned :data:`aif_core.compiled.AUTO_COMPILE_PLANS` times (counting earlier calls that
    did not reset the step count) compiles the imagined rollout, which then stays compiled. ``learn(n)``
    collects exactly ``n`` steps (rounded up to a multiple of ``n_envs``), whatever ``train_freq`` counts
    (:meth:`collect_rollouts`); when a frequency counts episodes, the env has no time limit and no episode
    ended in a whole ``learn`` call, a warning says what did not happen
    (:meth:`_episode_counted_frequencies`). Loading refuses, with a message saying what to do, a file that
    holds no model of this class, and a model trained with (or without) a known ``reward_fn`` loaded without
    (or with) one.
    """

    #: Each env's newest steps the reward model is fitted on (None: the whole buffer); set by the algorithm.
    reward_window: int | None = None

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        check_step(self.num_timesteps, self.n_envs, self._last_obs, source=" (from reset())")
        if self.compile_rollout == "auto" and self.policy.compiled_rollout is None:
            # One plan a vectorised step, counted to the end of this learn.
            plans = math.ceil(self._total_timesteps / self.n_envs)
            propagation = self.policy.propagation
            self.policy.compiled_rollout = CompiledRollout.for_planning("auto", propagation, plans)
        return out

    def learn(self, total_timesteps: int, callback: MaybeCallback = None, *args: Any, **kwargs: Any) -> Any:
        """SB3's ``learn``, then the warning about episode-counted frequencies that never came due.

        :param total_timesteps: env steps to collect.
        :param callback: SB3 callback(s) called at every step.
        :param args: the rest of SB3's ``learn`` arguments.
        :param kwargs: the rest of SB3's ``learn`` arguments, by name.
        :return: the trained model.
        """
        episodes, steps = self._episode_num, self.num_timesteps
        model = super().learn(total_timesteps, callback, *args, **kwargs)
        if self._episode_num == episodes and self.num_timesteps > steps and not _has_time_limit(self.env):
            for name, freq, consequence in self._episode_counted_frequencies():
                warnings.warn(
                    f"{type(self).__name__}: no episode ended in the {self.num_timesteps - steps} steps of "
                    f"this learn() call, and {name}={freq!r} counts episodes, so {consequence}. If the "
                    f"env's episodes never end, pass {name}=(n, 'step') or wrap the env in "
                    "gymnasium.wrappers.TimeLimit",
                    UserWarning,
                    stacklevel=2,
                )
        return model

    def _episode_counted_frequencies(self) -> list[tuple[str, Any, str]]:
        """``(argument name, value, what a learn() call without an episode end misses)`` of every
        frequency that counts episodes."""
        return []

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        """SB3's collection, stopped at ``learn``'s budget.

        SB3 collects a whole ``train_freq`` before it checks the budget: an episode count waits for the
        episodes to end (on an env whose episodes do not end, forever) and a step count runs up to
        ``train_freq - 1`` steps past it. Here a rollout that would pass the budget stops there and
        ends ``learn`` without an update on the cut rollout. Episode counts are collected one step at a
        time (gSDE's noise, where used, is then resampled every step).
        """
        args = (replay_buffer, action_noise, learning_starts, log_interval)
        left = -(-(self._total_timesteps - self.num_timesteps) // env.num_envs)  # vectorised steps
        if train_freq.unit == TrainFrequencyUnit.STEP:
            if train_freq.frequency <= left:
                return super().collect_rollouts(env, callback, train_freq, *args)
            rollout = super().collect_rollouts(env, callback, TrainFreq(left, TrainFrequencyUnit.STEP), *args)
            return RolloutReturn(rollout.episode_timesteps, rollout.n_episodes, continue_training=False)
        steps = episodes = 0
        while episodes < train_freq.frequency:
            if steps >= left:
                return RolloutReturn(steps * env.num_envs, episodes, continue_training=False)
            rollout = super().collect_rollouts(env, callback, TrainFreq(1, TrainFrequencyUnit.STEP), *args)
            steps, episodes = steps + 1, episodes + rollout.n_episodes
            if not rollout.continue_training:
                return RolloutReturn(steps * env.num_envs, episodes, continue_training=False)
        return RolloutReturn(steps * env.num_envs, episodes, continue_training=True)

    def _setup_model(self) -> None:
        name, own = type(self).__name__, self.policy_aliases["MlpPolicy"]
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, own)):
            raise ValueError(
                f"{name} needs a policy of class {own.__name__} (or a subclass), got {self.policy_class!r}; "
                "a saved model loads only with the algorithm class that saved it"
            )
        # Saved with the model: on load it says whether the weights have a learned reward model.
        given = self.reward_fn is not None
        trained = getattr(self, "_trained_with_reward_fn", given)
        if trained and not given:
            raise ValueError(
                f"the model was trained with a known reward function: load it with {name}.load(path, "
                "reward_fn=<the same function>) (a function is code, not saved state)"
            )
        if given and not trained:
            raise ValueError("the model was trained with a learned reward model: load it without reward_fn")
        self._trained_with_reward_fn = given
        super()._setup_model()

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        self.policy.last_plan = {}
        action, buffer_action = super()._sample_action(
            self._random_until(learning_starts), action_noise, n_envs
        )
        for key, value in self.policy.last_plan.items():
            self.logger.record_mean(f"plan/{key}", value)
        return action, buffer_action

    def _random_until(self, learning_starts: int) -> int:
        """The step before which actions are uniformly random (SB3's ``learning_starts`` by default)."""
        return learning_starts

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        check_step(self.num_timesteps, len(dones), new_obs, reward, infos)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        if dones.any():
            self._on_dones(dones)

    def _on_dones(self, dones: np.ndarray) -> None:
        """Called after storing a step in which some envs' episodes ended."""

    def _excluded_save_params(self) -> list[str]:
        # A user's reward function is code, not state: pass it again to load().
        return [*super()._excluded_save_params(), "reward_fn"]

    @classmethod
    def load(
        cls,
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> Any:
        """SB3's ``load``, with a ``ValueError`` for a file that is not a saved model of this class.

        **Load only files you trust**: like every SB3 model file, the zip holds pickled (cloudpickle)
        objects, and unpickling a crafted file runs arbitrary code. The same holds for
        ``load_replay_buffer``.

        :param path: the saved zip (the ``.zip`` suffix may be left out) or a file object.
        :param env: the env to continue learning in (its spaces must match the saved ones), or None.
        :param device: torch device of the loaded model.
        :param custom_objects: objects replacing saved ones on load (SB3's meaning).
        :param print_system_info: print the saving and the current system's versions.
        :param force_reset: reset the env before the next ``learn`` (SB3's meaning).
        :param kwargs: attributes to set on the model, e.g. ``reward_fn=`` for a model trained with one.
        :return: the loaded model.
        """
        try:
            return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        except AssertionError as exc:
            if "No data found" not in str(exc):
                raise
            raise ValueError(
                f"{path} is not a saved {cls.__name__} model: the zip holds no SB3 'data' entry"
            ) from None

    def load_replay_buffer(
        self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True
    ) -> None:
        """SB3's ``load_replay_buffer``. **Load only files you trust**: the buffer file is a pickle, and
        unpickling a crafted file runs arbitrary code.

        :param path: the pickled replay buffer (``save_replay_buffer``'s file).
        :param truncate_last_traj: treat the buffer's last, unfinished episode as ended (SB3's meaning).
        """
        super().load_replay_buffer(path, truncate_last_traj)

    def _fit_world_models(self, batch_size: int, learning_rate: float) -> None:
        """Fit ``policy.ensemble`` and ``policy.reward_model`` on the whole replay buffer, the reward model
        on each env's ``reward_window`` newest steps where that is set (``n_epochs``, ``holdout_ratio``,
        ``cold_start`` and ``patience`` from the algorithm, the optimizer from the policy)."""
        transitions = replay_transitions(self.replay_buffer, self.device, self._vec_normalize_env)
        window = self.reward_window
        recent = None
        if window is not None and self.policy.reward_model is not None:
            recent = replay_transitions(self.replay_buffer, self.device, self._vec_normalize_env, window)
        fit_models(
            self.policy.ensemble,
            self.policy.reward_model,
            transitions,
            self.logger,
            self.n_epochs,
            batch_size,
            learning_rate,
            self.holdout_ratio,
            self.cold_start,
            self.patience,
            self.policy.make_model_optimizer,
            recent,
        )


def _has_time_limit(env: VecEnv | None) -> bool:
    """Whether the (first) env's episodes have a known length: a ``TimeLimit`` or the spec's."""
    if env is None:
        return False
    spec = env.get_attr("spec", [0])[0]
    return bool(getattr(spec, "max_episode_steps", None)) or env.env_is_wrapped(TimeLimit, [0])[0]
