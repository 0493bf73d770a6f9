"""EnsembleWorldModel and AIFModelEnv: keys, shapes, spec checks and TorchRL's env checker."""

from __future__ import annotations

import pytest
import torch as th

pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded  # noqa: E402
from torchrl.envs import GymEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402
from torchrl.modules.planners import CEMPlanner  # noqa: E402

from torchrl_aif import AIFModelEnv  # noqa: E402


def _specs(state_dim=3, action_spec=None):
    action_spec = Bounded(-2.0, 2.0, (1,)) if action_spec is None else action_spec
    return {
        "observation_spec": Composite(observation=Unbounded((state_dim,))),
        "action_spec": Composite(action=action_spec),
    }


class TestEnsembleWorldModel:
    @pytest.mark.parametrize("batch_size", [(7,), (2, 5)])
    def test_keys_and_shapes(self, make_world_model, batch_size):
        wm = make_world_model(action_spec=Bounded(-2.0, 2.0, (1,)))
        td = TensorDict(
            {"observation": th.randn(*batch_size, 3), "action": th.rand(*batch_size, 1)}, batch_size
        )
        out = wm(td)
        assert out["next", "observation"].shape == (*batch_size, 3)
        assert out["next", "reward"].shape == (*batch_size, 1)
        assert out["member_mean"].shape == (*batch_size, 4, 3)
        assert out["member_logvar"].shape == (*batch_size, 4, 3)
        assert wm.in_keys == ["observation", "action"]
        assert wm.out_keys == [("next", "observation"), ("next", "reward"), "member_mean", "member_logvar"]

    def test_member_moments_are_the_core_forward(self, make_world_model):
        wm = make_world_model(action_spec=Bounded(-2.0, 2.0, (1,)))
        obs, action = th.randn(6, 3), th.full((6, 1), 1.0)
        out = wm(TensorDict({"observation": obs, "action": action}, [6]))
        # Env action 1.0 in [-2, 2] is 0.5 in the core's [-1, 1].
        mean, logvar = wm.ensemble(obs, th.full((6, 1), 0.5))
        th.testing.assert_close(out["member_mean"], mean.transpose(0, 1))
        th.testing.assert_close(out["member_logvar"], logvar.transpose(0, 1))
        th.testing.assert_close(out["next", "reward"][:, 0], wm.reward_model(obs, th.full((6, 1), 0.5)))

    def test_user_reward_fn_gets_env_units(self, make_world_model):
        seen = {}

        def reward_fn(state, action, next_state):
            seen["action"] = action
            return -state.square().sum(-1)

        wm = make_world_model(action_spec=Bounded(-2.0, 2.0, (1,)), reward=reward_fn)
        assert wm.reward_model is None
        action = th.tensor([[-2.0], [0.0], [1.5]])
        out = wm(TensorDict({"observation": th.ones(3, 3), "action": action}, [3]))
        th.testing.assert_close(seen["action"], action)
        th.testing.assert_close(out["next", "reward"], th.full((3, 1), -3.0))

    def test_custom_keys(self, make_world_model):
        from aif_core import GaussianEnsemble
        from torchrl_aif import EnsembleWorldModel

        wm = EnsembleWorldModel(
            GaussianEnsemble(2, 1, ensemble_size=2, hidden_sizes=(8,)),
            lambda s, a, s2: s.sum(-1),
            observation_key="obs",
            next_observation_key=("next", "obs"),
        )
        out = wm(TensorDict({"obs": th.randn(4, 2), "action": th.zeros(4, 1)}, [4]))
        assert out["next", "obs"].shape == (4, 2)

    def test_rejects_bad_action_spec(self, make_world_model):
        with pytest.raises(ValueError, match="unbounded"):
            make_world_model(action_spec=Unbounded((1,)))
        with pytest.raises(ValueError, match="discrete"):
            make_world_model(action_spec=Categorical(3))


class TestAIFModelEnv:
    def test_check_env_specs_gym(self, make_world_model):
        real = GymEnv("Pendulum-v1")
        env = AIFModelEnv(make_world_model(action_spec=real.action_spec), real)
        assert env.batch_size == th.Size([])
        assert not env.batch_locked
        check_env_specs(env)
        rollout = env.rollout(4)
        assert rollout["next", "reward"].shape == (4, 1)
        assert rollout["next", "observation"].shape == (4, 3)
        assert not rollout["next", "done"].any()

    def test_specs_from_batched_env_and_batched_model_env(self, make_world_model):
        from torchrl.envs import SerialEnv

        real = SerialEnv(2, lambda: GymEnv("Pendulum-v1"))
        wm = make_world_model(action_spec=GymEnv("Pendulum-v1").action_spec)
        check_env_specs(AIFModelEnv(wm, real))  # one env's specs of the batched env
        env = AIFModelEnv(wm, real, batch_size=[4])
        check_env_specs(env)
        assert env.rollout(2)["next", "observation"].shape == (4, 2, 3)

    def test_check_env_specs_from_specs(self, make_world_model):
        env = AIFModelEnv(make_world_model(action_spec=Bounded(-2.0, 2.0, (1,))), **_specs())
        check_env_specs(env)

    def test_reset_keeps_given_observation(self, make_world_model):
        env = AIFModelEnv(make_world_model(action_spec=Bounded(-2.0, 2.0, (1,))), **_specs())
        obs = th.randn(5, 3)
        td = env.reset(TensorDict({"observation": obs}, [5]))
        th.testing.assert_close(td["observation"], obs)
        assert td["done"].shape == (5, 1)

    def test_batched_planner_rollout(self, make_world_model):
        # CEMPlanner steps the env with an expanded (batch, candidates) shape: needs batch_size [].
        env = AIFModelEnv(make_world_model(action_spec=Bounded(-2.0, 2.0, (1,))), **_specs())
        planner = CEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=8, top_k=2)
        td = planner(env.reset(TensorDict(batch_size=[3])))
        assert td["action"].shape == (3, 1)
        assert env.action_spec.is_in(td["action"])

    def test_wrong_observation_size(self, make_world_model):
        with pytest.raises(ValueError, match=r"'observation'.*\(4,\).*\(3,\)"):
            AIFModelEnv(make_world_model(action_spec=Bounded(-2.0, 2.0, (1,))), **_specs(state_dim=4))

    @pytest.mark.parametrize("spec", [Categorical(3), OneHot(3)])
    def test_discrete_actions(self, make_world_model, spec):
        with pytest.raises(ValueError, match="'action' is discrete"):
            AIFModelEnv(make_world_model(), **_specs(action_spec=spec))

    def test_unbounded_actions(self, make_world_model):
        with pytest.raises(ValueError, match="'action' is unbounded"):
            AIFModelEnv(make_world_model(), **_specs(action_spec=Unbounded((1,))))

    def test_wrong_action_size(self, make_world_model):
        with pytest.raises(ValueError, match=r"'action' has shape \(2,\)"):
            AIFModelEnv(make_world_model(), **_specs(action_spec=Bounded(-1.0, 1.0, (2,))))

    def test_bounds_mismatch(self, make_world_model):
        with pytest.raises(ValueError, match="bounds"):
            AIFModelEnv(make_world_model(), **_specs(action_spec=Bounded(-2.0, 2.0, (1,))))

    def test_needs_specs(self, make_world_model):
        with pytest.raises(ValueError, match="needs a real env"):
            AIFModelEnv(make_world_model())
