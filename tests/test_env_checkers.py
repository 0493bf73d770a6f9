"""Every task the project registers or builds passes gymnasium's and SB3's env checkers.

The checks are the checkers' own: gymnasium's ``check_env`` (spaces, reset seeding, step, close) and SB3's
``check_env``, with their warnings as failures except the few gymnasium raises for every wrapped or MuJoCo
env (listed in ``EXPECTED_GYMNASIUM_WARNINGS``). Rendering is checked per declared render mode as
gymnasium's checker does it (``env_render_passive_checker`` on an env made with that mode), in a fresh
process so that MuJoCo's GL backend can be chosen before it is imported: offscreen modes run everywhere
(MuJoCo through EGL where no display is set), ``"human"`` only where the machine has a display; each skip
says why.
"""

from __future__ import annotations

import ctypes.util
import json
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_aif
from benchmarks.suites.task_envs import ANT_MAZE_ID, CUP_CATCH_ID, register_task_envs
from benchmarks.suites.toy_text import TASKS as TOY_TEXT_TASKS

#: Every env id the project registers, the benchmark-only ones, and the gymnasium tasks the ch4 suite
#: builds (with its make kwargs).
TASKS: dict[str, dict] = {
    **{env_id: {} for env_id in sb3_aif.envs.ENV_ENTRY_POINTS},
    CUP_CATCH_ID: {},
    ANT_MAZE_ID: {},
    **{env_id: kwargs for env_id, kwargs, _, _ in TOY_TEXT_TASKS.values()},
}
MUJOCO = {"sb3_aif/HalfCheetahFlip-v0", "sb3_aif/HalfCheetahRun-v0", CUP_CATCH_ID, ANT_MAZE_ID}

#: gymnasium warns about wrappers around the env it checks (the tasks' time limit and action repeat are
#: part of the task) and about the unbounded observation boxes of MuJoCo envs (as for its own MuJoCo envs).
EXPECTED_GYMNASIUM_WARNINGS = (
    "is different from the unwrapped version",
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
)

HAS_DISPLAY = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@pytest.fixture(scope="module", autouse=True)
def _registered():
    register_task_envs()


def _unexpected(caught: list[warnings.WarningMessage], expected: tuple[str, ...] = ()) -> list[str]:
    messages = [str(w.message) for w in caught]
    return [m for m in messages if not any(e in m for e in expected)]


@pytest.mark.parametrize("env_id", TASKS)
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id, **TASKS[env_id])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gymnasium_check_env(env, skip_render_check=True)  # rendering: test_render_modes below
    env.close()
    assert not _unexpected(caught, EXPECTED_GYMNASIUM_WARNINGS)


@pytest.mark.parametrize("env_id", TASKS)
def test_sb3_check_env(env_id):
    env = gym.make(env_id, **TASKS[env_id])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True, skip_render_check=True)
    env.close()
    assert not _unexpected(caught)


# Runs in a fresh process: gymnasium's per-mode render check, one line of JSON per mode.
RENDER_SCRIPT = """
import json, sys
import gymnasium as gym
from gymnasium.utils.passive_env_checker import env_render_passive_checker
import numpy as np
import sb3_aif
from benchmarks.suites.task_envs import register_task_envs

register_task_envs()
env_id, kwargs, modes = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
for mode in modes:
    env = gym.make(env_id, render_mode=mode, **kwargs)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env_render_passive_checker(env)
    shape = list(np.shape(frame[0] if isinstance(frame, tuple) else frame))
    env.close()
    print(json.dumps({"mode": mode, "shape": shape}))
"""


def _render(env_id: str, modes: list[str]) -> list[dict]:
    """Run RENDER_SCRIPT on the modes; MuJoCo renders through EGL where no display is set."""
    env = dict(os.environ)
    if env_id in MUJOCO and not HAS_DISPLAY:
        if ctypes.util.find_library("EGL") is None:
            pytest.skip(f"no display and no EGL on this machine: {env_id}'s MuJoCo rendering not checked")
        env.setdefault("MUJOCO_GL", "egl")
    result = subprocess.run(
        [sys.executable, "-c", RENDER_SCRIPT, env_id, json.dumps(TASKS[env_id]), json.dumps(modes)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return [json.loads(line) for line in result.stdout.splitlines() if line.startswith("{")]


def _modes(env_id: str) -> list[str]:
    env = gym.make(env_id, **TASKS[env_id])
    modes = list(env.metadata.get("render_modes", []))
    env.close()
    return modes


@pytest.mark.parametrize("env_id", TASKS)
def test_offscreen_render_modes(env_id):
    modes = [m for m in _modes(env_id) if m != "human"]
    if not modes:  # Chemotaxis: no render modes declared, so gymnasium's checker renders nothing either
        assert gym.make(env_id, **TASKS[env_id]).render_mode is None
        return
    frames = _render(env_id, modes)
    assert [f["mode"] for f in frames] == modes
    for frame in frames:
        if frame["mode"] == "rgb_array":
            assert len(frame["shape"]) == 3 and frame["shape"][2] == 3 and min(frame["shape"]) > 1, frame


@pytest.mark.parametrize("env_id", TASKS)
def test_human_render_mode(env_id):
    if "human" not in _modes(env_id):  # the point mass and chemotaxis declare none
        return
    if not HAS_DISPLAY:
        pytest.skip(f"no display on this machine: {env_id}'s 'human' render mode not checked")
    assert [f["mode"] for f in _render(env_id, ["human"])] == ["human"]
