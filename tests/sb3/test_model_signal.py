"""What the default settings give a planner on Half-Cheetah (measurements on that task, as tests).

The ensemble and the reward model are fitted, as AIF fits them, on a random policy's transitions; the
networks are the cpu profile's (2 x 64) to keep the test short, every other setting is AIF's default.
"""

import math

import numpy as np
import pytest
import torch as th

pytest.importorskip("mujoco")

import gymnasium as gym  # noqa: E402
from stable_baselines3.common.logger import Logger  # noqa: E402

import sb3_aif  # noqa: E402, F401
from sb3_aif import AIF  # noqa: E402
from sb3_aif.common.model_learning import fit_models  # noqa: E402


def transitions(env: gym.Env, n: int, policy, seed: int) -> tuple[th.Tensor, ...]:
    rng = np.random.default_rng(seed)
    rows = []
    obs, _ = env.reset(seed=seed)
    while len(rows) < n:
        action = policy(rng)
        nxt, reward, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, nxt, reward))
        obs = nxt if not (terminated or truncated) else env.reset()[0]
    return tuple(th.tensor(np.array(col), dtype=th.float32) for col in zip(*rows))


@pytest.fixture(scope="module")
def fitted():
    th.manual_seed(0)
    env = gym.make("sb3_aif/HalfCheetahFlip-v0", episode_steps=100, action_repeat=2)
    model = AIF(env, policy_kwargs=dict(net_arch=[64, 64], reward_net_arch=[64, 64]), seed=0)

    def uniform(rng):
        return rng.uniform(-1, 1, 6).astype(np.float32)

    def bang_bang(rng):
        return rng.choice([-1.0, 1.0], 6).astype(np.float32)

    data = transitions(env, 2750, uniform, seed=0)
    train, held_out = tuple(t[:2500] for t in data), tuple(t[2500:] for t in data)
    fit_models(
        model.policy.ensemble, model.policy.reward_model, train, Logger(None, []), model.n_epochs,
        model.batch_size, 1e-3, model.holdout_ratio, model.cold_start, model.patience,
    )  # fmt: skip
    novel = transitions(env, 250, bang_bang, seed=1)
    return model, held_out, novel


def test_information_gain_is_low_on_familiar_states_and_ranks_novel_ones_above(fitted):
    model, familiar, novel = fitted
    policy = model.policy
    ln_e = math.log(policy.ensemble.ensemble_size)
    with th.no_grad():
        gain = [
            policy.objective.epistemic_value(*policy.ensemble(s, a)) / ln_e for s, a, *_ in (familiar, novel)
        ]
    ranked_above = (gain[1][:, None] > gain[0][None, :]).float().mean().item()
    assert gain[0].median().item() <= 0.5, gain[0].median()
    assert ranked_above >= 0.9


def test_two_scorings_of_the_same_candidates_pick_the_same_elites(fitted):
    model, familiar, _ = fitted
    policy = model.policy
    candidates = th.rand(1, 200, policy.planner.horizon, 6, generator=th.Generator().manual_seed(0)) * 2 - 1
    overlaps = []
    for row in range(0, 200, 40):
        start = familiar[0][row : row + 1]
        with th.no_grad():
            first, second = (policy.score_sequences(start, candidates).score[0] for _ in range(2))
        top = [set(s.topk(20).indices.tolist()) for s in (first, second)]
        overlaps.append(len(top[0] & top[1]) / 20)
    assert np.mean(overlaps) >= 0.5, overlaps
