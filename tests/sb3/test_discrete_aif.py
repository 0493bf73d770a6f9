"""DiscreteAIF on real gymnasium envs: spaces, learning the true model, SB3 plumbing, the chemotaxis env."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import sb3_aif  # noqa: F401  (registers the envs)
from aif_core.discrete import dirichlet_mean, infer_states, select_actions, transition_log_prior
from aif_core.recursive_efe import recursive_efe
from sb3_aif import DiscreteAIF
from sb3_aif.envs.chemotaxis import NEGATIVE, POSITIVE, RUN, TUMBLE, Chemotaxis


def _lake() -> gym.Env:
    return gym.make("FrozenLake-v1", map_name="4x4", is_slippery=False)


@pytest.mark.parametrize(
    ("env_id", "message"),
    [
        ("Pendulum-v1", "supports Discrete actions with Discrete observations"),
        ("CartPole-v1", "got the observation space Box"),
    ],
)
def test_bad_spaces_say_what_is_supported(env_id: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DiscreteAIF(env_id)


@pytest.mark.parametrize("planner", ["enumerate", "recursive"])
def test_epistemic_agent_learns_the_true_transitions(planner: str) -> None:
    env = _lake()
    model = DiscreteAIF(env, strategy="epistemic", planner=planner, seed=0)
    prior = model.policy.b.clone()
    model.learn(800)
    p = env.unwrapped.P
    learned = (model.policy.b - prior).numpy()  # counts on top of the flat prior
    checked = 0
    for s, actions in p.items():
        for a, outcomes in actions.items():
            if learned[a, :, s].sum() == 0:
                continue
            ((_, s_next, _, _),) = outcomes
            assert learned[a, :, s].argmax() == s_next and learned[a, s_next, s] == learned[a, :, s].sum()
            checked += 1
    assert checked >= 35  # epistemic value drives it through most of the 44 (state, action) pairs


def _reaches_goal(model: DiscreteAIF, start: int, steps: int = 3) -> bool:
    env = _lake()
    env.reset(seed=0)
    env.unwrapped.s = obs = start
    state = None
    for _ in range(steps):
        action, state = model.predict(obs, state=state, deterministic=True)
        obs, reward, terminated, _, _ = env.step(int(action))
        if terminated:
            return reward > 0
    return False


def test_efe_agent_reaches_the_goal_within_its_horizon_after_learning() -> None:
    untrained = DiscreteAIF(_lake(), planner="enumerate", policy_len=3, instrumental_weight=10.0, seed=0)
    starts = (10, 13, 14)  # two or three steps from the goal: within the 3-step policies
    assert not all(_reaches_goal(untrained, s) for s in starts)
    model = untrained.learn(1500)
    assert model.policy.log_preferences()[15].item() == pytest.approx(1.0)  # reward on arriving at the goal
    assert all(_reaches_goal(model, s) for s in starts)


def test_sb3_plumbing(tmp_path: Path) -> None:
    class Count(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 60

    venv = make_vec_env(_lake, n_envs=2, seed=0)
    model = DiscreteAIF("MlpPolicy", venv, strategy="random", absorbing_terminals=False, seed=1)
    model.learn(200, callback=Count(), progress_bar=True)
    assert model.num_timesteps == 60  # the callback stopped it
    # One count per transition on a prior of 0.1/S per entry; the step on which the callback stops is not
    # learned (as in SB3).
    assert float(model.policy.b.sum()) == pytest.approx(4 * 16 * 0.1 + 58)
    model.save(tmp_path / "m")
    loaded = DiscreteAIF.load(tmp_path / "m", env=venv)
    assert th.equal(loaded.policy.b, model.policy.b) and loaded.strategy == "random"
    assert th.equal(loaded.policy.q, model.policy.q)
    actions, (belief, last) = loaded.predict(np.array([0, 5]), deterministic=True)
    assert actions.shape == (2,) and belief.shape == (2, 16) and np.array_equal(last, actions)
    same = [DiscreteAIF(_lake(), seed=3).learn(50).policy.b for _ in range(2)]
    assert th.equal(*same)


def test_recursive_agent_plans_past_any_enumerated_horizon() -> None:
    """The goal of the 4x4 lake is 6 steps from the start; the recursion finds the way once it has learned
    the lake, with its default settings."""
    model = DiscreteAIF(_lake(), seed=0)
    assert not _reaches_goal(model, 0, steps=6)
    model.learn(1000)
    assert _reaches_goal(model, 0, steps=6)
    assert model.policy.terminal[15] and (model.policy.step_value[:, 15] == 0.0).all()  # nothing to gain


def test_incremental_plan_equals_a_plan_from_scratch() -> None:
    """The columns refreshed after each step and the warm-started plan equal a full recomputation on the
    learned model, and ``horizon=H`` plans exactly H steps."""
    env = gym.make("FrozenLake-v1", map_name="4x4")  # slippery: three successors per move
    model = DiscreteAIF(env, seed=1).learn(600)
    policy = model.policy
    transitions, step_value = policy.transitions.clone(), policy.step_value.clone()
    policy.refresh()
    assert th.allclose(policy.transitions, transitions) and th.allclose(policy.step_value, step_value)
    for _ in range(500):
        policy.plan()
    q, _, _ = recursive_efe(transitions, step_value, 10_000, policy.discount, tolerance=1e-12)
    assert th.allclose(policy.q, q, rtol=1e-4, atol=1e-6)
    fixed = DiscreteAIF(env, horizon=3, discount=1.0, seed=1).learn(300).policy
    q3, _, _ = recursive_efe(fixed.transitions, fixed.step_value, 3, 1.0)
    assert th.allclose(fixed.q, q3)


def test_a_large_fully_observed_model_plans_on_its_counted_entries(tmp_path: Path) -> None:
    """Taxi's 6 x 500 x 500 model backs up on its counted transitions: the same model as the concentrations'
    Dirichlet means, the same plan as the dense recursion, counted afresh after loading; beliefs are one-hot
    and actions the argmax of phi_u, as the general path gives them."""
    env = gym.make("Taxi-v4")
    model = DiscreteAIF(env, seed=0).learn(400)
    policy = model.policy
    assert policy.counted and not DiscreteAIF(gym.make("FrozenLake-v1"), seed=0).policy.counted
    counts = policy.counts()
    assert len(counts.count) < 400  # a few hundred entries, not 1.5 million
    th.testing.assert_close(counts.dense(), dirichlet_mean(policy.b).float())
    th.testing.assert_close(counts.dense(), policy.transitions)
    for _ in range(300):
        policy.plan()
    # Against float64 (float32's dense sums over 500 successors drift by ~1e-2 here, the counted ones less).
    exact = dirichlet_mean(policy.b), policy.step_value.double()
    q, _, _ = recursive_efe(*exact, 10_000, policy.discount, tolerance=1e-12)
    th.testing.assert_close(policy.q.double(), q, rtol=1e-4, atol=1e-3)
    obs = th.tensor([3, 77, 499])
    prior = transition_log_prior(policy.b.expand(3, *policy.b.shape), policy.infer(obs, None, None), obs % 6)
    th.testing.assert_close(policy.infer(obs, None, None), infer_states(policy.log_a, obs, prior))
    belief = policy.infer(obs, None, None)
    expected = select_actions(policy.action_probabilities(belief), False, deterministic=True)
    assert th.equal(policy.act(belief, deterministic=False), expected)
    model.save(tmp_path / "taxi")
    loaded = DiscreteAIF.load(tmp_path / "taxi").policy
    th.testing.assert_close(loaded.counts().dense(), counts.dense())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"planner": "tree"}, "unknown planner 'tree'"),
        ({"discount": 1.0}, "< 1 without a horizon"),
        ({"horizon": 0}, "horizon and sweeps must be >= 1"),
        ({"planner": "recursive", "policy_len": 3}, "pass planner='enumerate'"),
    ],
)
def test_bad_planner_settings_raise(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DiscreteAIF(_lake(), **kwargs)
    assert DiscreteAIF(_lake(), policy_len=2).policy.recursive is False  # a policy length enumerates


def test_discretizer_and_shorthand() -> None:
    def sign(x: np.ndarray) -> int:
        return int(x[2] > 0)  # the pole's angle

    model = DiscreteAIF("CartPole-v1", discretizer=sign, n_observations=2, seed=0).learn(100)
    assert model.policy.b.shape == (2, 2, 2)
    action, _ = model.predict(np.zeros(4, dtype=np.float32))
    assert action in (0, 1)
    with pytest.raises(ValueError, match="needs n_observations"):
        DiscreteAIF("CartPole-v1", discretizer=sign)


def test_chemotaxis_env_follows_the_thesis_world() -> None:
    env = gym.make("sb3_aif/Chemotaxis-v0")
    obs, info = env.reset(seed=0)
    assert info["distance"] == pytest.approx(400.0)
    world: Chemotaxis = env.unwrapped
    world._heading[:] = float(th.atan2(-world._position[0, 1], -world._position[0, 0]))  # face the source
    obs, reward, term, trunc, info = env.step(RUN)
    assert obs == POSITIVE and reward == pytest.approx(1.0) and info["distance"] == pytest.approx(399.0)
    world._heading += th.pi
    obs, reward, *_ = env.step(RUN)
    assert obs == NEGATIVE and reward == pytest.approx(-1.0)
    obs, reward, *_ = env.step(TUMBLE)
    assert reward == 0.0
    steps = 3
    while not trunc:
        *_, trunc, _ = env.step(TUMBLE)
        steps += 1
    assert steps == 1000
    with pytest.raises(ValueError, match="0 \\(run\\) or 1 \\(tumble\\)"):
        env.step(2)
