"""RL Baselines3 Zoo: AIF and CHI train and enjoy through the Zoo's own train() and enjoy()."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml

from benchmarks.suites.profiles import PROFILES
from benchmarks.suites.tasks import TASKS
from sb3_aif.zoo import HYPERPARAMS_DIR, ZOO_ALGOS, register_algos, with_default_conf

#: (Zoo algorithm, env id) -> (benchmark family, task) whose cpu-profile settings the YAML entry holds.
ENTRIES = {
    ("aif", "sb3_aif/SparseMountainCar-v0"): ("aif", "mountain_car"),
    ("aif", "sb3_aif/HalfCheetahRun-v0"): ("aif", "half_cheetah_run"),
    ("aif", "sb3_aif/HalfCheetahFlip-v0"): ("aif", "half_cheetah_flip"),
    ("chi", "sb3_aif/PointMassWall-v0"): ("chi", "point_mass"),
    ("chi", "sb3_aif/HalfCheetahRun-v0"): ("chi", "half_cheetah_run"),
}


def _yaml(algo: str) -> dict:
    return yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())


def test_yaml_files_cover_the_entries_and_only_them():
    assert {(a, env_id) for a in ZOO_ALGOS for env_id in _yaml(a) if env_id != "default"} == set(ENTRIES)
    for algo in ZOO_ALGOS:  # other envs: the class defaults, the Zoo's "default" entry
        assert _yaml(algo)["default"] == {"n_timesteps": 10_000, "policy": "MlpPolicy"}


@pytest.mark.parametrize(("algo", "env_id"), list(ENTRIES))
def test_yaml_holds_the_benchmarks_cpu_profile(algo, env_id):
    family, task = ENTRIES[algo, env_id]
    profile = PROFILES["cpu"]
    entry = dict(_yaml(algo)[env_id])
    settings = profile.settings(task)
    assert TASKS[task].env_id == env_id
    assert entry.pop("n_timesteps") == settings.total_timesteps
    assert entry.pop("policy") == "MlpPolicy"
    expected_env = {"episode_steps": settings.episode_steps, "action_repeat": settings.action_repeat}
    assert entry.pop("env_kwargs") == {**expected_env, **settings.env_kwargs}
    entry["policy_kwargs"] = eval(entry["policy_kwargs"])  # the Zoo evals this string the same way
    # benchmarks.suites.algorithms sets FEEF's preference from the task
    if TASKS[task].max_reward is not None:
        assert entry.pop("preferred_reward") == TASKS[task].max_reward
    assert entry == profile.algorithm_kwargs(family, task)


def test_default_conf_file():
    argv = ["train.py", "--algo", "chi", "--env", "X"]
    assert with_default_conf(argv) == [*argv, "--conf-file", str(HYPERPARAMS_DIR / "chi.yml")]
    assert with_default_conf([*argv, "-conf", "mine.yml"]) == [*argv, "-conf", "mine.yml"]
    assert with_default_conf(["train.py", "--algo", "sac"]) == ["train.py", "--algo", "sac"]


def test_register_algos():
    from rl_zoo3.utils import ALGOS

    register_algos()
    assert ALGOS["aif"] is ZOO_ALGOS["aif"] and ALGOS["chi"] is ZOO_ALGOS["chi"] and "sac" in ALGOS


TINY = "ensemble_size:2 n_particles:2 horizon:3 n_candidates:16 n_iterations:2 n_epochs:2"
ZOO_RUNS = {
    "aif": ("sb3_aif/SparseMountainCar-v0", f"{TINY} top_k:4"),
    "chi": ("sb3_aif/PointMassWall-v0", f"{TINY} learning_starts:20 batch_size:8"),
}


@pytest.mark.parametrize("algo", list(ZOO_RUNS))
def test_train_and_enjoy_through_the_zoo(algo, tmp_path):
    # The Zoo's own train() and enjoy(), in fresh processes as `python -m rl_zoo3.train` would run them,
    # with the YAML's settings for the task (shrunk by --hyperparams overrides).
    env_id, tiny = ZOO_RUNS[algo]
    name = env_id.replace("/", "-")
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    common = ["--algo", algo, "--env", env_id, "-f", str(tmp_path / "logs")]
    env_kwargs = ["--env-kwargs", "episode_steps:20"]
    train = subprocess.run(
        [sys.executable, "-m", "sb3_aif.zoo.train", *common, "-n", "60", "--seed", "0", "--eval-freq", "-1",
         *env_kwargs, "--hyperparams", *tiny.split()],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert train.returncode == 0, train.stdout[-3000:] + train.stderr[-3000:]
    run_dir = tmp_path / "logs" / algo / f"{name}_1"
    assert (run_dir / f"{name}.zip").exists(), sorted(p.name for p in run_dir.iterdir())
    config = yaml.unsafe_load((run_dir / name / "config.yml").read_text())
    assert dict(config)["horizon"] == 3  # the override reached the model
    enjoy = subprocess.run(
        [sys.executable, "-m", "sb3_aif.zoo.enjoy", *common, "-n", "25", "--no-render", "--deterministic",
         *env_kwargs],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert enjoy.returncode == 0, enjoy.stdout[-3000:] + enjoy.stderr[-3000:]
    assert "Episode Reward" in enjoy.stdout or "Atari Episode" in enjoy.stdout, enjoy.stdout[-2000:]
