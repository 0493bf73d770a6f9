"""Bad inputs and faults given to AIF and CHI: a ValueError naming what is wrong, a warning for pointless
settings, or finite planning where the input is legal."""

import warnings
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_aif import AIF, CHI

NETS = dict(net_arch=[8], reward_net_arch=[8])
AIF_TINY = dict(
    ensemble_size=2, horizon=3, n_candidates=16, top_k=4, n_iterations=2, n_epochs=1, policy_kwargs=NETS
)
CHI_TINY = dict(
    ensemble_size=2,
    horizon=3,
    n_candidates=16,
    n_iterations=2,
    n_epochs=1,
    learning_starts=5,
    batch_size=8,
    policy_kwargs=dict(net_arch=[8], model_net_arch=[8], reward_net_arch=[8]),
)
TINY = {AIF: AIF_TINY, CHI: CHI_TINY}


def pendulum() -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=10)


class FaultyEnv(gym.Env):
    """Episodes without end whose observation is NaN at the step ``nan_at`` (0: the reset)."""

    observation_space = spaces.Box(-10, 10, (2,))
    action_space = spaces.Box(-1, 1, (1,))

    def __init__(self, nan_at: int) -> None:
        self.nan_at = nan_at

    def _obs(self) -> np.ndarray:
        return np.full(2, np.nan if self.t == self.nan_at else 0.1, np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, False, {}


@pytest.mark.parametrize("cls", [AIF, CHI])
@pytest.mark.parametrize(
    ("nan_at", "match"),
    [
        (10, r"non-finite observation from env index \[0\] at step 10$"),  # infos["terminal_observation"]
        (0, r"non-finite observation from env index \[0\] at step 0 \(from reset\(\)\)"),
    ],
)
def test_non_finite_last_or_reset_observation_raises_naming_env_and_step(cls, nan_at, match):
    model = cls("MlpPolicy", gym.wrappers.TimeLimit(FaultyEnv(nan_at), 10), **TINY[cls])
    with pytest.raises(ValueError, match=match):
        model.learn(30)
    assert model.replay_buffer.pos <= 10  # raised at that step, before any fit on the NaN


@pytest.mark.parametrize("cls", [AIF, CHI])
@pytest.mark.parametrize("planned", [False, True])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_predict_on_non_finite_observation_raises(cls, planned, bad):
    model = cls("MlpPolicy", pendulum(), **TINY[cls])
    if planned and cls is CHI:
        model.policy.n_model_fits += 1  # plan instead of acting with the actor
    obs = np.array([[0.0, 1.0, 0.0], [bad, 0.0, 0.0]], np.float32)
    with pytest.raises(ValueError, match=r"non-finite observation \(NaN or inf\) at batch index \[1\]"):
        model.predict(obs, deterministic=planned)


def test_aif_plans_finitely_with_an_extreme_reward_in_the_data():
    model = AIF("MlpPolicy", pendulum(), preferred_reward=0.0, seed=0, **AIF_TINY)
    model.learn(20)
    model.replay_buffer.rewards[3] = 1e30
    model.train(1, 8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "non-finite score" warning either
        model.predict(pendulum().reset(seed=0)[0])
    plan = model.policy.last_plan
    # The FEEF term (f - r*)^2 / 2 of the learned reward's ~1e29 scale overflows float32, not float64.
    assert np.isfinite(plan["best_score"]) and plan["best_score"] < -1e38
    assert np.isfinite(plan["extrinsic"])


def test_chi_plans_finitely_with_extreme_rewards():
    model = CHI(
        "MlpPolicy",
        pendulum(),
        objective="feef",
        preferred_reward=0.0,
        reward_fn=lambda s, a, s_next: 1e30 * (s[..., 0] + a[..., 0]),
        seed=0,
        **CHI_TINY,
    )
    model.learn(10)
    states = th.zeros(2, 3)
    mean, std = model.policy.amortised_prior(states)
    result = model.policy.iterate(states, mean, std)
    assert th.isfinite(result.best_score).all() and (result.best_score < -1e38).all()
    assert th.isfinite(result.mean).all() and result.mean.dtype == th.float32


@pytest.mark.parametrize("cls", [AIF, CHI])
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(preferred_reward=float("nan")), "preferred_reward must be finite or None, got nan"),
        (dict(preferred_reward=float("inf")), "preferred_reward must be finite or None, got inf"),
        (dict(preferred_reward_std=float("inf")), "preferred_reward_std must be finite and > 0"),
        (dict(batch_size=0), "batch_size must be an integer >= 1, got 0"),
        (dict(learning_rate=0.0), "learning_rate must be a finite number > 0, got 0.0"),
        (dict(learning_rate=-1e-3), "learning_rate must be a finite number > 0, got -0.001"),
        (dict(learning_rate=lambda progress: 0.0), r"learning_rate \(the schedule's value at progress 1\)"),
        (dict(train_freq=0), "the frequency of train_freq must be an integer >= 1, got 0"),
        (dict(train_freq=(0, "episode")), "the frequency of train_freq must be an integer >= 1, got 0"),
        (dict(train_freq=(1, "fortnight")), "the unit of train_freq must be 'step' or 'episode'"),
        (dict(n_particles=0), "n_particles must be an integer >= 1, got 0"),
        (dict(ensemble_size=0), "ensemble_size must be an integer >= 1, got 0"),
        (dict(n_epochs=-1), "n_epochs must be an integer >= 0, got -1"),
        (dict(buffer_size=0), "buffer_size must be an integer >= 1, got 0"),
        (dict(holdout_ratio=1.0), r"holdout_ratio must be a number in \[0, 1\), got 1.0"),
        (dict(ig_dims=(0, 3)), r"ig_dims \(0, 3\) index a state of 3 dimensions"),
        (dict(ig_dims=(1, 1)), "ig_dims must be distinct state indices"),
    ],
)
def test_bad_arguments_raise_at_construction_naming_the_argument(cls, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cls("MlpPolicy", pendulum(), **{**TINY[cls], **kwargs})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(model_batch_size=0), "model_batch_size must be an integer >= 1, got 0"),
        (dict(model_learning_rate=-1.0), "model_learning_rate must be a finite number > 0, got -1.0"),
        (dict(model_train_freq=(0, "episode")), "the frequency of model_train_freq must be an integer >= 1"),
        (dict(kl_tol=-1.0), r"kl_tol \(or None\) must be a finite number > 0, got -1.0"),
        (dict(std_tol=0.0), r"std_tol \(or None\) must be a finite number > 0, got 0.0"),
    ],
)
def test_bad_chi_model_arguments_raise_at_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CHI("MlpPolicy", pendulum(), **{**CHI_TINY, **kwargs})


@pytest.mark.parametrize("cls", [AIF, CHI])
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(objective="feef", ensemble_size=1), "information gain is always 0"),
        (dict(objective="info", ensemble_size=1), "information gain is always 0"),
        (dict(objective="feef", info_weight=-1.0), "info_weight=-1.0 < 0 penalises the epistemic value"),
        (dict(n_epochs=0), "n_epochs=0: the models are never trained"),
    ],
)
def test_pointless_settings_warn(cls, kwargs, match):
    with pytest.warns(UserWarning, match=match):
        cls("MlpPolicy", pendulum(), **{**TINY[cls], **kwargs})


@pytest.mark.parametrize("cls", [AIF, CHI])
@pytest.mark.parametrize("kwargs", [dict(objective="reward", ensemble_size=1), dict(objective="variance")])
def test_meaningful_settings_do_not_warn(cls, kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cls("MlpPolicy", pendulum(), **{**TINY[cls], **kwargs})


def test_learn_on_endless_episodes_returns_at_its_budget_and_warns_what_did_not_happen():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing is known to be wrong at construction
        model = AIF("MlpPolicy", FaultyEnv(nan_at=-1), **AIF_TINY)
        chi = CHI("MlpPolicy", FaultyEnv(nan_at=-1), **CHI_TINY)
    with pytest.warns(UserWarning, match=r"no episode ended in the 12 steps.*train_freq=\(1, 'episode'\)"):
        model.learn(12)
    assert model.num_timesteps == 12 and model.n_model_fits == 0
    with pytest.warns(UserWarning, match=r"model_train_freq=\(1, 'episode'\).*not refitted"):
        chi.learn(CHI_TINY["learning_starts"] + 5)
    assert chi.num_timesteps == CHI_TINY["learning_starts"] + 5 and chi.n_model_fits == 1
    # The advice works: counted in steps, the models are fitted, and learning stops at the budget.
    model = AIF("MlpPolicy", FaultyEnv(nan_at=-1), train_freq=(5, "step"), **AIF_TINY)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.learn(12)
    assert model.num_timesteps == 12 and model.n_model_fits == 2  # after steps 5 and 10, not the cut 2


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_load_says_to_pass_the_reward_fn_again(cls, tmp_path):
    def reward_fn(s, a, s_next):
        return -s[..., 0]

    cls("MlpPolicy", pendulum(), reward_fn=reward_fn, **TINY[cls]).save(tmp_path / "with_fn")
    with pytest.raises(ValueError, match=rf"known reward function: load it with {cls.__name__}.load\("):
        cls.load(tmp_path / "with_fn")
    assert cls.load(tmp_path / "with_fn", reward_fn=reward_fn).policy.reward is reward_fn
    cls("MlpPolicy", pendulum(), **TINY[cls]).save(tmp_path / "learned")
    with pytest.raises(ValueError, match="trained with a learned reward model: load it without reward_fn"):
        cls.load(tmp_path / "learned", reward_fn=reward_fn)


@pytest.mark.parametrize("cls", [AIF, CHI])
def test_loading_a_file_that_is_not_a_saved_model_of_the_class_says_so(cls, tmp_path):
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as archive:
        archive.writestr("notes.txt", "not a model")
    with pytest.raises(ValueError, match=f"other.zip is not a saved {cls.__name__} model"):
        cls.load(tmp_path / "other.zip")
    other = CHI if cls is AIF else AIF
    other("MlpPolicy", pendulum(), **TINY[other]).save(tmp_path / "other_algorithm")
    policy = f"{other.__name__}Policy"
    with pytest.raises(ValueError, match=f"needs a policy of class {cls.__name__}Policy.*got .*{policy}"):
        cls.load(tmp_path / "other_algorithm")


@pytest.mark.parametrize("method", [AIF.load, CHI.load, AIF.load_replay_buffer])
def test_loading_docs_warn_that_files_are_unpickled(method):
    assert "only files you trust" in " ".join(method.__doc__.split())
