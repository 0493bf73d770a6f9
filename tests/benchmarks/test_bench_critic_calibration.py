"""The critic-calibration study: discounted returns by hand, and a CHI checkpoint read back and calibrated."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.monitor import Monitor

from benchmarks.harness import checkpoints
from benchmarks.studies.critic_calibration import buffer_episodes, calibration, discounted_to_go, markdown
from sb3_aif import AIF, CHI

EPISODE = 20


def pendulum() -> gym.Env:
    return Monitor(gym.make("Pendulum-v1", max_episode_steps=EPISODE))


def test_discounted_returns_by_hand() -> None:
    # 1 + 0.5 * 0 + 0.25 * 2 = 1.5; 0 + 0.5 * 2 = 1; 2.
    np.testing.assert_allclose(discounted_to_go(np.array([1.0, 0.0, 2.0]), 0.5), [1.5, 1.0, 2.0])


def test_a_chi_checkpoint_is_calibrated_against_its_own_episodes(tmp_path) -> None:
    model = CHI(
        "MlpPolicy", checkpoints.ResetSnapshot(pendulum()), seed=0, learning_starts=10, batch_size=8,
        ensemble_size=2, horizon=2, n_candidates=12, n_iterations=2, n_epochs=2, gamma=0.9,
        policy_kwargs=dict(net_arch=[8], model_net_arch=[8], reward_net_arch=[8]),
    )  # fmt: skip
    model.learn(3 * EPISODE)
    path = tmp_path / "job.ckpt"
    checkpoints.save(path, model, model.get_env().envs[0], {})
    loaded = checkpoints.read_model(path)
    assert loaded.get_env() is None and loaded.replay_buffer.pos == 3 * EPISODE
    episodes = buffer_episodes(loaded)
    assert [len(r) for _, r in episodes] == [EPISODE] * 3
    result = calibration(loaded, pendulum, episodes=2, steps=5)
    last = result["behaviour"][-1]
    obs, rewards = loaded.replay_buffer.observations[2 * EPISODE : 3 * EPISODE, 0], episodes[2][1]
    # The return that followed each of the first 5 states, summed term by term.
    real = [sum(0.9**k * rewards[t + k] for k in range(EPISODE - t)) for t in range(5)]
    with th.no_grad():
        states = th.as_tensor(obs[:5])
        value = th.cat(loaded.critic(states, loaded.actor(states, deterministic=True)), 1).min(1).values
    assert last["episode"] == 3 and last["return"] == pytest.approx(float(rewards.sum()))
    assert last["real"] == pytest.approx(float(np.mean(real))) and last["value"] == pytest.approx(
        value.mean().item()
    )
    assert [r["seed"] for r in result["actor"]] == [100, 101]
    assert all(r["decisions"] == EPISODE for r in result["actor"])
    assert "| SAC's actor | 101 | 20 |" in markdown(result, "test")
    with pytest.raises(ValueError, match="no critic value"):
        calibration(AIF("MlpPolicy", pendulum(), ensemble_size=2, policy_kwargs=dict(net_arch=[8])), pendulum)
