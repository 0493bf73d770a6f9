"""Per-episode records written while an agent learns, through an SB3 callback.

:class:`EpisodeRecorder` is framework-free: it takes the vectorised ``dones`` / ``infos`` / ``new_obs`` of
every step. :class:`RecorderCallback` feeds it from SB3's ``self.locals``; a TorchRL adapter can feed it
from a collector's batches.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from benchmarks.harness.store import RecordWriter
from benchmarks.suites.maze import MazeCoverage

#: Logger keys copied into episode records: SB3 averages ``plan/*`` over the steps since the last dump,
#: and the job runner dumps at every episode end (``log_interval=1``), so each value is the episode's mean.
LOGGED_PREFIXES = ("plan/",)
LOGGED_KEYS = (
    "train/ent_coef",
    "train/model_nll",
    "train/model_holdout_mse",
    "train/reward_holdout_mse",
    "train/model_epochs",
)


def jsonable(value: Any) -> Any:
    """``value`` with anything JSON cannot hold (classes, callables, arrays) turned into plain data."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    return repr(value)


class CoverageGrid:
    """Share of a regular grid over (some dimensions of) the observation box visited so far.

    Thesis Fig. 3.3: the state coverage of Mountain Car on a position x velocity grid. Observations
    outside the box are clipped into its edge cells.

    :param space: the observation Box; its (finite) bounds span the grid.
    :param dims: observation dimensions of the grid.
    :param bins: cells per dimension.
    """

    def __init__(self, space: spaces.Box, dims: Sequence[int], bins: int = 20) -> None:
        self.dims = list(dims)
        self.low = np.asarray(space.low, dtype=np.float64)[self.dims]
        self.high = np.asarray(space.high, dtype=np.float64)[self.dims]
        if not (np.isfinite(self.low).all() and np.isfinite(self.high).all()):
            raise ValueError(f"coverage needs finite observation bounds, got {space}")
        self.bins = bins
        self.visited = np.zeros((bins,) * len(self.dims), dtype=bool)

    def update(self, obs: np.ndarray) -> None:
        """Mark the cells of a batch of observations, shape (n, obs_dim)."""
        obs = np.asarray(obs, dtype=np.float64)
        x = obs.reshape(-1, obs.shape[-1])[:, self.dims]
        cells = np.floor((x - self.low) / (self.high - self.low) * self.bins).astype(int)
        cells = np.clip(cells, 0, self.bins - 1)
        self.visited[tuple(cells.T)] = True

    @property
    def share(self) -> float:
        """Visited cells / all cells, in [0, 1]."""
        return float(self.visited.mean())


class EpisodeRecorder:
    """Writes one ``episode`` record per finished episode.

    :param writer: the job's record writer.
    :param job_fields: suite, task, algorithm, seed and profile, copied into every record.
    :param coverage: grid to update with every visited state, or None.
    :param start_time: ``time.perf_counter()`` at the job's start; ``wall_time`` counts from it.
    :param maze: maze coverage to update from ``info["torso_xy"]`` of every step, or None.
    :param progress: a progress bar (``update(1)`` per episode, ``set_postfix``), or None.
    """

    def __init__(
        self,
        writer: RecordWriter,
        job_fields: Mapping[str, Any],
        coverage: CoverageGrid | None = None,
        start_time: float | None = None,
        maze: MazeCoverage | None = None,
        progress: Any = None,
    ) -> None:
        self.writer = writer
        self.job_fields = dict(job_fields)
        self.coverage = coverage
        self.start_time = time.perf_counter() if start_time is None else start_time
        self.maze = maze
        self.progress = progress
        self.episodes = 0

    def elapsed(self) -> float:
        """Seconds since the job started (``start_time``)."""
        return time.perf_counter() - self.start_time

    def on_reset(self, obs: np.ndarray) -> None:
        """The first observations of the run (later resets arrive as ``new_obs`` after a done)."""
        if self.coverage is not None:
            self.coverage.update(obs)

    def on_step(
        self,
        env_steps: int,
        dones: np.ndarray,
        infos: Sequence[Mapping[str, Any]],
        new_obs: np.ndarray,
        extras: Mapping[str, float] | None = None,
    ) -> None:
        """Record the episodes that ended at this vectorised step.

        :param env_steps: agent steps so far (all envs).
        :param dones: (n_envs,) episode ends.
        :param infos: per-env infos; Monitor's ``info["episode"]`` holds return and length.
        :param new_obs: (n_envs, obs_dim) observations after the step (reset ones where done).
        :param extras: values to add to the records (planner statistics).
        """
        if self.coverage is not None:
            # At a done, new_obs is already the next episode's first state; the last state is in the info.
            self.coverage.update(new_obs)
            for done, info in zip(dones, infos):
                if done and "terminal_observation" in info:
                    self.coverage.update(np.asarray(info["terminal_observation"])[None])
        if self.maze is not None:
            for info in infos:
                if "torso_xy" in info:
                    self.maze.update(np.asarray(info["torso_xy"])[None])
        for done, info in zip(dones, infos):
            if not done or "episode" not in info:
                continue
            self.episodes += 1
            success = info.get("is_success")
            record: dict[str, Any] = dict(
                type="episode",
                **self.job_fields,
                episode=self.episodes,
                env_steps=int(env_steps),
                # Monitor's "r" is the episode's summed reward; "l" its length in agent steps.
                **{"return": float(info["episode"]["r"])},
                success=None if success is None else bool(success),
                length=int(info["episode"]["l"]),
                wall_time=time.perf_counter() - self.start_time,
            )
            if self.coverage is not None:
                record["coverage"] = self.coverage.share
            if self.maze is not None:
                record["maze_coverage"] = self.maze.share
            for key, value in (extras or {}).items():
                if isinstance(value, int | float) and math.isfinite(value):
                    record[key] = float(value)
            self.writer.write(record)
            if self.progress is not None:
                self.progress.update(1)
                self.progress.set_postfix_str(f"return {record['return']:.2f}", refresh=False)


class RecorderCallback(BaseCallback):
    """SB3 callback feeding an :class:`EpisodeRecorder` from ``self.locals`` after every step."""

    def __init__(self, recorder: EpisodeRecorder) -> None:
        super().__init__()
        self.recorder = recorder

    def _on_training_start(self) -> None:
        if self.model._last_obs is not None:
            self.recorder.on_reset(np.asarray(self.model._last_obs))

    def _logged_values(self) -> dict[str, float]:
        """``plan/time_ms`` -> ``plan_time_ms`` etc., from the logger's running means."""
        values = {}
        for key, value in self.logger.name_to_value.items():
            if key.startswith(LOGGED_PREFIXES) or key in LOGGED_KEYS:
                values[key.split("/", 1)[-1] if key in LOGGED_KEYS else key.replace("/", "_")] = value
        return values

    def _actor_entropy(self, n_steps: int) -> dict[str, float]:
        """For agents with a SAC actor (SAC, CHI): -E[log pi(a|s)] over the newest ``n_steps`` states of the
        first env's replay rows (the episode that just ended, shifted by the one step that SB3 stores after
        the callbacks), one sample of the tanh-squashed Gaussian per state, and SAC's target entropy, which
        its learned temperature steers the entropy towards.

        The samples draw from forked torch generators, so recording leaves the run's random stream as it is.
        """
        model, buffer = self.model, getattr(self.model, "replay_buffer", None)
        if not hasattr(model, "actor") or not hasattr(model, "target_entropy") or buffer is None:
            return {}
        newest = (buffer.pos - 1 - np.arange(min(n_steps, buffer.size()))) % buffer.buffer_size
        obs = buffer.to_torch(buffer.observations[newest, 0])
        devices = [obs.device.index or 0] if obs.device.type == "cuda" else []
        with th.random.fork_rng(devices=devices), th.no_grad():
            _, log_prob = model.actor.action_log_prob(obs)
        return dict(actor_entropy=float(-log_prob.mean()), target_entropy=float(model.target_entropy))

    def _on_step(self) -> bool:
        dones = np.asarray(self.locals["dones"])
        extras = None
        if dones.any():
            # Monitor puts "episode" in the infos of the episodes that just ended.
            lengths = [info["episode"]["l"] for info in self.locals["infos"] if "episode" in info]
            extras = {**self._logged_values(), **(self._actor_entropy(max(lengths)) if lengths else {})}
        self.recorder.on_step(self.num_timesteps, dones, self.locals["infos"], self.locals["new_obs"], extras)
        return True
