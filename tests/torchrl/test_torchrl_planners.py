"""EFEPlanner: TorchRL's planner contract, and proof that its maths is aif_core's."""

from __future__ import annotations

import pytest
import torch as th

pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import Bounded, Categorical, Composite, Unbounded  # noqa: E402
from torchrl.envs import GymEnv, StepCounter, TransformedEnv  # noqa: E402
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal  # noqa: E402
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv, MockBatchedUnLockedEnv  # noqa: E402

from aif_core import CompiledRollout, Objective, SequencePlanner, score_sequences  # noqa: E402
from aif_core.priors import amortised_prior  # noqa: E402
from torchrl_aif import AIFModelEnv, EFEPlanner  # noqa: E402

LOW, HIGH = -2.0, 3.0  # asymmetric bounds, so a missing affine map would show


def _mock_env(action_spec=None):
    # TorchRL's batched, unlocked mock env (observation of size 1) with a bounded action spec.
    env = MockBatchedUnLockedEnv(spec_locked=False)
    env.action_spec = Bounded(LOW, HIGH, (1,)) if action_spec is None else action_spec
    return env


def _planner(make_world_model, objective="feef", **kwargs):
    env = _mock_env()
    wm = make_world_model(state_dim=1, action_dim=1, action_spec=env.action_spec)
    config = {"planning_horizon": 4, "optim_steps": 2, "num_candidates": 16, "top_k": 4}
    config.update(kwargs)
    return env, wm, EFEPlanner(env, wm, objective=objective, **config)


def _to_core(action):
    return 2.0 * (action - LOW) / (HIGH - LOW) - 1.0


class TestPlannerContract:
    @pytest.mark.parametrize("batch_size", [(3,), (5,), (2, 3)])
    @pytest.mark.parametrize("objective", ["feef", "efe", "reward", "variance", "info"])
    @pytest.mark.parametrize("update", ["cem", "mirror"])
    def test_action_in_spec_other_keys_unchanged(self, make_world_model, batch_size, objective, update):
        env, _, planner = _planner(make_world_model, objective, update=update)
        td = env.reset(TensorDict(batch_size=batch_size))
        td_copy = td.clone()
        td = planner(td)
        action = td.get("action")
        assert action.shape == (*batch_size, *env.action_spec.shape)
        assert env.action_spec.is_in(action)
        assert set(td.keys()) == set(td_copy.keys()) | {"action"}
        for key in td_copy.keys(True, True):
            assert (td_copy[key] == td[key]).all()

    def test_on_aif_model_env_and_rollout(self, make_world_model):
        wm = make_world_model(state_dim=4, action_dim=2, action_spec=Bounded(-1.0, 1.0, (2,)))
        env = AIFModelEnv(
            wm,
            observation_spec=Composite(observation=Unbounded((4,))),
            action_spec=Composite(action=Bounded(-1.0, 1.0, (2,))),
        )
        planner = EFEPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=8, top_k=2)
        assert planner.world_model is wm
        rollout = env.rollout(3, planner)
        assert rollout["action"].shape == (3, 2)
        assert planner.last_plan.mean.shape == (1, 3, 2)

    def test_output_is_an_ordinary_tensor(self, make_world_model):
        env, _, planner = _planner(make_world_model)
        action = planner(env.reset(TensorDict(batch_size=[2])))["action"]
        assert not action.is_inference()
        (action * th.ones(1, requires_grad=True)).sum().backward()  # usable under autograd

    def test_errors(self, make_world_model):
        wm = make_world_model(state_dim=1, action_dim=1, action_spec=Bounded(LOW, HIGH, (1,)))
        with pytest.raises(ValueError, match="'action' is unbounded"):
            EFEPlanner(MockBatchedUnLockedEnv(), wm)
        with pytest.raises(ValueError, match="'action' is discrete"):
            EFEPlanner(_mock_env(Categorical(2, (1,))), wm)
        with pytest.raises(ValueError, match=r"observation spec 'observation' has shape \(1,\)"):
            EFEPlanner(_mock_env(), make_world_model(state_dim=2, action_spec=Bounded(LOW, HIGH, (1,))))
        with pytest.raises(ValueError, match="bounds"):
            EFEPlanner(_mock_env(), make_world_model(state_dim=1))
        with pytest.raises(ValueError, match="does not plan"):
            EFEPlanner(_mock_env(), wm, objective="random")
        with pytest.raises(ValueError, match="needs a world_model"):
            EFEPlanner(_mock_env())
        with pytest.raises(ValueError, match="batch_locked"):
            EFEPlanner(ContinuousActionVecMockEnv(), wm)


def _core_plan(planner, wm, obs, init_mean, init_std, seed, alternative=None, share=0.9, update="cem"):
    """The core planner's result from the given initial q, with the adapter's scores and draws."""
    objective = planner.objective
    core = SequencePlanner(1, horizon=4, n_candidates=16, n_iterations=2, update=update, top_k=4)
    th.manual_seed(seed)
    with th.no_grad():
        return core.plan(
            lambda a: score_sequences(
                wm.ensemble, wm.reward_model, objective, obs, a, planner.n_particles,
                propagation=planner.propagation,
            ).score,
            init_mean, init_std, None, alternative, share,
        )  # fmt: skip


class TestMathsLivesOnce:
    @pytest.mark.parametrize("objective", ["feef", "efe", "variance", "info"])
    @pytest.mark.parametrize(("propagation", "n_particles"), [("mixture", 2), ("mean", 8), ("ts", 4)])
    def test_scores_equal_core(self, make_world_model, objective, propagation, n_particles):
        env, wm, planner = _planner(
            make_world_model, objective, n_particles=n_particles, propagation=propagation
        )
        td = env.reset(TensorDict({"observation": th.randn(3, 1)}, [3]))
        actions = LOW + (HIGH - LOW) * th.rand(3, 10, 4, 1)
        th.manual_seed(7)
        scores = planner.score_candidates(td, actions)
        th.manual_seed(7)
        core = score_sequences(
            wm.ensemble, wm.reward_model, Objective(objective), td["observation"], _to_core(actions),
            n_particles, propagation=propagation,
        )  # fmt: skip
        th.testing.assert_close(scores.score, core.score)
        th.testing.assert_close(scores.extrinsic, core.extrinsic)
        th.testing.assert_close(scores.epistemic, core.epistemic)

    @pytest.mark.parametrize("update", ["cem", "mirror"])
    def test_plan_equals_core_planner(self, make_world_model, update):
        env, wm, planner = _planner(make_world_model, "feef", update=update)
        td = env.reset(TensorDict({"observation": th.randn(3, 1)}, [3]))
        th.manual_seed(11)
        action = planner(td)["action"]
        result = _core_plan(
            planner, wm, td["observation"], th.zeros(3, 4, 1), th.ones(3, 4, 1), 11, update=update
        )
        th.testing.assert_close(action, LOW + 0.5 * (result.mean[:, 0] + 1.0) * (HIGH - LOW))


def _tanh_normal_actor() -> ProbabilisticActor:
    net = TensorDictModule(
        th.nn.Sequential(MLP(in_features=1, out_features=2, num_cells=[8]), NormalParamExtractor()),
        ["observation"],
        ["loc", "scale"],
    )
    return ProbabilisticActor(
        net,
        in_keys=["loc", "scale"],
        spec=_mock_env().action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": LOW, "high": HIGH},
    )


class TestPolicyPrior:
    def _check(self, env, planner):
        td = env.reset(TensorDict({"observation": th.randn(3, 1)}, [3]))
        mean, std = planner.prior_moments(td)
        assert mean.shape == std.shape == (3, 4, 1)
        assert (mean.abs() <= 1).all() and (std >= 0).all()
        action = planner(td)["action"]
        assert env.action_spec.is_in(action)
        assert planner.last_plan.kl_init_final.shape == (3,)
        return td, mean, std

    def test_action_only_prior(self, make_world_model):
        prior = TensorDictModule(lambda obs: th.full_like(obs, 0.5), ["observation"], ["action"])
        env, _, planner = _planner(make_world_model, policy_prior=prior, init_std=0.3)
        _, mean, std = self._check(env, planner)
        th.testing.assert_close(mean, th.full_like(mean, _to_core(th.tensor(0.5)).item()))
        th.testing.assert_close(std, th.full_like(std, 0.3))

    def test_loc_scale_prior_is_core_amortised_prior(self, make_world_model):
        # The rollout and the tanh moment matching are aif_core's (the same function SB3's CHI calls).
        def prior_fn(obs):
            return 0.3 * obs + 0.2, 0.5 + 0.1 * obs.abs()

        prior = TensorDictModule(prior_fn, ["observation"], ["loc", "scale"])
        env, wm, planner = _planner(make_world_model, policy_prior=prior)
        td, mean, std = self._check(env, planner)
        core_mean, core_std = amortised_prior(wm.ensemble, prior_fn, td["observation"], 4)
        th.testing.assert_close(mean, core_mean)
        th.testing.assert_close(std, core_std)

    def test_tanh_normal_actor_prior(self, make_world_model):
        env, _, planner = _planner(make_world_model, policy_prior=_tanh_normal_actor())
        self._check(env, planner)

    def test_confident_prior_barely_moves(self, make_world_model):
        # CHI (Fig. 6.9): a prior with a tiny spread leaves the plan where the prior put it.
        def prior_fn(obs):
            return th.full_like(obs, 0.4), th.full_like(obs, 1e-4)

        prior = TensorDictModule(prior_fn, ["observation"], ["loc", "scale"])
        env, _, planner = _planner(make_world_model, policy_prior=prior)
        action = planner(env.reset(TensorDict(batch_size=[3])))["action"]
        expected = LOW + 0.5 * (th.tanh(th.tensor(0.4)) + 1.0) * (HIGH - LOW)
        th.testing.assert_close(action, th.full_like(action, expected.item()), atol=1e-2, rtol=0)


def _scores_with_and_without(planner, option, off):
    """Scores of the same candidates and draws with the planner's ``option`` as built, then set to ``off``."""
    states, actions = th.randn(2, 1), th.rand(2, 16, 4, 1) * 2 - 1
    scores = []
    with th.no_grad():
        for _ in range(2):
            planner.generator = th.Generator().manual_seed(0)
            scores.append(planner._scores(states, actions).score)
            setattr(planner, option, off)
    return scores


def test_compiled_rollout_gives_the_eager_scores(make_world_model):
    env, wm, planner = _planner(make_world_model, compile_rollout=True)
    assert isinstance(planner.compiled_rollout, CompiledRollout)
    compiled, eager = _scores_with_and_without(planner, "compiled_rollout", None)
    th.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="member-fixed"):
        _planner(make_world_model, compile_rollout=True, propagation="mixture")
    with pytest.raises(ValueError, match="does not know how many plans it will make"):
        _planner(make_world_model, compile_rollout="auto")


_PRIORS = {
    "loc and scale": lambda: TensorDictModule(
        lambda obs: (0.3 * obs + 0.2, 0.5 + 0.1 * obs.abs()), ["observation"], ["loc", "scale"]
    ),
    "action only": lambda: TensorDictModule(lambda obs: th.tanh(obs) + 0.5, ["observation"], ["action"]),
    "TanhNormal actor": _tanh_normal_actor,
}


@pytest.mark.parametrize("prior", list(_PRIORS))
def test_compiled_prior_gives_the_eager_prior(make_world_model, prior):
    env, wm, planner = _planner(make_world_model, compile_rollout=True, policy_prior=_PRIORS[prior]())
    td = env.reset(TensorDict({"observation": th.randn(3, 1)}, [3]))
    # The second call runs the cached graph: the prior's side effect (the action-only prior's flag that
    # widens the spread) must happen there too.
    compiled = [planner.prior_moments(td) for _ in range(2)]
    rollout, planner.compiled_rollout = planner.compiled_rollout, None
    eager = planner.prior_moments(td)
    assert rollout.fallback_reason is None
    for c, e in zip(compiled[0] + compiled[1], eager + eager):
        th.testing.assert_close(c, e, rtol=1e-5, atol=1e-6)
    assert eager[1].abs().max() > 0  # the spread, 0 for a collapsed prior, is compared too


def test_bfloat16_matmuls_score_as_float32(make_world_model):
    env, wm, planner = _planner(make_world_model, matmul_dtype="bfloat16")
    assert planner.matmul_dtype is th.bfloat16
    seen = []
    first = next(m for m in wm.reward_model.net if isinstance(m, th.nn.Linear))
    wm.reward_model.register_forward_pre_hook(lambda module, args: seen.append(first.low_precision))
    low, full = _scores_with_and_without(planner, "matmul_dtype", None)
    # The reward model behind the world model's reward function multiplied in bfloat16, then in float32.
    assert seen[0][0].dtype == th.bfloat16 and seen[-1] is None
    assert low.dtype == full.dtype and not th.equal(low, full)
    th.testing.assert_close(low, full, rtol=0.02, atol=0.02 * float(full.abs().max()))
    with pytest.raises(ValueError, match="matmul_dtype must be None"):
        _planner(make_world_model, matmul_dtype="int8")


def _still_world(make_world_model):
    """A world model in which no action moves the state (every member's weights zero: a zero mean delta)
    and every step earns a reward of 1, so that a candidate's score can be worked out by hand."""
    env = _mock_env()
    wm = make_world_model(
        state_dim=1, action_dim=1, action_spec=env.action_spec, reward=lambda s, a, s2: th.ones(s.shape[0])
    )
    with th.no_grad():
        for parameter in wm.ensemble.parameters():
            parameter.zero_()
    return env, wm


class TestValueAfterHorizon:
    @pytest.mark.parametrize("squeeze", [False, True])  # a ValueOperator writes (M, 1); (M,) works too
    def test_scores_by_hand(self, make_world_model, squeeze):
        env, wm = _still_world(make_world_model)

        def value(obs):
            v = 2.0 * obs + 0.5
            return v.squeeze(-1) if squeeze else v

        value_network = TensorDictModule(value, ["observation"], ["state_value"])
        planner = EFEPlanner(
            env, wm, objective="reward", planning_horizon=4, optim_steps=1, num_candidates=8, top_k=2,
            value_network=value_network, gamma=0.9,
        )  # fmt: skip
        obs = th.tensor([[0.3], [-1.2]])
        td = TensorDict({"observation": obs}, [2])
        scores = planner.score_candidates(td, LOW + (HIGH - LOW) * th.rand(2, 8, 4, 1))
        # sum_{t<4} 0.9^t * 1 + 0.9^4 * V(s_4), with s_4 = s_0 in the still world.
        expected = sum(0.9**t for t in range(4)) + 0.9**4 * (2.0 * obs + 0.5)
        th.testing.assert_close(scores.score, expected.expand(2, 8).to(scores.score.dtype))
        th.testing.assert_close(scores.extrinsic, scores.score)

    def test_discount_without_value(self, make_world_model):
        env, wm = _still_world(make_world_model)
        planner = EFEPlanner(
            env, wm, objective="reward", planning_horizon=3, optim_steps=1, num_candidates=4, top_k=2,
            gamma=0.5,
        )  # fmt: skip
        td = TensorDict({"observation": th.zeros(1, 1)}, [1])
        scores = planner.score_candidates(td, th.zeros(1, 4, 3, 1))
        th.testing.assert_close(scores.score, th.full((1, 4), 1.75, dtype=scores.score.dtype))  # 1 + .5 + .25
        plain = EFEPlanner(env, wm, objective="reward", planning_horizon=3, num_candidates=4, top_k=2)
        assert plain.gamma == 1.0  # the thesis' plain sum

    def test_plans_with_it(self, make_world_model):
        value = TensorDictModule(lambda obs: obs.sum(-1, keepdim=True), ["observation"], ["state_value"])
        env, _, planner = _planner(make_world_model, "reward", value_network=value, gamma=0.99)
        action = planner(env.reset(TensorDict(batch_size=[3])))["action"]
        assert env.action_spec.is_in(action)

    def test_errors(self, make_world_model):
        value_network = TensorDictModule(lambda obs: obs, ["observation"], ["state_value"])
        with pytest.raises(ValueError, match="needs gamma"):
            _planner(make_world_model, "reward", value_network=value_network)
        for gamma in (0.0, 1.5, float("nan")):
            with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
                _planner(make_world_model, "reward", gamma=gamma)
        wrong_key = TensorDictModule(lambda obs: obs, ["observation"], ["value"])
        env, _, planner = _planner(make_world_model, "reward", value_network=wrong_key, gamma=0.9)
        with pytest.raises(ValueError, match="must write 'state_value'.*wrote nothing"):
            planner(env.reset(TensorDict(batch_size=[2])))
        too_many = TensorDictModule(lambda obs: obs.expand(-1, 3), ["observation"], ["state_value"])
        env, _, planner = _planner(make_world_model, "reward", value_network=too_many, gamma=0.9)
        with pytest.raises(ValueError, match=r"wrote shape \(\d+, 3\)"):
            planner(env.reset(TensorDict(batch_size=[2])))


class TestWarmStart:
    def _td(self, env, plans, is_init):
        td = env.reset(TensorDict({"observation": th.randn(2, 1)}, [2]))
        td["plan"], td["is_init"] = plans, th.tensor(is_init)[:, None]
        return td

    def test_plans_from_the_carried_plan_and_restarts_at_episode_starts(self, make_world_model):
        env, wm, planner = _planner(make_world_model, warm_start=True)
        plans = 0.6 * th.rand(2, 4, 1) - 0.3
        td = self._td(env, plans, [True, False])
        th.manual_seed(3)
        out = planner(td)
        # Row 0 starts an episode: zeros; row 1 goes on from its carried plan.
        init_mean = th.stack([th.zeros(4, 1), plans[1]])
        result = _core_plan(planner, wm, td["observation"], init_mean, th.ones(2, 4, 1), 3)
        th.testing.assert_close(out["action"], LOW + 0.5 * (result.mean[:, 0] + 1.0) * (HIGH - LOW))
        # The plan written for the next step is this one shifted by a step, a zero appended.
        th.testing.assert_close(out["next", "plan"][:, :3], result.mean[:, 1:])
        assert (out["next", "plan"][:, 3] == 0).all() and not out["next", "plan"].is_inference()

    def test_the_carried_plan_changes_the_action(self, make_world_model):
        env, _, planner = _planner(make_world_model, warm_start=True)
        actions = []
        for is_init in ([True, True], [False, False]):
            th.manual_seed(5)
            actions.append(planner(self._td(env, th.full((2, 4, 1), 0.9), is_init))["action"])
        assert not th.allclose(actions[0], actions[1])

    def test_with_a_prior_the_carried_plan_is_the_alternative(self, make_world_model):
        def prior_fn(obs):
            return 0.3 * obs + 0.2, 0.5 + 0.1 * obs.abs()

        prior = TensorDictModule(prior_fn, ["observation"], ["loc", "scale"])
        env, wm, planner = _planner(
            make_world_model, policy_prior=prior, warm_start=True, warm_start_share=0.25
        )
        plans = 0.6 * th.rand(2, 4, 1) - 0.3
        td = self._td(env, plans, [False, True])
        mean, std = planner.prior_moments(td)
        th.manual_seed(9)
        action = planner(td)["action"]
        warm = th.stack([plans[0], th.zeros(4, 1)])
        result = _core_plan(planner, wm, td["observation"], mean, std, 9, (warm, th.ones_like(warm)), 0.25)
        th.testing.assert_close(action, LOW + 0.5 * (result.mean[:, 0] + 1.0) * (HIGH - LOW))

    def test_keys_primer_and_errors(self, make_world_model):
        env, _, planner = _planner(make_world_model, warm_start=True, plan_key=("aif", "plan"))
        assert ("aif", "plan") in planner.in_keys and ("next", "aif", "plan") in planner.out_keys
        primer = planner.make_tensordict_primer()
        assert primer.primers[("aif", "plan")].shape == (4, 1)
        td = env.reset(TensorDict({"observation": th.randn(2, 1)}, [2]))
        assert planner(td.clone())["next", "aif", "plan"].shape == (2, 4, 1)  # no plan yet: a cold start
        with pytest.warns(UserWarning, match="make_tensordict_primer"):  # and again: no primer on the env
            planner(td.clone())
        td["aif", "plan"] = th.zeros(2, 4, 1)
        with pytest.raises(ValueError, match="InitTracker"):
            planner(td.clone())
        td["is_init"] = th.zeros(2, 1, dtype=th.bool)
        td["aif", "plan"] = th.zeros(2, 3, 1)
        with pytest.raises(ValueError, match=r"one \(H, A\) = \(4, 1\) plan per start state"):
            planner(td)
        with pytest.raises(ValueError, match="warm_start_share"):
            _planner(make_world_model, warm_start=True, warm_start_share=0.0)
        _, _, stateless = _planner(make_world_model)
        assert len(stateless.make_tensordict_primer().primers.keys()) == 0
        assert "plan" not in stateless.in_keys


def test_a_collector_carries_the_plan_across_steps_and_restarts_it_per_episode(make_world_model):
    # A real env, episodes of 4 steps, and the transforms the collector appends from the planner.
    env = TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=4))
    env.set_seed(0)
    wm = make_world_model(state_dim=3, action_dim=1, action_spec=env.action_spec)
    planner = EFEPlanner(
        AIFModelEnv(wm, env), objective="reward", planning_horizon=5, optim_steps=2, num_candidates=16,
        top_k=4, warm_start=True,
    )  # fmt: skip
    collector = Collector(
        env, planner, frames_per_batch=10, total_frames=10, auto_register_policy_transforms=True
    )
    batch = next(iter(collector))
    collector.shutdown()
    first = batch["is_init"].squeeze(-1)
    assert first.tolist() == [True, False, False, False] * 2 + [True, False]
    assert (batch["plan"][first] == 0).all() and (batch["plan"][~first] != 0).any()
    # Within an episode, each step's carried plan is the one the step before wrote.
    going_on = ~first[1:]
    th.testing.assert_close(batch["plan"][1:][going_on], batch["next", "plan"][:-1][going_on])
