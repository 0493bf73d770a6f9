"""Hooks AIF and CHI share on top of SB3's off-policy loop: env output checks, plan logging, model fits."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise

from sb3_aif.common.model_learning import check_step, fit_models, replay_transitions


class PlannedActing:
    """Mixin for an ``OffPolicyAlgorithm`` whose policy plans and keeps its statistics in ``last_plan``.

    Actions are random until :meth:`_random_until` says otherwise (SB3's warm-up, extended until the
    models have been fitted); only the plan of the step being taken is logged (not, say, an evaluation's).
    Every stored step is checked for NaN or inf (a ``ValueError`` naming the env and the step, rather than a
    model fitted on NaN), and :meth:`_on_dones` lets the algorithm react to episode ends.
    """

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
        check_step(new_obs, reward, len(dones), self.num_timesteps)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        if dones.any():
            self._on_dones(dones)

    def _on_dones(self, dones: np.ndarray) -> None:
        """Called after storing a step in which some envs' episodes ended."""

    def _excluded_save_params(self) -> list[str]:
        # A user's reward function is code, not state: pass it again to load().
        return [*super()._excluded_save_params(), "reward_fn"]

    def _fit_world_models(self, batch_size: int, learning_rate: float) -> None:
        """Fit ``policy.ensemble`` and ``policy.reward_model`` on the whole replay buffer (``n_epochs``,
        ``holdout_ratio``, ``cold_start`` and ``patience`` from the algorithm, the optimizer from the
        policy)."""
        transitions = replay_transitions(self.replay_buffer, self.device, self._vec_normalize_env)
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
        )
