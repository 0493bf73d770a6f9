"""EFELoss: an actor scored by expected free energy on imagined rollouts, TorchRL loss conventions."""

from __future__ import annotations

import pytest
import torch as th

pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torchrl.data import Bounded  # noqa: E402
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal  # noqa: E402

from aif_core import Objective, fit_ensemble, imagine_step  # noqa: E402
from torchrl_aif import EFELoss  # noqa: E402

ACTION_SPEC = Bounded(-2.0, 2.0, (1,))


def _actor(state_dim=3, stochastic=True):
    if not stochastic:
        net = th.nn.Sequential(th.nn.Linear(state_dim, 1), th.nn.Tanh())
        return TensorDictModule(lambda x: 2.0 * net(x), ["observation"], ["action"]), net
    net = th.nn.Sequential(MLP(in_features=state_dim, out_features=2, num_cells=[16]), NormalParamExtractor())
    module = TensorDictModule(net, ["observation"], ["loc", "scale"])
    actor = ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=ACTION_SPEC,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -2.0, "high": 2.0},
    )
    return actor, actor


def _obs(*batch_size, state_dim=3):
    return TensorDict({"observation": th.randn(*batch_size, state_dim)}, list(batch_size))


class TestEFELoss:
    def test_default_keys(self, make_world_model):
        loss = EFELoss(_actor()[0], make_world_model(action_spec=ACTION_SPEC), horizon=3)
        assert loss.tensor_keys.observation == "observation"
        assert loss.tensor_keys.action == "action"
        assert loss.in_keys == ["observation"]
        assert loss.out_keys == ["loss_actor", "extrinsic_value", "epistemic_value"]

    def test_set_keys(self, make_world_model):
        loss = EFELoss(_actor()[0], make_world_model(action_spec=ACTION_SPEC), horizon=3)
        loss.set_keys(action="act")
        assert loss.tensor_keys.action == "act"
        loss.set_keys(observation="obs")
        assert loss.in_keys == ["obs"]
        with pytest.raises(ValueError, match="not an accepted tensordict key"):
            loss.set_keys(reward="r")

    @pytest.mark.parametrize("stochastic", [True, False])
    @pytest.mark.parametrize("objective", ["feef", "efe", "reward", "variance", "info"])
    def test_loss_actor_grads_only_actor(self, make_world_model, stochastic, objective):
        wm = make_world_model(action_spec=ACTION_SPEC)
        actor, net = _actor(stochastic=stochastic)
        loss = EFELoss(actor, wm, objective=objective, horizon=4, n_particles=2)
        out = loss(_obs(8))
        assert not out["extrinsic_value"].requires_grad and not out["epistemic_value"].requires_grad
        out["loss_actor"].backward()
        assert all(p.grad is not None for p in net.parameters())
        assert any(p.grad.abs().sum() > 0 for p in net.parameters())
        assert all(p.grad is None for p in wm.parameters())
        # The world model's parameters are back in place, still trainable parameters.
        assert all(isinstance(p, th.nn.Parameter) and p.requires_grad for p in wm.parameters())

    def test_matches_core_imagine_step(self, make_world_model):
        wm = make_world_model(action_spec=ACTION_SPEC)
        actor, net = _actor(stochastic=False)
        objective = Objective("feef", info_weight=0.5)
        loss = EFELoss(actor, wm, objective=objective, horizon=3)
        td = _obs(6)
        th.manual_seed(4)
        out = loss(td)
        th.manual_seed(4)
        states, ext, epi = td["observation"], 0.0, 0.0
        with th.no_grad():
            for _ in range(3):
                core_action = (2.0 * net(states)) / 2.0  # env units [-2, 2] -> core [-1, 1]
                states, e, i = imagine_step(wm.ensemble, wm.reward_model, objective, states, core_action)
                ext, epi = ext + e, epi + i
        th.testing.assert_close(out["extrinsic_value"], ext.mean())
        th.testing.assert_close(out["epistemic_value"], epi.mean())
        th.testing.assert_close(out["loss_actor"], -objective.combine(ext, epi).mean())

    def test_kwargs_equal_tensordict_call(self, make_world_model):
        loss = EFELoss(_actor()[0], make_world_model(action_spec=ACTION_SPEC), horizon=3)
        td = _obs(8)
        th.manual_seed(9)
        out = loss(td)
        th.manual_seed(9)
        values = loss(observation=td["observation"])
        for key, value in zip(loss.out_keys, values):
            th.testing.assert_close(value, out[key])

    def test_ndim_batch_equals_flat(self, make_world_model):
        loss = EFELoss(_actor()[0], make_world_model(action_spec=ACTION_SPEC), horizon=3)
        td = _obs(2, 4)
        th.manual_seed(6)
        out_nd = loss(td)
        th.manual_seed(6)
        out_flat = loss(td.reshape(-1))
        for key in out_nd.keys(True, True):
            th.testing.assert_close(out_nd[key], out_flat[key])

    def test_parameters_are_the_actors_only(self, make_world_model):
        # TorchRL's idiom Adam(loss.parameters()) must never hand the optimiser the frozen world model.
        wm = make_world_model(action_spec=ACTION_SPEC)
        actor, _ = _actor()
        loss = EFELoss(actor, wm, horizon=3)
        assert {id(p) for p in loss.parameters()} == {id(p) for p in actor.parameters()}
        assert all(key.startswith("actor_network.") for key in loss.state_dict())
        before = {k: v.clone() for k, v in wm.state_dict().items()}
        optim = th.optim.Adam(loss.parameters(), lr=0.1)
        for _ in range(3):
            optim.zero_grad()
            loss(_obs(8))["loss_actor"].backward()
            optim.step()
        for key, value in wm.state_dict().items():
            th.testing.assert_close(value, before[key])
        assert loss.world_model is wm

    def test_make_value_estimator_says_what_to_do(self, make_world_model):
        from torchrl.objectives.utils import ValueEstimators

        from torchrl_aif import EnsembleModelLoss

        wm = make_world_model(action_spec=ACTION_SPEC)
        with pytest.raises(NotImplementedError, match="horizon.*SACLoss"):
            EFELoss(_actor()[0], wm, horizon=3).make_value_estimator(ValueEstimators.TD0)
        with pytest.raises(NotImplementedError, match="no value estimator"):
            EnsembleModelLoss(wm).make_value_estimator()

    def test_state_dict_round_trip(self, make_world_model):
        wm = make_world_model(action_spec=ACTION_SPEC)
        loss = EFELoss(_actor()[0], wm, horizon=3)
        other = EFELoss(_actor()[0], wm, horizon=3)  # the state dict is the actor's: same world model
        other.load_state_dict(loss.state_dict())
        td = _obs(5)
        th.manual_seed(8)
        expected = loss(td)
        th.manual_seed(8)
        got = other(td)
        for key in expected.keys(True, True):
            th.testing.assert_close(got[key], expected[key])

    def test_errors(self, make_world_model):
        with pytest.raises(ValueError, match="random"):
            EFELoss(_actor()[0], make_world_model(action_spec=ACTION_SPEC), objective="random")
        with pytest.raises(ValueError, match="horizon"):
            EFELoss(_actor()[0], make_world_model(action_spec=ACTION_SPEC), horizon=0)

    def test_actor_learns_on_imagined_rollouts(self, make_world_model):
        # A learned model of a known system (s' = s + 0.25 a on both coordinates, reward -|s|^2): the actor
        # trained by EFELoss must lower its expected free energy and raise its imagined return.
        state_dim = 2
        wm = make_world_model(
            state_dim=state_dim,
            action_spec=ACTION_SPEC,
            hidden=(32,),
            reward=lambda s, a, s2: -s.square().sum(-1),
        )
        states = 2 * th.randn(1024, state_dim)
        actions = 2 * th.rand(1024, 1) - 1  # core units
        fit_ensemble(wm.ensemble, states, actions, states + 0.5 * actions, n_epochs=20, batch_size=128)
        actor, net = _actor(state_dim=state_dim)
        loss = EFELoss(actor, wm, objective=Objective("feef", info_weight=0.1), horizon=6)
        optim = th.optim.Adam(net.parameters(), lr=1e-2)
        start = _obs(128, state_dim=state_dim)
        history = []
        for _ in range(40):
            out = loss(start)
            optim.zero_grad()
            out["loss_actor"].backward()
            optim.step()
            history.append(out.detach())
        first, last = history[:5], history[-5:]
        mean = lambda tds, key: th.stack([td[key] for td in tds]).mean()  # noqa: E731
        assert mean(last, "loss_actor") < mean(first, "loss_actor") - 1.0
        assert mean(last, "extrinsic_value") > mean(first, "extrinsic_value") + 1.0
