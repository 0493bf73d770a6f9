"""End to end: a TorchRL Collector on Pendulum with EFEPlanner as policy, trained by EnsembleModelLoss."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch as th

pytest.importorskip("torchrl")

from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer  # noqa: E402
from torchrl.envs import GymEnv  # noqa: E402

from aif_core import GaussianEnsemble  # noqa: E402
from torchrl_aif import AIFModelEnv, EFEPlanner, EnsembleModelLoss, EnsembleWorldModel  # noqa: E402


def pendulum_reward(state: th.Tensor, action: th.Tensor, next_state: th.Tensor) -> th.Tensor:
    """Pendulum-v1's reward -(theta^2 + 0.1 theta_dot^2 + 0.001 u^2), from (cos, sin, theta_dot) and u."""
    theta = th.atan2(state[..., 1], state[..., 0])
    return -(theta.square() + 0.1 * state[..., 2].square() + 0.001 * action[..., 0].square())


def test_collector_pipeline_improves_on_random():
    # Three random batches (one episode each) seed the data, as PETS does; then two planned episodes.
    # The known reward is used (as PETS does): learned dynamics are what this test exercises.
    seed, episode = 0, 200
    th.manual_seed(seed)
    env = GymEnv("Pendulum-v1")
    env.set_seed(seed)
    world_model = EnsembleWorldModel(
        GaussianEnsemble(3, 1, ensemble_size=5, hidden_sizes=(32, 32)),
        pendulum_reward,
        action_spec=env.action_spec,
    )
    planner = EFEPlanner(
        AIFModelEnv(world_model, env),
        objective="reward",
        planning_horizon=15,
        optim_steps=3,
        num_candidates=150,
        top_k=15,
    )
    loss = EnsembleModelLoss(world_model)
    optim = th.optim.Adam(loss.parameters(), lr=1e-3)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(5 * episode), batch_size=128)
    collector = Collector(
        env,
        planner,
        frames_per_batch=episode,
        total_frames=5 * episode,
        init_random_frames=3 * episode,
        auto_register_policy_transforms=False,  # the planner needs no InitTracker
    )
    returns = []
    for batch in collector:
        returns.append(batch["next", "reward"].sum().item())
        buffer.extend(batch.reshape(-1))
        loss.fit_normalizers(buffer[:])
        for _ in range(500):
            optim.zero_grad()
            loss(buffer.sample())["loss_dynamics"].backward()
            optim.step()
    collector.shutdown()
    random_mean = sum(returns[:3]) / 3
    # A random policy scores about -1200 on Pendulum; a working planner scores far better from its first
    # episodes on (a solved swing-up is above -300). Over seeds 0-11 the planned episodes' mean beat the
    # random mean by +304 at the least and +1000 at the most, so +250 fails only for a broken pipeline.
    assert random_mean < -900, returns
    assert sum(returns[3:]) / 2 > random_mean + 250, returns


def test_import_does_not_pull_stable_baselines3():
    code = (
        "import sys, torchrl_aif, torchrl_aif.benchmarking; "
        "bad = [m for m in ('stable_baselines3', 'sb3_aif') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_time_planners_smoke():
    from torchrl_aif.benchmarking import time_planners

    result = time_planners(
        state_dim=2,
        action_dim=1,
        hidden=(8,),
        ensemble_size=2,
        horizon=3,
        n_candidates=16,
        top_k=4,
        n_iterations=2,
        repeats=1,
    )
    assert result["efe_planner_s"] > 0 and result["cem_planner_s"] > 0
    assert result["speedup"] == pytest.approx(result["cem_planner_s"] / result["efe_planner_s"])
