"""The mathematics lives once: SB3's AIF and TorchRL's EFEPlanner give the same scores and plans."""

import gymnasium as gym
import pytest
import torch as th
from tensordict import TensorDict
from torchrl.envs import GymEnv

from sb3_aif import AIF
from sb3_aif.common.planning import DETERMINISTIC_SEED
from torchrl_aif import AIFModelEnv, EFEPlanner, EnsembleWorldModel

HORIZON, CANDIDATES, TOP_K, ITERATIONS = 5, 32, 4, 3


@pytest.fixture(scope="module")
def adapters():
    th.manual_seed(0)
    model = AIF(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        objective="feef",
        preferred_reward=0.0,
        info_weight=0.5,
        ensemble_size=3,
        horizon=HORIZON,
        n_candidates=CANDIDATES,
        top_k=TOP_K,
        n_iterations=ITERATIONS,
        policy_kwargs=dict(net_arch=[16, 16], reward_net_arch=[16]),
        seed=0,
    )
    policy = model.policy
    env = GymEnv("Pendulum-v1")
    # The very same modules behind both adapters.
    world_model = EnsembleWorldModel(policy.ensemble, policy.reward_model, action_spec=env.action_spec)
    return policy, planner_like(policy, world_model), world_model


def planner_like(policy, world_model, **kwargs) -> EFEPlanner:
    """An EFEPlanner with the SB3 policy's objective, planner sizes and particles."""
    return EFEPlanner(
        AIFModelEnv(world_model, GymEnv("Pendulum-v1")),
        objective=policy.objective,
        planning_horizon=HORIZON,
        optim_steps=ITERATIONS,
        num_candidates=CANDIDATES,
        top_k=TOP_K,
        propagation=policy.propagation,
        n_particles=policy.n_particles,
        **kwargs,
    )


def test_scores_are_equal(adapters):
    policy, planner, world_model = adapters
    states = th.randn(2, 3)
    actions = th.rand(2, CANDIDATES, HORIZON, 1) * 2 - 1  # SB3's scaled space
    sb3 = policy.score_sequences(states, actions, th.Generator().manual_seed(7))
    planner.generator = th.Generator().manual_seed(7)
    trl = planner.score_candidates(
        TensorDict(observation=states, batch_size=[2]), world_model.unscale_action(actions)
    )
    for a, b in ((sb3.score, trl.score), (sb3.extrinsic, trl.extrinsic), (sb3.epistemic, trl.epistemic)):
        th.testing.assert_close(a, b)
    assert (sb3.epistemic > 0).all()  # the information gain took part


def test_plans_are_equal(adapters):
    policy, planner, world_model = adapters
    states = th.randn(3, 3)
    sb3_action = policy.plan(states, deterministic=True)  # scaled to [-1, 1]
    planner.generator = th.Generator().manual_seed(DETERMINISTIC_SEED)
    trl_action = planner.planning(TensorDict(observation=states, batch_size=[3]))  # env units
    th.testing.assert_close(world_model.unscale_action(sb3_action), trl_action)


def test_warm_started_plans_are_equal(adapters):
    # SB3's deterministic predict carries its plan in `state`, EFEPlanner(warm_start=True) in the
    # TensorDict: over an episode's first steps both give the same actions and the same carried plans.
    policy, _, world_model = adapters
    planner = planner_like(policy, world_model, warm_start=True)
    observations = th.randn(3, 2, 3)  # three steps of two envs
    state, td = None, TensorDict(plan=th.zeros(2, HORIZON, 1), batch_size=[2])
    for step, obs in enumerate(observations):
        first = th.full((2,), step == 0)
        actions, state = policy.predict(obs.numpy(), state, first.numpy(), deterministic=True)
        planner.generator = th.Generator().manual_seed(DETERMINISTIC_SEED)
        td = planner(td.update({"observation": obs, "is_init": first[:, None]}))
        th.testing.assert_close(td["action"], th.as_tensor(actions))
        th.testing.assert_close(td["next", "plan"], th.as_tensor(state[0]))
        td = TensorDict(plan=td["next", "plan"], batch_size=[2])
    assert td["plan"].abs().sum() > 0
