"""EFEPlanner and EFELoss given bad arguments or inputs: the SB3 side's checks and messages."""

from __future__ import annotations

import warnings

import pytest
import torch as th

pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torchrl.data import Bounded  # noqa: E402
from torchrl.testing.mocking_classes import MockBatchedUnLockedEnv  # noqa: E402

from aif_core import Objective  # noqa: E402
from torchrl_aif import EFELoss, EFEPlanner  # noqa: E402

SMALL = {"planning_horizon": 3, "optim_steps": 2, "num_candidates": 16, "top_k": 4}


def _env():
    env = MockBatchedUnLockedEnv(spec_locked=False)
    env.action_spec = Bounded(-1.0, 1.0, (1,))
    return env


def _actor():
    return TensorDictModule(th.nn.Sequential(th.nn.Linear(1, 1), th.nn.Tanh()), ["observation"], ["action"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(n_particles=0), "n_particles must be an integer >= 1, got 0"),
        (dict(kl_tol=-1.0), r"kl_tol \(or None\) must be a finite number > 0, got -1.0"),
        (dict(kl_tol=0.0), r"kl_tol \(or None\) must be a finite number > 0, got 0.0"),
    ],
)
def test_planner_rejects_what_the_sb3_policies_reject(make_world_model, kwargs, match):
    env = _env()
    wm = make_world_model(state_dim=1, action_spec=env.action_spec)
    with pytest.raises(ValueError, match=match):
        EFEPlanner(env, wm, **SMALL, **kwargs)


def test_loss_rejects_zero_particles_and_horizon(make_world_model):
    wm = make_world_model(state_dim=1)
    with pytest.raises(ValueError, match="n_particles must be an integer >= 1, got 0"):
        EFELoss(_actor(), wm, n_particles=0)
    with pytest.raises(ValueError, match="horizon must be an integer >= 1, got 0"):
        EFELoss(_actor(), wm, horizon=0)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_planning_from_a_non_finite_observation_raises_naming_it(make_world_model, bad):
    env = _env()
    planner = EFEPlanner(env, make_world_model(state_dim=1, action_spec=env.action_spec), **SMALL)
    td = TensorDict({"observation": th.tensor([[0.5], [bad], [0.0]])}, [3])
    match = r"non-finite observation 'observation' \(NaN or inf\) at batch index \[1\]"
    with pytest.raises(ValueError, match=match):
        planner(td)


def test_one_member_with_information_gain_warns(make_world_model):
    env = _env()
    wm = make_world_model(state_dim=1, action_spec=env.action_spec, ensemble_size=1)
    with pytest.warns(UserWarning, match="information gain is always 0"):
        EFEPlanner(env, wm, objective="feef", **SMALL)
    with pytest.warns(UserWarning, match="information gain is always 0"):
        EFELoss(_actor(), wm, objective="info")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        EFEPlanner(env, wm, objective="reward", **SMALL)


def test_extreme_rewards_plan_finitely_and_non_finite_scores_warn(make_world_model):
    env = _env()
    td = TensorDict({"observation": th.zeros(2, 1)}, [2])
    feef = Objective("feef", preferred_reward=0.0)
    # r = 1e30 (1 + a): the FEEF term ~ (1e30)^2 / 2 overflows float32, and the best plan is a = -1.
    spec = env.action_spec
    wm = make_world_model(state_dim=1, action_spec=spec, reward=lambda s, a, s2: 1e30 * (1 + a[..., 0]))
    planner = EFEPlanner(env, wm, objective=feef, update="mirror", beta=1e55, **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        action = planner(td)["action"]
    assert th.isfinite(planner.last_plan.best_score).all() and th.isfinite(action).all()
    assert (action < 0).all()  # float32 scores would all be -inf: uniform weights, a mean near 0
    wm = make_world_model(
        state_dim=1, action_spec=spec, reward=lambda s, a, s2: th.full_like(s[..., 0], th.nan)
    )
    planner = EFEPlanner(env, wm, objective="reward", **SMALL)
    with pytest.warns(RuntimeWarning, match="a plan's best score is NaN or inf"):
        planner(td)
