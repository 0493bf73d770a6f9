"""Checkpoints of a running job, from which the same ``run`` command continues a killed job.

A checkpoint is one pickle file beside the job file, ``seed<k>.jsonl.ckpt``, written to
``seed<k>.jsonl.ckpt.tmp`` and moved over the old one with ``os.replace`` (atomic: a kill leaves either
the old or the new checkpoint, never half of one). It holds:

- the model (SB3's ``save``: weights, optimiser states, step and episode counters, the last observation);
- the replay buffer (SB3's ``save_replay_buffer``), compressed: SB3 allocates all its rows up front (1M by
  default), and the rows not yet written are zeros, so a checkpoint grows with the steps taken, not the
  buffer's size;
- the random states of Python, NumPy, torch (and CUDA), of the model's action space (SB3's warm-up
  samples it) and of the env as it was before its latest reset (:class:`ResetSnapshot`);
- the job's place in its log (the byte offset of the job file, the episode count, the elapsed wall
  time) and the recorder's coverage grids.

Checkpoints are taken between two ``learn`` calls at an episode's end (the profile's ``checkpoint_every``
is a multiple of the episode length), when no rollout is half-collected. A resumed job reloads all of
the above, sets the env's generator back to its state before that episode's reset and resets the env
again, so that it starts the same episode from the same state: on the CPU with the same library
versions the resumed job then repeats the uninterrupted one's steps exactly (the ``resume`` record
says whether the replayed reset gave the saved observation).
"""

from __future__ import annotations

import copy
import io
import os
import pickle
import random
import zlib
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm


def checkpoint_path(job_path: Path) -> Path:
    """``seed<k>.jsonl.ckpt`` beside the job file."""
    return Path(job_path).with_name(f"{Path(job_path).name}.ckpt")


class ResetSnapshot(gym.Wrapper):
    """Keeps a copy of the env's random generator (``unwrapped.np_random``: gymnasium's ``Generator``,
    shimmy's dm_control ``RandomState``) as it was before the latest ``reset``, so that a resumed job can
    replay that reset.

    :param env: the job's env.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.rng_before_reset: Any = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.rng_before_reset = copy.deepcopy(self.env.unwrapped.np_random)
        return self.env.reset(**kwargs)

    def replay_reset(self, rng: Any) -> np.ndarray:
        """Set the env's generator to ``rng`` (a state saved by :meth:`reset`) and reset; the first
        observation."""
        self.env.unwrapped.np_random = copy.deepcopy(rng)
        return self.reset()[0]


def _random_states() -> dict[str, Any]:
    states = dict(python=random.getstate(), numpy=np.random.get_state(), torch=th.get_rng_state())
    if th.cuda.is_available():
        states["cuda"] = th.cuda.get_rng_state_all()
    return states


def _set_random_states(states: dict[str, Any]) -> None:
    random.setstate(states["python"])
    np.random.set_state(states["numpy"])
    th.set_rng_state(states["torch"])
    if "cuda" in states and th.cuda.is_available():
        th.cuda.set_rng_state_all(states["cuda"])


def save(path: Path, model: BaseAlgorithm, env: ResetSnapshot, place: dict[str, Any]) -> None:
    """Write the checkpoint of ``model`` learning in ``env`` atomically to ``path``.

    :param path: the checkpoint file (:func:`checkpoint_path`).
    :param model: the SB3 model, between two ``learn`` calls.
    :param env: its env (the :class:`ResetSnapshot` around the job's env).
    :param place: the job's place in its log (``log_offset``, ``episodes``, ``wall_time``, ...), returned
        by :func:`load` as it was given.
    """
    model_file, buffer_file = io.BytesIO(), io.BytesIO()
    model.save(model_file)
    model.save_replay_buffer(buffer_file)
    payload = dict(
        model_class=type(model),
        model=model_file.getvalue(),
        # Level 1: the zero rows shrink to nothing as at any level, and the written ones barely compress.
        replay_buffer_zlib=zlib.compress(buffer_file.getvalue(), 1),
        random=_random_states(),
        action_space_rng=copy.deepcopy(model.action_space.np_random),
        env_rng=env.rng_before_reset,
        place=place,
    )
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp")
    with open(tmp, "wb") as f:
        pickle.dump(payload, f, protocol=pickle.HIGHEST_PROTOCOL)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load(path: Path, env: ResetSnapshot, device: str) -> tuple[BaseAlgorithm, dict[str, Any], bool]:
    """Restore a checkpoint: the model learning in ``env`` where it stopped, and the random states.

    **Load only checkpoints you wrote**: the file is a pickle, and unpickling a crafted file runs code.

    :param path: the checkpoint file.
    :param env: a fresh env of the job, wrapped in :class:`ResetSnapshot`; it is reset here.
    :param device: torch device of the model.
    :return: the model, the ``place`` given to :func:`save`, and whether the replayed reset gave the
        saved last observation (the resumed steps then repeat the uninterrupted ones).
    """
    payload = _read(path)
    model = payload["model_class"].load(
        io.BytesIO(payload["model"]), env=env, device=device, force_reset=False
    )
    model.load_replay_buffer(io.BytesIO(_buffer(payload)))
    obs = env.replay_reset(payload["env_rng"])
    exact = model._last_obs is not None and np.array_equal(np.asarray(model._last_obs)[0], obs)
    if not exact:
        model._last_obs = obs[None]  # continue from the state the env is in
    model.action_space._np_random = payload["action_space_rng"]  # gymnasium spaces have no setter
    _set_random_states(payload["random"])  # last: loading the model seeds the global generators
    return model, payload["place"], bool(exact)


def read_model(path: Path, device: str = "cpu") -> BaseAlgorithm:
    """The model of a checkpoint with its replay buffer and no env, to study (nothing is resumed or
    reseeded). **Load only checkpoints you wrote**, as for :func:`load`.

    :param path: the checkpoint file.
    :param device: torch device of the model.
    """
    payload = _read(path)
    model = payload["model_class"].load(io.BytesIO(payload["model"]), device=device)
    model.load_replay_buffer(io.BytesIO(_buffer(payload)))
    return model


def _read(path: Path) -> dict[str, Any]:
    """The checkpoint's payload, as :func:`save` pickled it."""
    with open(path, "rb") as f:
        return pickle.load(f)


def _buffer(payload: dict[str, Any]) -> bytes:
    """The replay buffer's bytes as SB3's ``save_replay_buffer`` wrote them."""
    if "replay_buffer_zlib" in payload:
        return zlib.decompress(payload["replay_buffer_zlib"])
    return payload["replay_buffer"]  # written before the buffer was compressed
