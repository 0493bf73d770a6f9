"""PlanDistillationLoss: the policy prior regressed toward the planned actions, TorchRL loss conventions."""

from __future__ import annotations

import pytest
import torch as th

pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torchrl.data import Bounded, Composite, Unbounded  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator  # noqa: E402

from torchrl_aif import PlanDistillationLoss  # noqa: E402

ACTION_SPEC = Bounded(-2.0, 2.0, (2,))


def _stochastic_actor():
    net = th.nn.Sequential(MLP(in_features=3, out_features=4, num_cells=[16]), NormalParamExtractor())
    return ProbabilisticActor(
        TensorDictModule(net, ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=ACTION_SPEC,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -2.0, "high": 2.0},
    )


def _deterministic_actor():
    net = th.nn.Linear(3, 2)
    return TensorDictModule(lambda x: 2.0 * th.tanh(net(x)), ["observation"], ["action"]), net


def _critic():
    return ValueOperator(MLP(in_features=5, out_features=1, num_cells=[16]), ["observation", "action"])


def _batch(n=64):
    return TensorDict({"observation": th.randn(n, 3), "action": 4.0 * th.rand(n, 2) - 2.0}, [n])


def _mean_abs_q(critic, obs, action):
    with th.no_grad():
        q = critic(TensorDict({"observation": obs, "action": action}, [obs.shape[0]]))["state_action_value"]
    return q.abs().mean()


class TestPlanDistillationLoss:
    def test_default_keys(self):
        loss = PlanDistillationLoss(_stochastic_actor(), _critic(), ACTION_SPEC)
        assert loss.tensor_keys.observation == "observation" and loss.tensor_keys.action == "action"
        assert (loss.tensor_keys.loc, loss.tensor_keys.scale) == ("loc", "scale")
        assert loss.tensor_keys.state_action_value == "state_action_value"
        assert loss.in_keys == ["observation", "action"]
        assert loss.out_keys == ["loss_distill", "action_error"]

    def test_set_keys(self):
        loss = PlanDistillationLoss(_stochastic_actor(), _critic(), ACTION_SPEC)
        loss.set_keys(observation="obs")
        assert loss.in_keys == ["obs", "action"]
        with pytest.raises(ValueError, match="not an accepted tensordict key"):
            loss.set_keys(reward="r")

    def test_nll_against_a_monte_carlo_moment_match(self):
        # Independent of the core's quadrature: the squashed Gaussian's moments by sampling, the NLL by hand.
        actor, critic, batch = _stochastic_actor(), _critic(), _batch()
        loss = PlanDistillationLoss(actor, critic, ACTION_SPEC, weight=0.7, loss_type="nll")
        out = loss(batch)
        with th.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            acted = actor(TensorDict({"observation": batch["observation"]}, [64]))
        loc, scale = acted["loc"], acted["scale"]
        samples = th.tanh(loc + scale * th.randn(200_000, *loc.shape))
        mean, var = samples.mean(0), samples.var(0) + 0.01**2
        planned = batch["action"] / 2.0  # [-2, 2] onto [-1, 1]
        nll = 0.5 * ((planned - mean).square() / var + var.log())
        q_scale = _mean_abs_q(critic, batch["observation"], acted["action"])
        th.testing.assert_close(
            out["loss_distill"].detach(), 0.7 * q_scale * nll.mean(), rtol=1e-2, atol=1e-3
        )

    def test_mse_by_hand_on_a_deterministic_actor(self):
        (actor, net), critic, batch = _deterministic_actor(), _critic(), _batch()
        out = PlanDistillationLoss(actor, critic, ACTION_SPEC, weight=0.4, loss_type="mse")(batch)
        with th.no_grad():
            action = 2.0 * th.tanh(net(batch["observation"]))
        error = ((action - batch["action"]) / 2.0).square().mean()
        q_scale = _mean_abs_q(critic, batch["observation"], action)
        th.testing.assert_close(out["loss_distill"].detach(), 0.4 * q_scale * error)
        th.testing.assert_close(out["action_error"], error)

    def test_only_the_actor_learns(self):
        actor, critic = _stochastic_actor(), _critic()
        loss = PlanDistillationLoss(actor, critic, ACTION_SPEC)
        assert {id(p) for p in loss.parameters()} == {id(p) for p in actor.parameters()}
        loss(_batch())["loss_distill"].backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
        assert all(p.grad is None for p in critic.parameters())

    @pytest.mark.parametrize("loss_type", ["nll", "mse"])
    def test_descent_moves_the_actor_onto_the_plans(self, loss_type):
        # The planner always executed (1.0, -1.5) in env units: the actor's deterministic action goes there.
        actor, critic = _stochastic_actor(), _critic()
        loss = PlanDistillationLoss(actor, critic, ACTION_SPEC, weight=1.0, loss_type=loss_type)
        batch = _batch(128)
        batch["action"] = th.tensor([1.0, -1.5]).expand(128, 2).clone()
        optimiser = th.optim.Adam(loss.parameters(), lr=1e-2)
        first = loss(batch)["action_error"].item()
        for _ in range(300):
            optimiser.zero_grad()
            loss(batch)["loss_distill"].backward()
            optimiser.step()
        last = loss(batch)["action_error"].item()
        assert last < 0.05 * first and last < 0.01

    def test_bad_inputs(self):
        actor, critic = _stochastic_actor(), _critic()
        with pytest.raises(ValueError, match="unknown loss_type"):
            PlanDistillationLoss(actor, critic, ACTION_SPEC, loss_type="kl")
        with pytest.raises(ValueError, match="weight"):
            PlanDistillationLoss(actor, critic, ACTION_SPEC, weight=-1.0)
        with pytest.raises(ValueError, match="unbounded"):
            PlanDistillationLoss(actor, critic, Unbounded((2,)))
        with pytest.raises(ValueError, match="no entry"):
            PlanDistillationLoss(actor, critic, Composite(act=ACTION_SPEC))
        deterministic, _ = _deterministic_actor()
        with pytest.raises(ValueError, match="loss_type='mse'"):
            PlanDistillationLoss(deterministic, critic, ACTION_SPEC, loss_type="nll")(_batch())
        with pytest.raises(NotImplementedError, match="no value estimator"):
            PlanDistillationLoss(actor, critic, ACTION_SPEC).make_value_estimator()

    def test_composite_spec_and_batch_dims(self):
        actor, critic = _stochastic_actor(), _critic()
        loss = PlanDistillationLoss(actor, critic, Composite(action=ACTION_SPEC))
        batch = TensorDict({"observation": th.randn(4, 5, 3), "action": 4.0 * th.rand(4, 5, 2) - 2.0}, [4, 5])
        flat = batch.reshape(-1)
        th.testing.assert_close(loss(batch)["loss_distill"], loss(flat)["loss_distill"])
