"""Tests of the task environments in ``sb3_aif.envs``."""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_aif.envs import (
    ENV_ENTRY_POINTS,
    ActionRepeat,
    HalfCheetahFlip,
    PointMassWall,
    SparseMountainCar,
    register_envs,
)

ENV_IDS = sorted(ENV_ENTRY_POINTS)


@pytest.fixture(scope="module", autouse=True)
def _registered() -> None:
    register_envs()


def test_register_envs_is_idempotent() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_envs()
        register_envs()
    for env_id in ENV_IDS:
        assert env_id in gym.envs.registry


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id: str) -> None:
    env = gym.make(env_id, action_repeat=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)
    env.close()


@pytest.mark.parametrize("env_cls", [SparseMountainCar, HalfCheetahFlip, PointMassWall])
def test_gymnasium_check_env(env_cls: type[gym.Env]) -> None:
    env = env_cls()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Expected and harmless here: no spec outside gym.make, and v5's unbounded MuJoCo observation.
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")
        warnings.filterwarnings("ignore", message=".*Box observation space (minimum|maximum) value.*")
        gym_check_env(env)
    env.close()


class CountingEnv(gym.Env):
    """Reward 1 per step, terminating after ``terminate_at`` steps; counts its steps.

    :param terminate_at: step count at which the episode terminates.
    """

    observation_space = gym.spaces.Box(0.0, 100.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def __init__(self, terminate_at: int = 100) -> None:
        self.terminate_at = terminate_at
        self.count = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple:
        super().reset(seed=seed)
        self.count = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple:
        self.count += 1
        obs = np.array([self.count], dtype=np.float32)
        return obs, 1.0, self.count >= self.terminate_at, False, {"count": self.count}


def test_action_repeat_sums_rewards_and_stops_on_termination() -> None:
    inner = CountingEnv(terminate_at=5)
    env = ActionRepeat(inner, repeat=3)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    assert (reward, terminated, truncated, info["count"], obs[0]) == (3.0, False, False, 3, 3.0)
    obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    # Stops after 2 of the 3 repeats because the inner episode terminated.
    assert (reward, terminated, info["count"], inner.count) == (2.0, True, 5, 5)


def test_action_repeat_stops_on_truncation() -> None:
    env = ActionRepeat(gym.wrappers.TimeLimit(CountingEnv(), max_episode_steps=4), repeat=3)
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    _, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    assert (reward, terminated, truncated, info["count"]) == (1.0, False, True, 4)


@pytest.mark.parametrize("repeat", [0, -1, 1.5])
def test_action_repeat_rejects_invalid(repeat: Any) -> None:
    with pytest.raises(ValueError):
        ActionRepeat(CountingEnv(), repeat=repeat)


def _episode_length(env: gym.Env, seed: int = 0) -> int:
    env.reset(seed=seed)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    for n in range(1, 10_000):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            assert truncated and not terminated
            return n
    raise AssertionError("episode did not end")


@pytest.mark.parametrize(
    ("env_id", "raw", "repeat"),
    [
        ("sb3_aif/SparseMountainCar-v0", 500, 3),
        ("sb3_aif/SparseMountainCar-v0", 10, 1),
        ("sb3_aif/PointMassWall-v0", 100, 3),
        ("sb3_aif/HalfCheetahRun-v0", 5, 2),
        ("sb3_aif/HalfCheetahFlip-v0", 7, 2),
    ],
)
def test_episode_length_in_decisions(env_id: str, raw: int, repeat: int) -> None:
    env = gym.make(env_id, episode_steps=raw, action_repeat=repeat)
    assert _episode_length(env) == math.ceil(raw / repeat)
    assert env.spec is not None and env.spec.max_episode_steps == math.ceil(raw / repeat)


def test_default_episode_lengths_and_make_time_limit() -> None:
    assert _episode_length(gym.make("sb3_aif/SparseMountainCar-v0")) == 200
    assert _episode_length(gym.make("sb3_aif/PointMassWall-v0")) == 100
    # gym.make's own max_episode_steps is an extra limit counted in decisions.
    env = gym.make("sb3_aif/SparseMountainCar-v0", episode_steps=500, action_repeat=3, max_episode_steps=5)
    assert _episode_length(env) == 5


def test_sparse_mountain_car_reward() -> None:
    env = gym.make("sb3_aif/SparseMountainCar-v0", episode_steps=200)
    assert env.unwrapped.max_reward == 1.0
    obs, _ = env.reset(seed=3)
    rewards = []
    for _ in range(200):
        # Bang-bang energy pumping: push in the direction of motion.
        action = np.array([1.0 if obs[1] >= 0 else -1.0], dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["is_success"] and obs[0] >= 0.45
    assert rewards[-1] == 1.0 and all(r == 0.0 for r in rewards[:-1])


def test_sparse_mountain_car_action_repeat_keeps_success() -> None:
    env = gym.make("sb3_aif/SparseMountainCar-v0", episode_steps=500, action_repeat=3)
    obs, _ = env.reset(seed=0)
    total = 0.0
    for _ in range(167):
        obs, reward, terminated, truncated, info = env.step(
            np.array([1.0 if obs[1] >= 0 else -1.0], dtype=np.float32)
        )
        total += reward
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and total == 1.0


def test_half_cheetah_flip_reward() -> None:
    env = gym.make("sb3_aif/HalfCheetahFlip-v0", episode_steps=10)
    env.reset(seed=0)
    action = np.linspace(-0.9, 0.6, 6).astype(np.float32)
    for _ in range(3):
        _, reward, _, _, info = env.step(action)
        expected = env.unwrapped.data.qvel[2] - 0.1 * float(np.sum(np.square(action)))
        assert reward == pytest.approx(expected, rel=1e-6, abs=1e-9)
    assert {"x_position", "x_velocity", "reward_forward", "reward_ctrl", "reward_flip"} <= set(info)
    back = HalfCheetahFlip(flip_reward_weight=-1.0)
    back.reset(seed=0)
    _, reward, _, _, info = back.step(action)
    assert info["reward_flip"] == pytest.approx(-back.data.qvel[2])


def test_half_cheetah_run_is_v5_reward() -> None:
    env = gym.make("sb3_aif/HalfCheetahRun-v0", episode_steps=10)
    env.reset(seed=0)
    action = np.full(6, 0.5, dtype=np.float32)
    _, reward, _, _, info = env.step(action)
    assert reward == pytest.approx(info["x_velocity"] - 0.1 * float(np.sum(np.square(action))))


def _drive(
    env: PointMassWall, start: tuple[float, float], action: tuple[float, float], steps: int
) -> np.ndarray:
    obs, _ = env.reset(seed=0, options={"position": start})
    for _ in range(steps):
        obs, *_ = env.step(np.asarray(action, dtype=np.float32))
    return obs


def test_point_mass_wall_blocks_outside_hole() -> None:
    env = PointMassWall()
    obs = _drive(env, (0.1, 0.1), (1.0, 0.0), 30)
    # The float32 observation may round a point just left of the wall to 0.5; the state may not.
    assert 0.45 < env.position[0] < 0.5 and obs[0] <= 0.5 and obs[1] == pytest.approx(0.1)
    # The end point (0.52, 0.41) is level with the hole but the segment meets the wall at y = 0.39.
    env.reset(seed=0, options={"position": (0.47, 0.36)})
    obs, *_ = env.step(np.array([1.0, 1.0], dtype=np.float32))
    assert obs[0] == pytest.approx(0.47) and obs[1] == pytest.approx(0.41)
    # Blocked from the right side too.
    obs = _drive(env, (0.8, 0.9), (-1.0, 0.0), 30)
    assert 0.5 <= env.position[0] <= 0.55 + 1e-9


def test_point_mass_wall_passes_through_hole() -> None:
    env = PointMassWall()
    obs = _drive(env, (0.1, 0.5), (1.0, 0.0), 30)
    assert obs[0] == pytest.approx(1.0)
    # From the real start: up to the hole, right through it, then up to the goal.
    env.reset(seed=1)
    for action, steps in (((0.0, 1.0), 9), ((1.0, 0.0), 18), ((0.0, 1.0), 9)):
        for _ in range(steps):
            obs, reward, terminated, _, info = env.step(np.asarray(action, dtype=np.float32))
            assert not terminated
    assert info["is_success"] and reward == pytest.approx(-info["distance"])


def test_point_mass_goal_change() -> None:
    env = PointMassWall(goal_change_episode=2, new_goal=(0.95, 0.05), start_noise=0.0)
    rewards = []
    for _ in range(4):
        env.reset(seed=0, options={"position": (0.95, 0.05)})
        _, reward, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        rewards.append(reward)
    assert rewards[0] == pytest.approx(-0.9) and rewards[1] == pytest.approx(-0.9)
    assert rewards[2] == 0.0 and rewards[3] == 0.0 and info["is_success"]


@pytest.mark.parametrize("env_id", ["sb3_aif/PointMassWall-v0", "sb3_aif/SparseMountainCar-v0"])
def test_seeding_is_reproducible(env_id: str) -> None:
    trajectories = []
    for _ in range(2):
        env = gym.make(env_id, action_repeat=2)
        obs, _ = env.reset(seed=123)
        env.action_space.seed(7)
        trajectory = [obs]
        for _ in range(20):
            obs, reward, *_ = env.step(env.action_space.sample())
            trajectory.append(np.append(obs, reward))
        trajectories.append(np.concatenate(trajectory))
    np.testing.assert_array_equal(trajectories[0], trajectories[1])
    env = gym.make(env_id)
    assert not np.array_equal(env.reset(seed=123)[0], env.reset(seed=124)[0])


def test_point_mass_render() -> None:
    env = PointMassWall(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame is not None and frame.shape == (128, 128, 3) and frame.dtype == np.uint8


def test_point_mass_can_observe_its_goal_and_the_change():
    from sb3_aif.envs.point_mass import PointMassWall

    env = PointMassWall(observe_goal=True, goal_change_episode=1)
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (4,) and env.observation_space.contains(obs)
    np.testing.assert_allclose(obs[2:], (0.95, 0.95))
    np.testing.assert_allclose(obs[:2], env.position, rtol=1e-6)
    obs, *_ = env.step(np.array([1.0, 1.0]))
    np.testing.assert_allclose(obs[2:], (0.95, 0.95))
    obs, _ = env.reset()
    np.testing.assert_allclose(obs[2:], (0.95, 0.05))  # the moved goal is in the observation
    assert PointMassWall().reset(seed=0)[0].shape == (2,)
