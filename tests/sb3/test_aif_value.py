"""AIF's value past the horizon: its targets read from a real SB3 replay buffer, and its pull on the plan."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer

import sb3_aif  # noqa: F401  (registers the tasks)
from aif_core import Objective
from aif_core.value import StateValueModel
from sb3_aif import AIF
from sb3_aif.common.model_learning import replay_returns

TINY = dict(
    ensemble_size=2,
    horizon=6,
    n_candidates=64,
    top_k=8,
    n_iterations=3,
    n_epochs=5,
    compile_rollout=False,
    policy_kwargs=dict(net_arch=[32, 32], reward_net_arch=[32, 32]),
)


def filled_buffer(n_rows: int, size: int, seed: int = 0) -> tuple[ReplayBuffer, list[list[tuple]]]:
    """A 2-env buffer of ``size`` rows filled with ``n_rows`` random steps, and each env's steps in order."""
    rng = np.random.default_rng(seed)
    obs_space = gym.spaces.Box(-10, 10, (2,), np.float32)
    act_space = gym.spaces.Box(-1, 1, (1,), np.float32)
    # SB3 shares buffer_size among the envs: ``size`` rows of 2 envs each.
    buffer = ReplayBuffer(2 * size, obs_space, act_space, n_envs=2, handle_timeout_termination=True)
    steps: list[list[tuple]] = [[], []]
    for _ in range(n_rows):
        obs = rng.normal(size=(2, 2)).astype(np.float32)
        reward = rng.integers(0, 2, size=2).astype(np.float32)
        done = rng.random(2) < 0.15
        timeout = done & (rng.random(2) < 0.5)
        infos = [{"TimeLimit.truncated": bool(t)} for t in timeout]
        buffer.add(obs, obs + 1, rng.uniform(-1, 1, (2, 1)), reward, done, infos)
        for env in range(2):
            steps[env].append((obs[env], float(reward[env]), bool(done[env])))
    return buffer, steps


def forward_returns(steps: list[tuple], objective: Objective, gamma: float) -> list[float]:
    """Each step's return by a forward sum to its episode's end, then the last value repeated."""
    values = [objective.extrinsic_value(th.tensor(r, dtype=th.float64)).item() for _, r, _ in steps]
    out = []
    for t in range(len(steps)):
        end = next((k for k in range(t, len(steps)) if steps[k][2]), len(steps) - 1)
        total = sum(gamma ** (k - t) * values[k] for k in range(t, end))
        out.append(total + gamma ** (end - t) * values[end] / (1 - gamma))
    return out


@pytest.mark.parametrize("n_rows", [37, 90])  # 90 > 50 rows: the buffer has wrapped
def test_replay_returns_follow_each_env_in_time_order(n_rows):
    size, gamma = 50, 0.8
    objective = Objective("feef", preferred_reward=1.0)
    buffer, steps = filled_buffer(n_rows, size)
    states, returns = replay_returns(buffer, objective, gamma, th.device("cpu"))
    kept = min(n_rows, size)
    assert states.shape == (kept * 2, 2) and returns.shape == (kept * 2,)
    for env in range(2):
        ordered = steps[env][n_rows - kept :]  # the rows a wrapped buffer still holds
        expected = forward_returns(ordered, objective, gamma)
        rows = np.arange(kept) * 2 + env  # rows are (time, env) flattened
        np.testing.assert_allclose(states[rows].numpy(), np.stack([s for s, _, _ in ordered]))
        np.testing.assert_allclose(returns[rows].numpy(), expected, rtol=1e-5, atol=1e-5)


def mountain_car(seed: int = 0) -> AIF:
    env = gym.make("sb3_aif/SparseMountainCar-v0", episode_steps=150)
    return AIF("MlpPolicy", env, preferred_reward=1.0, terminal_value=True, seed=seed, **TINY)


def test_value_is_fitted_with_the_models_and_saved(tmp_path):
    model = mountain_car()
    model.learn(300)
    assert model.policy.value_fits.item() == model.n_model_fits >= 1
    assert "train/value_loss" in model.logger.name_to_value
    # No reward was seen: every FEEF return is -1/2 per step repeated, -1/2 / (1 - gamma).
    states = th.as_tensor(model.replay_buffer.observations[:300, 0])
    with th.no_grad():
        np.testing.assert_allclose(model.policy.value_model(states).numpy(), -0.5 / (1 - 0.99), rtol=1e-3)
    model.save(tmp_path / "m")
    loaded = AIF.load(tmp_path / "m")
    obs = model.replay_buffer.observations[:5, 0]
    assert loaded.policy.value_fits.item() == model.n_model_fits
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )


def test_the_value_steers_the_plan_and_a_constant_value_changes_nothing():
    model = mountain_car()
    model.learn(300)  # the models learn the car's dynamics from random actions
    policy = model.policy
    start = th.tensor([[-0.5, 0.0]] * 8) + th.randn(8, 2) * th.tensor([0.05, 0.0])
    policy.value_fits.zero_()
    plain = policy.plan(start, deterministic=True)
    plain_extrinsic = policy.last_plan["extrinsic"]

    def value_of(fn) -> StateValueModel:
        states = th.rand(4000, 2) * th.tensor([1.8, 0.14]) - th.tensor([1.2, 0.07])
        value = StateValueModel(2, (32, 32))
        value.fit(states, fn(states), n_epochs=40, batch_size=128, learning_rate=3e-3)
        return value

    policy.value_fits.fill_(1)
    policy.value_model = value_of(lambda s: th.full_like(s[:, 0], -7.0))
    shifted = policy.plan(start, deterministic=True)
    # A constant adds the same to every candidate: the same plan, its extrinsic value moved by the constant.
    th.testing.assert_close(shifted, plain, atol=1e-3, rtol=0)
    assert policy.last_plan["extrinsic"] == pytest.approx(plain_extrinsic - 7.0, abs=0.05)
    # A value rising (falling) with the position: the plan pushes right (left) from rest.
    policy.value_model = value_of(lambda s: 200.0 * s[:, 0])
    right = policy.plan(start, deterministic=True)
    policy.value_model = value_of(lambda s: -200.0 * s[:, 0])
    left = policy.plan(start, deterministic=True)
    assert (right > 0.3).all() and (left < -0.3).all()


def test_bad_gamma_raises():
    with pytest.raises(ValueError, match="gamma"):
        AIF("MlpPolicy", "Pendulum-v1", terminal_value=True, gamma=1.0, **TINY)


def test_time_limits_and_the_newest_rows_bootstrap_with_the_fitted_value():
    gamma, size, n_rows, c = 0.8, 50, 37, 3.0
    objective = Objective("reward")
    buffer, steps = filled_buffer(n_rows, size)
    states, returns = replay_returns(
        buffer, objective, gamma, th.device("cpu"), value=lambda s: th.full(s.shape[:1], c)
    )
    timeouts = buffer.timeouts[:n_rows] > 0
    for env in range(2):
        rewards = [r for _, r, _ in steps[env]]
        ends = [d for _, _, d in steps[env]]
        expected, ahead = [], None
        for t in range(n_rows - 1, -1, -1):
            if t == n_rows - 1 or (ends[t] and timeouts[t, env]):
                ahead = rewards[t] + gamma * c  # the future is unknown: the fitted value of s_{t+1}
            elif ends[t]:
                ahead = rewards[t] / (1 - gamma)  # terminal: absorbing
            else:
                ahead = rewards[t] + gamma * ahead
            expected.append(ahead)
        rows = np.arange(n_rows) * 2 + env
        np.testing.assert_allclose(returns[rows].numpy(), expected[::-1], rtol=1e-5, atol=1e-5)
    assert timeouts.any() and ((buffer.dones[:n_rows] > 0) & ~timeouts).any()  # both kinds of ends occur
