"""What an SB3 user passes to SAC, passed to AIF and CHI: multi-dimensional action boxes, replay buffer
options, policy optimizers, SB3's save/load round trip over perturbed weights, and ``net_arch`` spellings.

Each test is parametrised over both algorithms, as SB3's own tests are over its algorithms.
"""

from __future__ import annotations

from copy import deepcopy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer, RolloutBuffer
from stable_baselines3.common.envs import IdentityEnvBox
from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN
from stable_baselines3.her import HerReplayBuffer

from sb3_aif import AIF, CHI
from sb3_aif.common.model_learning import replay_transitions

EPISODE = 20

#: Tiny configurations: networks, planners and fits a few units wide, so that each test takes seconds.
CONFIGS = {
    AIF: dict(
        ensemble_size=2,
        horizon=2,
        n_candidates=12,
        top_k=3,
        n_iterations=2,
        n_epochs=2,
        policy_kwargs=dict(net_arch=[8], reward_net_arch=[8]),
    ),
    CHI: dict(
        learning_starts=EPISODE,
        batch_size=8,
        ensemble_size=2,
        horizon=2,
        n_candidates=12,
        n_iterations=2,
        n_epochs=2,
        policy_kwargs=dict(net_arch=[8], model_net_arch=[8], reward_net_arch=[8]),
    ),
}
ALGORITHMS = list(CONFIGS)
#: Steps after which each has fitted its models once: AIF at the first episode end, CHI at its first SAC
#: update, the step after ``learning_starts``.
FIRST_FIT = {AIF: EPISODE, CHI: EPISODE + 1}


def make(model_class, env: gym.Env | None = None, policy_kwargs: dict | None = None, **kwargs):
    config = {**CONFIGS[model_class], **kwargs}
    config["policy_kwargs"] = {**config["policy_kwargs"], **(policy_kwargs or {})}
    return model_class("MlpPolicy", pendulum() if env is None else env, **config)


def pendulum() -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=EPISODE)


class MatrixActionEnv(gym.Env):
    """A point whose velocity is the (2, 2) action's first row; each entry has its own bounds."""

    observation_space = spaces.Box(-10.0, 10.0, (2,), np.float32)
    action_space = spaces.Box(
        np.array([[-1.0, 0.0], [-2.0, 1.0]], np.float32), np.array([[1.0, 2.0], [2.0, 3.0]], np.float32)
    )

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.state = 0, np.zeros(2, np.float32)
        return self.state.copy(), {}

    def step(self, action):
        assert action.shape == (2, 2)
        self.t += 1
        self.state = np.clip(self.state + 0.1 * action[0], -10, 10).astype(np.float32)
        return self.state.copy(), float(-np.abs(action[1]).sum()), False, self.t >= EPISODE, {}


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_multidimensional_action_box_learns_and_predicts_its_shape(model_class):
    env = MatrixActionEnv()
    model = make(model_class, env, seed=0)
    model.learn(2 * EPISODE + 1)
    assert model.n_model_fits >= 1
    # The models see the flattened action, as SB3's buffer stores it.
    _, actions, _, _ = replay_transitions(model.replay_buffer, model.device)
    assert actions.shape[1] == 4 and model.policy.ensemble.action_dim == 4
    obs = np.stack([env.observation_space.sample() for _ in range(3)])
    for deterministic in (True, False):
        action, _ = model.predict(obs[0], deterministic=deterministic)
        assert action.shape == (2, 2) and env.action_space.contains(action)
        batch, _ = model.predict(obs, deterministic=deterministic)
        assert batch.shape == (3, 2, 2)
        assert (batch >= env.action_space.low).all() and (batch <= env.action_space.high).all()


def unscaled(env: gym.Env, scaled: np.ndarray) -> np.ndarray:
    """A flat action in [-1, 1]^4 as the env's (2, 2) action: row-major, each entry in its own bounds."""
    low, high = env.action_space.low, env.action_space.high
    return low + (scaled.reshape(2, 2) + 1) * (high - low) / 2


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_predict_returns_the_first_planned_action_in_the_box_layout(model_class):
    env = MatrixActionEnv()
    model = make(model_class, env, seed=0)
    model.learn(FIRST_FIT[model_class])
    obs = env.observation_space.sample()
    if model_class is CHI:
        assert model.policy.plans
    planned = model.policy.plan(th.as_tensor(obs)[None], deterministic=True)[0].numpy()
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(action, unscaled(env, planned), rtol=1e-5, atol=1e-6)


def test_aif_plans_a_matrix_action_in_the_layout_of_the_reward_function():
    """With a known reward peaked at a flat target, the executed action is the target in the Box's own
    layout and bounds (a transposed or unscaled action would be far off). AIF's CEM starts from N(0, 1); CHI
    starts from SAC's actor, whose spread decides how far its plan can move, so it is checked above only."""
    target = th.tensor([0.8, -0.8, 0.3, -0.3])

    def reward_fn(states, actions, next_states):
        return -(actions - target).square().sum(-1)

    env = MatrixActionEnv()
    planner = dict(n_candidates=200, top_k=20, n_iterations=6, horizon=1)
    model = make(AIF, env, objective="reward", reward_fn=reward_fn, seed=0, **planner)
    action, _ = model.predict(env.observation_space.sample(), deterministic=True)
    np.testing.assert_allclose(action, unscaled(env, target.numpy()), atol=0.05)


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_memory_optimised_buffer_fits_the_models_on_the_same_transitions(model_class):
    """The memory-efficient buffer gives the model fits every transition of SB3's standard buffer but the
    episode end, whose next state it does not keep (same seed, stopped after the first fit)."""
    transitions, not_done = {}, None
    for optimize in (False, True):
        model = make(
            model_class,
            seed=0,
            optimize_memory_usage=optimize,
            replay_buffer_kwargs=dict(handle_timeout_termination=False),
        )
        model.learn(FIRST_FIT[model_class])
        assert model.n_model_fits == 1 and model.replay_buffer.optimize_memory_usage is optimize
        transitions[optimize] = replay_transitions(model.replay_buffer, model.device)
        assert model.logger.name_to_value["train/n_transitions"] == transitions[optimize][0].shape[0]
        if not optimize:
            not_done = th.as_tensor(model.replay_buffer.dones[: model.num_timesteps, 0] == 0)
            assert not_done.sum() == model.num_timesteps - 1  # one episode end
    for full, kept in zip(transitions[False], transitions[True], strict=True):
        th.testing.assert_close(kept, full[not_done], rtol=0, atol=0)


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_n_step_replay_buffer_keeps_one_step_model_data(model_class):
    kwargs = dict(n_steps=3, gamma=0.9, handle_timeout_termination=False)
    model = make(model_class, replay_buffer_class=NStepReplayBuffer, replay_buffer_kwargs=kwargs, seed=0)
    model.learn(FIRST_FIT[model_class])
    assert isinstance(model.replay_buffer, NStepReplayBuffer)
    states, _, next_states, _ = replay_transitions(model.replay_buffer, model.device)
    assert model.logger.name_to_value["train/n_transitions"] == states.shape[0] == model.num_timesteps
    # One-step transitions: each next state is the following row's state within an episode.
    th.testing.assert_close(next_states[: EPISODE - 1], states[1:EPISODE])


@pytest.mark.parametrize("model_class", ALGORITHMS)
@pytest.mark.parametrize("buffer_class", [DictReplayBuffer, HerReplayBuffer, RolloutBuffer, dict])
def test_buffers_the_model_fits_cannot_read_are_refused(model_class, buffer_class):
    with pytest.raises(ValueError, match="replay_buffer_class must be ReplayBuffer or a subclass"):
        make(model_class, replay_buffer_class=buffer_class)


class OwnBuffer(ReplayBuffer):
    """A user's ReplayBuffer subclass that keeps its arrays."""


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_replay_buffer_class_and_kwargs_are_used(model_class):
    kwargs = dict(handle_timeout_termination=False)
    model = make(model_class, replay_buffer_class=OwnBuffer, replay_buffer_kwargs=kwargs, seed=0)
    assert type(model.replay_buffer) is OwnBuffer and not model.replay_buffer.handle_timeout_termination
    model.learn(FIRST_FIT[model_class])
    assert model.logger.name_to_value["train/n_transitions"] == model.num_timesteps


class RecordingAdamW(th.optim.AdamW):
    """AdamW that records the keyword arguments of every construction and counts its steps."""

    built: list[dict] = []
    steps = 0

    def __init__(self, params, **kwargs):
        RecordingAdamW.built.append(kwargs)
        super().__init__(params, **kwargs)

    def step(self, closure=None):
        RecordingAdamW.steps += 1
        return super().step(closure)


@pytest.mark.parametrize("model_class", ALGORITHMS)
@pytest.mark.parametrize("optimizer_kwargs", [None, dict(weight_decay=0.0, eps=1e-5)])
def test_policy_optimizer_arguments_drive_the_model_fits(model_class, optimizer_kwargs):
    RecordingAdamW.built, RecordingAdamW.steps = [], 0
    # AIF's only optimizer is the models'; CHI's optimizer_class stays SAC's, the models' has its own key.
    key = "optimizer" if model_class is AIF else "model_optimizer"
    policy_kwargs = {f"{key}_class": RecordingAdamW, f"{key}_kwargs": optimizer_kwargs}
    lr = dict(learning_rate=2e-3) if model_class is AIF else dict(model_learning_rate=2e-3)
    model = make(model_class, policy_kwargs=policy_kwargs, n_epochs=3, seed=0, **lr)
    if model_class is CHI:
        assert type(model.actor.optimizer) is th.optim.Adam  # SAC's, as before
        assert RecordingAdamW.built == []
    model.learn(FIRST_FIT[model_class])
    assert model.n_model_fits == 1
    # One fit: an optimizer for the ensemble and one for the reward model, each with SB3's lr convention,
    # stepped once per minibatch of each of the 3 epochs.
    assert RecordingAdamW.built == [dict(lr=2e-3, **(optimizer_kwargs or {}))] * 2
    batch_size = model.batch_size if model_class is AIF else model.model_batch_size
    assert RecordingAdamW.steps == 2 * 3 * -(-model.num_timesteps // batch_size)


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_save_load_after_perturbing_every_saved_weight(model_class, tmp_path):
    """SB3's save/load check: every saved policy tensor is a weight that rand_like can redraw; after
    set_parameters, save and load, weights, predictions and the model-fit count are kept."""
    model = make(model_class, seed=0)
    model.learn(FIRST_FIT[model_class])
    obs = np.stack([model.observation_space.sample() for _ in range(4)])
    params = deepcopy(model.get_parameters())
    assert all(v.is_floating_point() for v in params["policy"].values())
    randomised = {
        name: state if "optim" in name else {k: th.rand_like(v) for k, v in state.items()}
        for name, state in params.items()
    }
    model.set_parameters(randomised, exact_match=True)
    for key, value in model.policy.state_dict().items():
        assert not th.allclose(value, params["policy"][key]), key
    planned, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    loaded = model_class.load(tmp_path / "model.zip", device="cpu")
    assert loaded.n_model_fits == model.n_model_fits == 1
    for key, value in model.policy.state_dict().items():
        th.testing.assert_close(loaded.policy.state_dict()[key], value, rtol=0, atol=0)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], planned, atol=1e-6)
    # The policy alone keeps what predict needs too (CHI: that its models were fitted, so it plans).
    model.policy.save(tmp_path / "policy.pth")
    policy = type(model.policy).load(tmp_path / "policy.pth")
    np.testing.assert_allclose(policy.predict(obs, deterministic=True)[0], planned, atol=1e-6)


@pytest.mark.parametrize("model_class", ALGORITHMS)
@pytest.mark.parametrize("net_arch", [[], [4], [4, 4], dict(qf=[8], pi=[8, 4])])
def test_net_arch_spellings(model_class, net_arch):
    """SB3's off-policy ``net_arch`` spellings: CHI's are SAC's; AIF's is the ensemble's hidden sizes, a
    list, and the actor/critic dict is refused with what net_arch means for AIF."""
    if model_class is AIF and isinstance(net_arch, dict):
        with pytest.raises(ValueError, match="AIF's net_arch is the hidden sizes of every ensemble member"):
            make(AIF, policy_kwargs=dict(net_arch=net_arch))
        return
    model = make(model_class, policy_kwargs=dict(net_arch=net_arch), seed=0)
    model.learn(FIRST_FIT[model_class])
    assert model.n_model_fits == 1
    if model_class is AIF:
        assert len(model.policy.ensemble.hidden) == len(net_arch)


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_model_hidden_sizes_must_be_a_list(model_class):
    key = "net_arch" if model_class is AIF else "model_net_arch"
    with pytest.raises(ValueError, match=f"{key} is the hidden sizes of every ensemble member"):
        make(model_class, policy_kwargs={key: dict(pi=[8], qf=[8])})
    with pytest.raises(ValueError, match="reward_net_arch is the reward model's"):
        make(model_class, policy_kwargs=dict(reward_net_arch=[8, 0]))


@pytest.mark.parametrize("model_class", ALGORITHMS)
@pytest.mark.parametrize("optimize_memory_usage", [False, True])
def test_identity_env_that_ends_its_own_episodes_gives_no_warning(
    model_class, optimize_memory_usage, recwarn
):
    """SB3's ``test_warn_buffer``: its identity env ends each episode itself, without a ``TimeLimit``."""
    model = make(
        model_class,
        IdentityEnvBox(ep_length=10),
        buffer_size=100,
        optimize_memory_usage=optimize_memory_usage,
        replay_buffer_kwargs=dict(handle_timeout_termination=not optimize_memory_usage),
    )
    assert len(recwarn) == 0
    model.learn(150)
    model.learn(150, reset_num_timesteps=False)
    assert len(recwarn) == 0
    assert model.num_timesteps == 300


@pytest.mark.parametrize("model_class", ALGORITHMS)
@pytest.mark.parametrize("total", [15, 37])
@pytest.mark.filterwarnings("ignore:.*no episode ended")  # true here: the test stops mid-episode
def test_learn_returns_after_exactly_its_budget_mid_episode(model_class, total):
    """An episode of 100 steps (SB3's identity env default) does not hold ``learn(n)`` past n."""
    model = make(model_class, IdentityEnvBox(ep_length=100))
    model.learn(total)
    assert model.num_timesteps == total and model.replay_buffer.size() == total
    model.learn(total, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * total and model.replay_buffer.size() == 2 * total


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_flatten_features_extractor_is_accepted(model_class):
    model = make(model_class, policy_kwargs=dict(features_extractor_class=FlattenExtractor))
    model.learn(FIRST_FIT[model_class])
    assert model.n_model_fits == 1


def test_aif_refuses_other_features_extractors_saying_why():
    with pytest.raises(
        ValueError, match="only features_extractor_class=FlattenExtractor.*predicts the next state"
    ):
        make(AIF, policy_kwargs=dict(features_extractor_class=NatureCNN))
    with pytest.raises(ValueError, match="without kwargs"):
        make(AIF, policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=4)))
