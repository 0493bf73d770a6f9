"""SB3 conformance of CHI: the behaviours SB3's own test suite checks for every algorithm."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import (
    CheckpointCallback,
    ConvertCallback,
    EvalCallback,
    StopTrainingOnMaxEpisodes,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

import sb3_aif  # noqa: F401  (registers the task ids)
from sb3_aif import CHI
from sb3_aif.chi import CHIPolicy
from sb3_aif.common.model_learning import replay_transitions

#: A CHI small enough for CPU tests: tiny networks, buffers, planner and model fits.
SMALL = dict(
    learning_starts=30,
    buffer_size=600,
    batch_size=16,
    ensemble_size=2,
    horizon=3,
    n_candidates=12,
    n_iterations=2,
    n_epochs=2,
    model_batch_size=32,
    policy_kwargs=dict(net_arch=[16, 16], model_net_arch=[16], reward_net_arch=[16]),
)


def pendulum(**kwargs) -> gym.Env:
    """Pendulum with short episodes, so that episode-based frequencies come round quickly."""
    return gym.make("Pendulum-v1", max_episode_steps=40, **kwargs)


def small_chi(env=None, **kwargs) -> CHI:
    config = {**SMALL, **kwargs}
    return CHI("MlpPolicy", pendulum() if env is None else env, **config)


@pytest.mark.parametrize("train_freq", [4, (4, "step"), (1, "episode")])
def test_run_save_load_learn_again(tmp_path, train_freq):
    model = small_chi(train_freq=train_freq, seed=0)
    model.learn(120)
    assert model.n_model_fits >= 2 and model.policy.plans
    model.save(tmp_path / "chi")
    loaded = CHI.load(tmp_path / "chi", env=pendulum())
    assert loaded.n_model_fits == model.n_model_fits
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded.num_timesteps >= 180
    assert loaded.n_model_fits > model.n_model_fits


def test_model_train_freq_in_steps():
    model = small_chi(model_train_freq=(25, "step"), seed=0)
    model.learn(130)
    # First fit after learning_starts (step 31), then every 25 steps.
    assert model.n_model_fits == 1 + (130 - 31) // 25


@pytest.mark.parametrize("bad", [(1, "epoch"), (1.5, "step")])
def test_bad_train_freq_raises(bad):
    with pytest.raises(ValueError):
        small_chi(train_freq=bad)
    with pytest.raises(ValueError):
        small_chi(model_train_freq=bad)


def test_sac_arguments_keep_their_meaning():
    model = small_chi(learning_rate=1e-3, tau=0.01, gamma=0.9, ent_coef=0.1, gradient_steps=2, seed=0)
    assert (model.tau, model.gamma, model.gradient_steps) == (0.01, 0.9, 2)
    assert model.actor.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    assert float(model.ent_coef_tensor) == pytest.approx(0.1)
    assert isinstance(model, SAC) and isinstance(model.policy, CHIPolicy)
    assert model.policy.planner.update == "mirror"


def test_a_deterministic_plan_draws_its_alternative_from_the_state_predict_returned():
    # The mixture proposal's second source is the previous plan: a deterministic predict takes it from its
    # state (the amortised proposal alone needs none).
    model = small_chi(seed=0)
    model.learn(80)
    obs = np.stack([model.observation_space.sample() for _ in range(2)])
    cold, state = model.predict(obs, deterministic=True)
    assert model.policy.proposal == "mixture" and state[0].shape == (2, model.policy.planner.horizon, 1)
    warm, _ = model.predict(obs, state=state, deterministic=True)
    assert not np.array_equal(warm, cold)
    restarted, _ = model.predict(obs, state=state, episode_start=np.array([True, True]), deterministic=True)
    np.testing.assert_array_equal(restarted, cold)
    amortised = small_chi(seed=0, proposal="amortised")
    amortised.learn(80)
    assert amortised.predict(obs, deterministic=True)[1] is None


def test_save_load_identical_predictions(tmp_path):
    model = small_chi(seed=0)
    model.learn(80)
    obs = np.stack([model.observation_space.sample() for _ in range(5)])
    planned, _ = model.predict(obs, deterministic=True)
    amortised, _ = model.predict_amortised(obs, deterministic=True)
    # Deterministic planning is a function of the observation and the weights only.
    np.testing.assert_array_equal(planned, model.predict(obs, deterministic=True)[0])
    model.save(tmp_path / "chi")
    loaded = CHI.load(tmp_path / "chi")
    np.testing.assert_array_equal(planned, loaded.predict(obs, deterministic=True)[0])
    np.testing.assert_array_equal(amortised, loaded.predict_amortised(obs, deterministic=True)[0])
    for key, value in model.policy.state_dict().items():
        th.testing.assert_close(value, loaded.policy.state_dict()[key], rtol=0, atol=0)
    assert any(k.startswith("ensemble.") for k in loaded.policy.state_dict())
    assert any(k.startswith("reward_model.") for k in loaded.policy.state_dict())
    # The policy alone saves and loads too.
    model.policy.save(tmp_path / "policy")
    policy = CHIPolicy.load(tmp_path / "policy")
    np.testing.assert_array_equal(planned, policy.predict(obs, deterministic=True)[0])
    # Missing parameters are refused, as in SB3.
    params = model.get_parameters()
    params["policy"].pop(next(k for k in params["policy"] if k.startswith("ensemble.")))
    with pytest.raises(RuntimeError):
        loaded.set_parameters(params, exact_match=True)


def test_replay_buffer_save_load(tmp_path):
    model = small_chi(seed=0)
    model.learn(50)
    model.save_replay_buffer(tmp_path / "buffer")
    other = small_chi(seed=1)
    other.load_replay_buffer(tmp_path / "buffer")
    assert other.replay_buffer.pos == model.replay_buffer.pos
    np.testing.assert_array_equal(other.replay_buffer.observations, model.replay_buffer.observations)
    other.fit_models()
    assert other.n_model_fits == 1


@pytest.mark.parametrize("planned", [True, False])
@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_shapes_and_bounds(planned, deterministic):
    model = small_chi(seed=0)
    model.learn(60)
    assert model.policy.plans
    predict = model.predict if planned else model.predict_amortised
    low, high = model.action_space.low, model.action_space.high
    single = model.observation_space.sample()
    action, state = predict(single, deterministic=deterministic)
    assert action.shape == model.action_space.shape
    if planned and deterministic:  # the plan for the next call (the policy keeps a learning-time one)
        assert state[0].shape == (1, model.policy.planner.horizon, *model.action_space.shape)
    else:
        assert state is None
    assert np.all(action >= low) and np.all(action <= high)
    batch = np.stack([model.observation_space.sample() for _ in range(3)])
    actions, _ = predict(batch, deterministic=deterministic)
    assert actions.shape == (3, *model.action_space.shape)
    assert np.all(actions >= low) and np.all(actions <= high)
    env = pendulum()
    obs = env.reset(seed=0)
    with pytest.raises(ValueError, match="tuple"):
        predict(obs, deterministic=deterministic)


def test_unfitted_model_acts_with_the_actor():
    model = small_chi(seed=0)
    obs = model.observation_space.sample()
    assert not model.policy.plans
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], model.predict_amortised(obs, deterministic=True)[0]
    )


def _actions_and_rewards(seed: int) -> tuple[np.ndarray, np.ndarray]:
    env = pendulum()
    model = small_chi(env, seed=seed)
    actions, rewards = [], []

    def record(local_vars, _globals):
        actions.append(local_vars["actions"].copy())
        rewards.append(local_vars["rewards"].copy())

    model.learn(90, callback=ConvertCallback(record))
    return np.concatenate(actions), np.concatenate(rewards)


def test_seeded_runs_are_identical():
    a1, r1 = _actions_and_rewards(0)
    a2, r2 = _actions_and_rewards(0)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(r1, r2)
    a3, _ = _actions_and_rewards(1)
    assert not np.array_equal(a1, a3)


def test_callbacks_and_progress_bar(tmp_path):
    model = small_chi(seed=0)
    eval_cb = EvalCallback(pendulum(), n_eval_episodes=1, eval_freq=50, log_path=str(tmp_path), warn=False)
    checkpoint = CheckpointCallback(save_freq=50, save_path=str(tmp_path / "ckpt"), name_prefix="chi")
    stop = StopTrainingOnMaxEpisodes(max_episodes=2)
    model.learn(400, callback=[eval_cb, checkpoint, stop], progress_bar=True)
    # Two episodes of 40 steps, then the stop callback ends training.
    assert model.num_timesteps == 80
    assert eval_cb.last_mean_reward is not None and np.isfinite(eval_cb.last_mean_reward)
    saved = sorted((tmp_path / "ckpt").glob("chi_*_steps.zip"))
    assert saved
    CHI.load(saved[-1]).predict(model.observation_space.sample(), deterministic=True)


def test_two_envs():
    env = make_vec_env(pendulum, n_envs=2, seed=0)
    model = small_chi(env, seed=0)
    model.learn(100)
    assert model.n_model_fits >= 1 and model.policy.plans
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (2, 1)


def test_plan_logging(tmp_path):
    model = small_chi(seed=0, kl_tol=1e-3)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(120, log_interval=1)
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    keys = ("plan/iterations", "plan/amortised_std", "plan/kl_init_final", "plan/time_ms")
    logged = [row for row in rows if row.get("plan/iterations")]
    assert logged, "no planned step was logged"
    for row in logged:
        values = [float(row[k]) for k in keys]
        assert all(np.isfinite(values))
        assert 1 <= values[0] <= model.n_iterations and 0 < values[1] <= 1 and values[2] >= 0
    assert any(row.get("train/model_nll") for row in rows)


def test_export_to_sac(tmp_path):
    model = small_chi(seed=0)
    model.learn(80)
    sac = model.to_sac(tmp_path / "sac")
    assert type(sac) is SAC
    loaded = SAC.load(tmp_path / "sac", env=pendulum())
    obs = np.stack([model.observation_space.sample() for _ in range(4)])
    expected, _ = model.predict_amortised(obs, deterministic=True)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)
    np.testing.assert_array_equal(sac.predict(obs, deterministic=True)[0], expected)
    th.testing.assert_close(loaded.log_ent_coef, model.log_ent_coef)
    loaded.learn(20)


class _SpacesEnv(gym.Env):
    """An env with given spaces, for construction-time checks."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


BOX = spaces.Box(-1.0, 1.0, (3,), np.float32)


@pytest.mark.parametrize(
    "observation_space, action_space, match",
    [
        (BOX, spaces.Discrete(3), "Box action"),
        (BOX, spaces.Box(-np.inf, np.inf, (2,), np.float32), "bounded"),
        (spaces.Dict({"x": BOX}), BOX, "Dict"),
        (spaces.Box(0, 255, (16, 16, 3), np.uint8), BOX, "image"),
        (spaces.Box(-1.0, 1.0, (2, 2), np.float32), BOX, "1-D"),
    ],
)
def test_bad_spaces_raise(observation_space, action_space, match):
    with pytest.raises(ValueError, match=match):
        CHI("MlpPolicy", _SpacesEnv(observation_space, action_space))


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="policy_kwargs"):
        small_chi(policy_kwargs=dict(horizon=3))
    with pytest.raises(ValueError, match="random"):
        small_chi(objective="random")
    with pytest.raises(ValueError, match="beta"):
        small_chi(beta=0.0)
    with pytest.raises(ValueError, match="kl_tol"):
        small_chi(kl_tol=-1.0)
    with pytest.raises(ValueError, match="environment"):
        CHI("MlpPolicy")


def test_shorthand_and_env_id():
    assert isinstance(CHI(pendulum(), **SMALL).policy, CHIPolicy)
    assert CHI("Pendulum-v1", **SMALL).action_space.shape == (1,)


def test_information_gain_objective():
    model = small_chi(objective="feef", info_weight=1.0, seed=0)
    model.learn(60)
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(2)]))
    candidates = th.rand(2, 5, model.horizon, 1) * 2 - 1
    scores = model.policy.score_sequences(obs, candidates)
    # Two members fitted on their own bootstraps disagree somewhere: the score carries information gain.
    assert (scores.epistemic > 0).any()
    th.testing.assert_close(scores.score, scores.extrinsic + scores.epistemic)


def test_memory_efficient_buffer_rows():
    model = small_chi(
        seed=0, optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False)
    )
    model.learn(100)
    states, _, next_states, _ = replay_transitions(model.replay_buffer, model.device)
    # Two episode ends (steps 40 and 80) have no stored next state and are left out.
    assert states.shape[0] == 100 - 2
    buffer = model.replay_buffer
    obs = th.as_tensor(buffer.observations[:101, 0])
    kept = th.as_tensor(buffer.dones[:100, 0] == 0)
    th.testing.assert_close(next_states, obs[1:][kept])


def planned_action_error(model: CHI) -> float:
    """Mean squared distance of the actor's mean action from the planned actions of the replay buffer."""
    buffer = model.replay_buffer
    rows = slice(model._planned_rows_from, buffer.pos)
    obs = th.as_tensor(buffer.observations[rows, 0], dtype=th.float32)
    with th.no_grad():
        actor = model.actor(obs, deterministic=True).numpy()
    return float(np.mean((actor - buffer.actions[rows, 0]) ** 2))


@pytest.mark.parametrize("distill_loss", ["nll", "mse"])
def test_distillation_pulls_the_actor_to_the_planned_actions(tmp_path, distill_loss):
    plain = small_chi(seed=0)
    plain.learn(300)
    distilled = small_chi(seed=0, distill_weight=5.0, distill_loss=distill_loss)
    distilled.set_logger(configure(str(tmp_path), ["csv"]))
    distilled.learn(300)
    # Planning starts after the first fit, at the end of the random warm-up: those rows are not targets.
    assert plain._planned_rows_from == distilled._planned_rows_from == SMALL["learning_starts"] + 1
    assert planned_action_error(distilled) < 0.5 * planned_action_error(plain)
    with open(tmp_path / "progress.csv") as f:
        logged = [row["train/distill_loss"] for row in csv.DictReader(f)]
    assert any(value not in ("", "0.0") for value in logged)
    assert "train/distill_loss" not in plain.logger.name_to_value


def test_distillation_survives_save_and_load(tmp_path):
    model = small_chi(seed=0, distill_weight=1.0)
    model.learn(100)
    model.save(tmp_path / "chi")
    loaded = CHI.load(tmp_path / "chi", env=pendulum())
    assert loaded.distill_weight == 1.0 and loaded._planned_rows_from == model._planned_rows_from
    loaded.load_replay_buffer(_save_buffer(model, tmp_path))
    before = planned_action_error(loaded)
    loaded.learn(200, reset_num_timesteps=False)
    # The loaded model's optimiser carries the hook: the actor still moves toward the plans.
    assert loaded._distill_losses and planned_action_error(loaded) < before


def _save_buffer(model: CHI, tmp_path) -> str:
    path = str(tmp_path / "buffer")
    model.save_replay_buffer(path)
    return path


@pytest.mark.parametrize("weight", [-1.0, float("nan"), "0.5"])
def test_bad_distill_weight_raises(weight):
    with pytest.raises(ValueError, match="distill_weight"):
        small_chi(distill_weight=weight)
    with pytest.raises(ValueError, match="distill_loss"):
        small_chi(distill_weight=1.0, distill_loss="kl")
