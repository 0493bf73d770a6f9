"""The reward model fitted on each env's newest steps (``reward_window``), the ensemble on all of them."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_aif  # noqa: F401  (registers the tasks)
from sb3_aif import AIF, CHI
from sb3_aif.common.model_learning import replay_transitions

from .test_aif_value import filled_buffer


@pytest.mark.parametrize("n_rows", [37, 90])  # 90 > 50 rows: the buffer has wrapped
def test_recent_rows_are_each_envs_newest(n_rows):
    buffer, steps = filled_buffer(n_rows, 50)
    states, _, _, rewards = replay_transitions(buffer, th.device("cpu"), recent=10)
    assert states.shape == (20, 2)
    for env in range(2):
        newest = np.stack([s for s, _, _ in steps[env][-10:]])
        got = states.numpy()[env::2]  # rows are (position, env) flattened, one position per step
        # A wrapped buffer stores the newest steps around its write position: compare as sets of rows.
        assert sorted(map(tuple, got.round(5))) == sorted(map(tuple, newest.round(5)))
    everything = replay_transitions(buffer, th.device("cpu"))[0]
    assert everything.shape[0] == 2 * min(n_rows, 50)


def test_the_reward_model_forgets_what_left_the_window():
    # The point mass whose goal moves after 3 episodes of 20 steps; the goal is not observed.
    env = gym.make("sb3_aif/PointMassWall-v0", episode_steps=20, goal_change_episode=3)
    tiny = dict(ensemble_size=2, horizon=3, n_candidates=16, top_k=4, n_iterations=1, n_epochs=30)
    model = AIF("MlpPolicy", env, reward_window=40, seed=0, **tiny)
    model.learn(120)  # episodes 0-5: the last 40 steps all have the new goal
    obs = th.as_tensor(model.replay_buffer.observations[:120, 0])
    nxt = th.as_tensor(model.replay_buffer.next_observations[:120, 0])
    new_reward = -th.linalg.norm(nxt - th.tensor([0.95, 0.05]), dim=-1)
    with th.no_grad():
        predicted = model.policy.reward_model(obs, th.zeros(120, 2), nxt)
    # Fitted on the new goal's rows only, it predicts their reward; fitted on all rows it blends both goals
    # (0.17 on these rows).
    assert (predicted[80:] - new_reward[80:]).abs().mean() < 0.05
    with pytest.raises(ValueError, match="reward_window must be an integer >= 1"):
        CHI("MlpPolicy", env, reward_window=0)
