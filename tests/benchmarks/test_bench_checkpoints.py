"""Checkpointed jobs: a job killed (SIGKILL) mid-run resumes from its last checkpoint with the same command,
its file holds every episode once, and on the CPU its returns equal an uninterrupted run's."""

from __future__ import annotations

import os
import signal
import subprocess
import time
import zlib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.monitor import Monitor

from benchmarks.harness import checkpoints, store
from benchmarks.harness.jobs import Job, run_job
from benchmarks.suites.profiles import PROFILES
from sb3_aif import AIF, CHI

JOB = Job("standard", "cheetah_run", "sac", 0, "test")
ARGS = ("run", "--suite", "standard", "--profile", "test", "--task", "cheetah_run", "--algorithm", "sac")
ARGS += ("--seeds", "0", "--jobs", "1", "--threads", "1", "--quiet")


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> store.JobRecords:
    """The job run to its end in one go."""
    results = tmp_path_factory.mktemp("uninterrupted")
    assert run_job(JOB, results, threads=1).status == "finished"
    return store.load_job(JOB.path(results))


def kill_after_a_checkpoint(process: subprocess.Popen, path: Path, timeout: float = 120.0) -> None:
    """SIGKILL ``process`` once a checkpoint exists and an episode after it has been written."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, "the job ended before it could be killed"
        if checkpoints.checkpoint_path(path).exists():
            episodes = [r for r in store.read_records(path) if r["type"] == "episode"]
            if len(episodes) >= 3:
                os.kill(process.pid, signal.SIGKILL)
                process.wait()
                return
        time.sleep(0.005)
    raise AssertionError("no checkpoint appeared")


def test_killed_job_resumes_from_its_checkpoint_with_every_episode_once(
    uninterrupted, results_dir, bench_command, repo
):
    reference = uninterrupted

    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    command = bench_command(*ARGS, results_dir=results_dir)
    process = subprocess.Popen(
        command, cwd=repo, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    path = JOB.path(results_dir)
    kill_after_a_checkpoint(process, path)
    assert store.job_status(path) == "partial"
    killed = store.load_job(path)
    subprocess.run(command, cwd=repo, env=env, check=True, capture_output=True, timeout=120)

    job = store.load_job(path)
    settings = PROFILES["test"].settings("cheetah_run", "standard")
    assert job.finished and len(job.resumes) == 1 and job.resumes[0]["exact"]
    assert 2 <= job.resumes[0]["episodes"] < len(killed.episodes)  # episodes after the checkpoint were cut
    assert [e["episode"] for e in job.episodes] == list(range(1, settings.n_episodes + 1))
    assert not list(path.parent.glob("*.partial-*"))  # resumed in place, not restarted
    assert not checkpoints.checkpoint_path(path).exists()  # a finished job keeps no checkpoint
    # Same steps as the uninterrupted run: SB3 on the CPU with the same seeds is bitwise deterministic.
    assert [e["return"] for e in job.episodes] == [e["return"] for e in reference.episodes]
    assert [e["returns"] for e in job.evals] == [e["returns"] for e in reference.evals]


def test_evaluations_run_on_their_own_env_every_interval(uninterrupted):
    settings = PROFILES["test"].settings("cheetah_run", "standard")
    job = uninterrupted
    steps = [e["env_steps_after_repeat"] for e in job.evals]
    assert steps == list(range(settings.eval_every, settings.env_steps + 1, settings.eval_every))
    assert all(len(e["returns"]) == settings.eval_episodes for e in job.evals)
    assert all(e["lengths"] == [settings.decisions] * settings.eval_episodes for e in job.evals)
    # The training episodes are untouched by the evaluations: the budget's episodes, one after another.
    assert [e["env_steps"] for e in job.episodes] == [
        settings.decisions * k for k in range(1, settings.n_episodes + 1)
    ]
    assert all(np.isfinite(e["mean_return"]) for e in job.evals)


def test_checkpoints_stay_out_of_git(repo):
    job_file = JOB.path(repo / "benchmarks" / "results")
    for path in (checkpoints.checkpoint_path(job_file), Path(f"{checkpoints.checkpoint_path(job_file)}.tmp")):
        ignored = subprocess.run(["git", "check-ignore", "-q", str(path)], cwd=repo)
        assert ignored.returncode == 0, f"{path} is not ignored"


TINY = {
    AIF: dict(ensemble_size=2, horizon=2, n_candidates=12, top_k=3, n_iterations=2, n_epochs=2,
              policy_kwargs=dict(net_arch=[8], reward_net_arch=[8])),
    CHI: dict(learning_starts=10, batch_size=8, ensemble_size=2, horizon=2, n_candidates=12, n_iterations=2,
              n_epochs=2, policy_kwargs=dict(net_arch=[8], model_net_arch=[8], reward_net_arch=[8])),
    SAC: dict(learning_starts=10, batch_size=8, policy_kwargs=dict(net_arch=[8])),
}  # fmt: skip
EPISODE = 20


def pendulum() -> checkpoints.ResetSnapshot:
    return checkpoints.ResetSnapshot(Monitor(gym.make("Pendulum-v1", max_episode_steps=EPISODE)))


@pytest.mark.parametrize("model_class", list(TINY))
def test_a_loaded_checkpoint_continues_as_the_saved_model_would_have(model_class, tmp_path):
    model = model_class("MlpPolicy", pendulum(), seed=0, buffer_size=1000, **TINY[model_class])
    model.learn(2 * EPISODE)
    path = tmp_path / "job.ckpt"
    checkpoints.save(path, model, model.get_env().envs[0], dict(log_offset=7))
    model.learn(2 * EPISODE, reset_num_timesteps=False)
    env = pendulum()
    env.reset(seed=123)  # another state, which loading replaces with the saved episode's start
    loaded, place, exact = checkpoints.load(path, env, "cpu")
    assert place == dict(log_offset=7) and exact and loaded.num_timesteps == 2 * EPISODE
    loaded.learn(2 * EPISODE, reset_num_timesteps=False)
    done = slice(0, 4 * EPISODE)
    # Same actions, so the same rewards and states, in the steps after the checkpoint.
    np.testing.assert_array_equal(loaded.replay_buffer.actions[done], model.replay_buffer.actions[done])
    np.testing.assert_array_equal(loaded.replay_buffer.rewards[done], model.replay_buffer.rewards[done])


def test_the_buffer_rows_not_yet_written_cost_nothing(tmp_path):
    # SB3 allocates every row of the buffer up front; the checkpoint holds the written ones (and the
    # loaded buffer is the saved one, row for row), and it reads a checkpoint whose buffer is not compressed.
    import io
    import pickle

    small, large = (
        SAC("MlpPolicy", pendulum(), seed=0, buffer_size=n, learning_starts=50) for n in (1000, 200_000)
    )
    for model in (small, large):
        model.learn(2 * EPISODE)
    paths = {n: tmp_path / f"{n}.ckpt" for n in (1000, 200_000)}
    for path, model in zip(paths.values(), (small, large), strict=True):
        checkpoints.save(path, model, model.get_env().envs[0], {})
    raw = io.BytesIO()
    large.save_replay_buffer(raw)
    assert paths[200_000].stat().st_size < paths[1000].stat().st_size + 0.02 * len(raw.getvalue())
    loaded, _, _ = checkpoints.load(paths[200_000], pendulum(), "cpu")
    assert loaded.replay_buffer.pos == large.replay_buffer.pos == 2 * EPISODE
    for name in ("observations", "actions", "rewards", "next_observations", "dones"):
        np.testing.assert_array_equal(getattr(loaded.replay_buffer, name), getattr(large.replay_buffer, name))
    with open(paths[1000], "rb") as f:
        payload = pickle.load(f)
    payload["replay_buffer"] = zlib.decompress(payload.pop("replay_buffer_zlib"))
    with open(paths[1000], "wb") as f:
        pickle.dump(payload, f)
    old, _, _ = checkpoints.load(paths[1000], pendulum(), "cpu")
    np.testing.assert_array_equal(old.replay_buffer.actions, small.replay_buffer.actions)
