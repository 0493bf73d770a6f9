"""AIF against the behaviours SB3's own test suite checks for every algorithm, plus bad input and learning."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CheckpointCallback,
    EvalCallback,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_aif  # noqa: F401  (registers the tasks)
from sb3_aif import AIF

#: A tiny but real configuration: the whole suite runs in minutes on two CPU cores.
TINY = dict(
    ensemble_size=2,
    horizon=4,
    n_candidates=16,
    top_k=4,
    n_iterations=2,
    n_epochs=2,
    policy_kwargs=dict(net_arch=[16, 16], reward_net_arch=[16]),
)


def pendulum(episode_steps: int = 50) -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=episode_steps)


@pytest.mark.parametrize("train_freq", [4, (1, "episode"), (20, "step")])
def test_run_save_load_learn_again(tmp_path, train_freq):
    model = AIF("MlpPolicy", pendulum(), train_freq=train_freq, buffer_size=500, seed=0, **TINY)
    model.learn(120)
    assert model.n_model_fits >= 1
    assert model.logger.name_to_value["train/model_nll"] != 0
    model.save(tmp_path / "aif")
    del model
    model = AIF.load(tmp_path / "aif", env=pendulum())
    model.learn(60, reset_num_timesteps=False)
    assert model.num_timesteps == 180  # learn(n) stops at n, whatever train_freq counts


@pytest.mark.parametrize("train_freq", [(1, "fortnight"), (1.5, "step")])
def test_bad_train_freq_raises(train_freq):
    with pytest.raises(ValueError):
        AIF("MlpPolicy", pendulum(), train_freq=train_freq, **TINY).learn(10)


def test_save_load_gives_identical_deterministic_predictions(tmp_path):
    env = pendulum()
    model = AIF("MlpPolicy", env, seed=1, **TINY)
    model.learn(70)
    obs = np.stack([env.observation_space.sample() for _ in range(10)])
    before, _ = model.predict(obs, deterministic=True)
    again, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, again)
    model.save(tmp_path / "aif.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = AIF.load(tmp_path / "aif.zip", env=env, device="cpu")
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(before, after, atol=1e-6)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.pos == model.replay_buffer.pos
    np.testing.assert_array_equal(loaded.replay_buffer.observations, model.replay_buffer.observations)
    # The policy alone round-trips too.
    model.policy.save(tmp_path / "policy.pth")
    policy = type(model.policy).load(tmp_path / "policy.pth")
    np.testing.assert_allclose(policy.predict(obs, deterministic=True)[0], before, atol=1e-6)


def test_a_deterministic_plan_warm_starts_from_the_state_predict_returned():
    env = pendulum()
    model = AIF("MlpPolicy", env, seed=1, **TINY)
    model.learn(70)
    obs = np.stack([env.observation_space.sample() for _ in range(2)])
    learning_start = model.policy._warm_start.clone()
    cold, state = model.predict(obs, deterministic=True)
    assert isinstance(state, tuple) and state[0].shape == (2, TINY["horizon"], 1)
    assert np.all(state[0][:, -1] == 0)  # the plan shifted by a step, a zero step appended
    warm, _ = model.predict(obs, state=state, deterministic=True)
    assert not np.array_equal(warm, cold)  # the state is read
    np.testing.assert_array_equal(warm, model.predict(obs, state=state, deterministic=True)[0])
    # An episode's start plans from zeros, env by env.
    restarted, _ = model.predict(obs, state=state, episode_start=np.array([True, True]), deterministic=True)
    np.testing.assert_array_equal(restarted, cold)
    mixed, _ = model.predict(obs, state=state, episode_start=np.array([True, False]), deterministic=True)
    np.testing.assert_array_equal(mixed, np.stack([cold[0], warm[1]]))
    assert th.equal(model.policy._warm_start, learning_start)  # the learning-time warm start is apart
    with pytest.raises(ValueError, match="second output"):
        model.predict(obs, state=(np.zeros((2, 3)),), deterministic=True)
    with pytest.raises(ValueError, match="plans of 2 envs"):
        model.predict(obs[:1], state=state, deterministic=True)


def test_evaluate_policy_plans_each_step_from_the_one_before():
    # SB3's evaluate_policy (and EvalCallback) threads predict's state through an episode and flags its
    # start: its return is that of this loop, not of plans that start cold at every step.
    model = AIF("MlpPolicy", pendulum(), seed=2, **TINY)
    model.learn(70)

    def episode_return(thread_state: bool) -> float:
        env = pendulum(20)
        obs, _ = env.reset(seed=5)
        state, total, done = None, 0.0, False
        while not done:
            action, next_state = model.predict(obs[None], state=state, deterministic=True)
            state = next_state if thread_state else None
            obs, reward, terminated, truncated, _ = env.step(action[0])
            total, done = total + float(reward), terminated or truncated
        return total

    eval_env = make_vec_env(lambda: pendulum(20), n_envs=1)
    eval_env.seed(5)
    returns, _ = evaluate_policy(
        model, eval_env, n_eval_episodes=1, deterministic=True, return_episode_rewards=True
    )
    assert returns[0] == pytest.approx(episode_return(True), rel=1e-5)
    assert episode_return(False) != pytest.approx(episode_return(True), rel=1e-5)


def test_set_parameters_errors_on_bad_parameters():
    model = AIF("MlpPolicy", pendulum(), **TINY)
    params = model.get_parameters()
    params["policy"]["ensemble.head.weight"] = th.zeros(1)
    with pytest.raises(RuntimeError):
        model.set_parameters(params, exact_match=True)
    del params["policy"]
    with pytest.raises(ValueError):
        model.set_parameters(params, exact_match=True)


def test_load_with_mismatching_env_raises(tmp_path):
    model = AIF("MlpPolicy", pendulum(), **TINY)
    model.save(tmp_path / "aif")
    with pytest.raises(ValueError, match="spaces do not match"):
        AIF.load(tmp_path / "aif", env=gym.make("sb3_aif/SparseMountainCar-v0"))


def test_predict_shapes_and_bounds():
    env = gym.make("sb3_aif/SparseMountainCar-v0")
    model = AIF("MlpPolicy", env, **TINY)
    obs, _ = env.reset(seed=0)
    action, state = model.predict(obs)
    assert action.shape == env.action_space.shape and state is None
    assert env.action_space.contains(action.astype(np.float32))
    vec_env = make_vec_env("sb3_aif/SparseMountainCar-v0", n_envs=3)
    actions, _ = model.predict(vec_env.reset(), deterministic=True)
    assert actions.shape == (3, 1) and np.all(np.abs(actions) <= 1.0)
    with pytest.raises(ValueError):
        model.predict(env.reset())  # (obs, info) tuple


def test_actions_scaled_to_non_unit_bounds():
    # Pendulum's torque lies in [-2, 2]: the planner's [-1, 1] must map onto the whole box.
    env = pendulum()
    model = AIF("MlpPolicy", env, **TINY)
    obs = np.stack([env.observation_space.sample() for _ in range(64)])
    actions, _ = model.predict(obs)
    assert np.all(np.abs(actions) <= 2.0) and np.abs(actions).max() > 1.0


def _run(seed: int):
    model = AIF("MlpPolicy", pendulum(), seed=seed, **TINY)
    model.learn(80)
    obs = np.stack([model.observation_space.sample() for _ in range(3)])
    return model.replay_buffer.actions[:80].copy(), model.replay_buffer.rewards[:80].copy(), obs


def test_seeded_runs_are_identical():
    actions_a, rewards_a, _ = _run(0)
    actions_b, rewards_b, _ = _run(0)
    np.testing.assert_array_equal(actions_a, actions_b)
    np.testing.assert_array_equal(rewards_a, rewards_b)
    actions_c, _, _ = _run(1)
    assert not np.array_equal(actions_a, actions_c)


def test_callbacks_and_progress_bar(tmp_path):
    eval_env = pendulum()
    stop = StopTrainingOnRewardThreshold(reward_threshold=1e9)
    callbacks = [
        CheckpointCallback(save_freq=50, save_path=str(tmp_path / "ckpt"), name_prefix="aif"),
        EvalCallback(eval_env, callback_on_new_best=stop, eval_freq=60, n_eval_episodes=1, warn=False),
    ]
    model = AIF("MlpPolicy", pendulum(), **TINY)
    model.learn(120, callback=callbacks, progress_bar=True)
    assert (tmp_path / "ckpt" / "aif_100_steps.zip").exists()
    assert AIF.load(tmp_path / "ckpt" / "aif_100_steps.zip").num_timesteps == 100


def test_custom_callback_can_stop_training_and_sees_locals():
    class StopAt(BaseCallback):
        def _on_step(self) -> bool:
            assert {"dones", "new_obs", "rewards", "infos", "total_timesteps"} <= set(self.locals)
            return self.num_timesteps < 30

    model = AIF("MlpPolicy", pendulum(), **TINY)
    model.learn(200, callback=StopAt())
    assert model.num_timesteps == 30


def test_logger_records_model_and_planning_terms():
    model = AIF("MlpPolicy", pendulum(), objective="feef", **TINY)
    model.learn(100, log_interval=1)
    logged = set(model.logger.name_to_value) | set(model.logger.name_to_count)
    assert {"train/model_nll", "train/reward_loss", "train/n_model_fits"} <= logged
    # Planning statistics are averaged between dumps; at least the last ones are still pending.
    model.learn(20, reset_num_timesteps=False, log_interval=100)
    assert {"plan/time_ms", "plan/extrinsic", "plan/epistemic"} <= set(model.logger.name_to_value)


def test_multi_env_plans_in_one_batch_and_learns():
    vec_env = make_vec_env(lambda: pendulum(), n_envs=2)
    model = AIF("MlpPolicy", vec_env, seed=0, **TINY)
    assert model.train_freq.frequency == 50 and model.train_freq.unit.value == "step"
    model.learn(200)  # two rollouts of one episode per env (50 vectorised steps x 2 envs)
    assert model.n_model_fits == 2 and model.num_timesteps == 200
    assert model.policy._warm_start.shape[0] == 2


@pytest.mark.parametrize("objective", ["efe", "reward", "variance", "info", "random"])
def test_every_objective_runs(objective):
    model = AIF("MlpPolicy", pendulum(), objective=objective, preferred_reward=0.0, **TINY)
    model.learn(100, log_interval=100)  # a random episode, a fit, a planned episode, a fit
    assert model.n_model_fits == (0 if objective == "random" else 2)
    assert ("plan/time_ms" in model.logger.name_to_value) == (objective != "random")


def test_shorthands_and_env_ids():
    assert isinstance(AIF(pendulum(), **TINY), AIF)
    assert AIF("Pendulum-v1", **TINY).observation_space.shape == (3,)
    assert AIF("MlpPolicy", "sb3_aif/SparseMountainCar-v0", **TINY).action_space.shape == (1,)
    with pytest.raises(ValueError, match="policy_kwargs"):
        AIF("MlpPolicy", pendulum(), policy_kwargs=dict(horizon=3))


def test_known_reward_function_replaces_the_reward_model(tmp_path):
    def reward_fn(s, a, s_next):
        return -(s[..., 0] - 1).square()

    model = AIF("MlpPolicy", pendulum(), reward_fn=reward_fn, **TINY)
    assert model.policy.reward_model is None
    model.learn(60)
    model.save(tmp_path / "aif")
    assert AIF.load(tmp_path / "aif", reward_fn=reward_fn).policy.reward is reward_fn


class ImageEnv(gym.Env):
    observation_space = spaces.Box(0, 255, (32, 32, 3), np.uint8)
    action_space = spaces.Box(-1, 1, (1,))


class DictEnv(gym.Env):
    observation_space = spaces.Dict({"x": spaces.Box(-1, 1, (2,))})
    action_space = spaces.Box(-1, 1, (1,))


class UnboundedEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (2,))
    action_space = spaces.Box(-np.inf, np.inf, (1,))


@pytest.mark.parametrize(
    ("env", "match"),
    [
        ("CartPole-v1", "Box action space"),
        (UnboundedEnv(), "bounded action space"),
        (ImageEnv(), "image"),
        (DictEnv(), "FlattenObservation"),
    ],
)
def test_unsupported_spaces_raise_at_construction(env, match):
    with pytest.raises(ValueError, match=match):
        AIF("MlpPolicy", env, **TINY)


class NaNAfter(gym.Env):
    """A valid env that returns a NaN observation at its 5th step."""

    observation_space = spaces.Box(-10, 10, (2,))
    action_space = spaces.Box(-1, 1, (1,))

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.full(2, np.nan if self.t == 5 else 0.0, np.float32)
        return obs, 0.0, False, self.t >= 20, {}


def test_non_finite_observation_while_learning_raises_naming_the_step():
    model = AIF("MlpPolicy", NaNAfter(), **TINY)
    with pytest.raises(ValueError, match="non-finite observation from env index \\[0\\] at step 5"):
        model.learn(30)


def test_aif_reaches_the_sparse_mountain_car_goal_within_three_planned_episodes():
    """Thesis claim 1 in small: the free-energy agent finds the sparse reward early (seed fixed)."""
    env = gym.make("sb3_aif/SparseMountainCar-v0", episode_steps=300, action_repeat=3)
    model = AIF(
        "MlpPolicy",
        env,
        preferred_reward=1.0,
        horizon=15,
        n_candidates=100,
        top_k=10,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
    )
    successes: list[bool] = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            if self.locals["dones"][0]:
                successes.append(bool(self.locals["infos"][0].get("is_success")))
            # The random seed episode and up to three planned ones; the first success ends the search.
            return len(successes) < 4 and not any(successes[1:])

    model.learn(10_000, callback=Record())
    assert successes[0] is False  # random actions do not reach the goal in 100 decisions here
    assert any(successes[1:4]), successes
    mean_return, _ = evaluate_policy(model, env, n_eval_episodes=1, deterministic=True)
    assert mean_return == 1.0


def test_set_env_and_continue_learning():
    model = AIF("MlpPolicy", pendulum(), seed=0, **TINY)
    model.learn(60)
    model.set_env(pendulum())
    model.learn(60, reset_num_timesteps=False)
    assert model.num_timesteps >= 120 and model.n_model_fits >= 2
    with pytest.raises(ValueError):
        model.set_env(gym.make("sb3_aif/SparseMountainCar-v0"))


def test_warm_start_shifts_the_plan_and_resets_at_episode_ends():
    model = AIF("MlpPolicy", pendulum(), **TINY)
    policy = model.policy
    states = th.randn(2, 3)
    policy.plan(states)  # learning-time planning keeps the shifted plan
    warm = policy._warm_start.clone()
    assert warm.shape == (2, TINY["horizon"], 1) and th.equal(warm[:, -1], th.zeros(2, 1))
    policy.plan(states, deterministic=True)  # a deterministic plan neither reads nor changes it
    assert th.equal(policy._warm_start, warm)
    policy.reset_plans(th.tensor([True, False]))
    assert th.equal(policy._warm_start[0], th.zeros_like(warm[0])) and th.equal(
        policy._warm_start[1], warm[1]
    )
