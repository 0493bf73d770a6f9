"""CHI's hybrid inference: the amortised prior, the planner it initialises, early stopping, gSDE, learning."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

import sb3_aif  # noqa: F401  (registers the task ids)
from aif_core.priors import amortised_prior, squashed_gaussian_moments
from sb3_aif import CHI
from sb3_aif.chi import CHIPolicy
from sb3_aif.chi.policies import ActorMoments, CriticValue
from sb3_aif.common.model_learning import replay_transitions

#: Displacement per unit action of the hand-built linear dynamics.
SPEED = 0.05


@pytest.mark.parametrize("mu", [-2.0, 0.0, 1.5, 6.0])
@pytest.mark.parametrize("sigma", [1e-6, 0.05, 0.5, 1.0, 3.0, math.exp(2.0)])
def test_squashed_moments_match_monte_carlo(mu, sigma):
    gen = th.Generator().manual_seed(0)
    samples = th.tanh(mu + sigma * th.randn(400_000, dtype=th.float64, generator=gen))
    mean, std = squashed_gaussian_moments(th.tensor([mu]), th.tensor([sigma]))
    # Monte Carlo error is about std / sqrt(N) < 2e-3; relative accuracy matters for tiny spreads.
    assert float(mean) == pytest.approx(samples.mean().item(), abs=3e-3)
    assert float(std) == pytest.approx(samples.std().item(), rel=2e-2, abs=3e-3)
    assert -1 <= float(mean) <= 1 and 0 <= float(std) <= 1


def test_squashed_moments_for_tiny_and_saturated_spreads():
    mean, std = squashed_gaussian_moments(th.tensor([0.3, 30.0, -40.0]), th.tensor([1e-9, 1.0, 1e-3]))
    # Delta method limit for a tiny spread; saturation elsewhere.
    assert float(std[0]) == pytest.approx((1 - math.tanh(0.3) ** 2) * 1e-9, rel=1e-3)
    th.testing.assert_close(mean[1:], th.tensor([1.0, -1.0]))
    assert th.all(std[1:] < 1e-6)


def linear_policy(
    target: tuple[float, float] = (0.5, -0.3),
    log_std: float = -4.0,
    n_iterations: int = 8,
    reward_fn=None,
    **kwargs,
) -> CHIPolicy:
    """A CHIPolicy on a 2-D state whose ensemble is exactly s' = s + SPEED * a (tiny noise) and whose actor
    is the constant squashed Gaussian tanh(N(atanh(target), e^log_std)) everywhere."""
    space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    goal = th.tensor(target)
    if reward_fn is None:

        def reward_fn(s, a, s_next):
            # The best action is ``target`` at every state: the model agrees with that prior.
            return -(a - goal).square().sum(-1)

    config = dict(ensemble_size=2, horizon=5, n_candidates=200, n_iterations=n_iterations, beta=0.5)
    config.update(kwargs)
    policy = CHIPolicy(
        space, space, lambda _: 1e-3, net_arch=[8], model_net_arch=[], reward_fn=reward_fn, **config
    )
    with th.no_grad():
        head = policy.ensemble.head
        head.weight.zero_()
        head.bias.zero_()
        head.bias[..., 2:] = -30.0  # log-variance at its lower bound
        for j in range(2):
            head.weight[:, 2 + j, j] = SPEED
        actor = policy.actor
        actor.mu.weight.zero_()
        actor.mu.bias.copy_(th.atanh(th.tensor(target)))
        actor.log_std.weight.zero_()
        actor.log_std.bias.fill_(log_std)
    policy.n_model_fits += 1
    return policy


def test_prior_is_the_actor_rolled_through_the_model():
    policy = linear_policy(target=(0.5, -0.3), log_std=-1.0)
    states = th.tensor([[0.0, 0.0], [0.2, -0.4]])
    mean, std = policy.amortised_prior(states)
    assert mean.shape == std.shape == (2, policy.planner.horizon, 2)
    expected_mean, expected_std = squashed_gaussian_moments(
        th.atanh(th.tensor([0.5, -0.3])), th.tensor(math.exp(-1))
    )
    th.testing.assert_close(mean, expected_mean.expand_as(mean))
    th.testing.assert_close(std, expected_std.expand_as(std))
    # The imagined states follow the prior's mean action through the ensemble's mean prediction.
    visited = []

    def recording_policy(s):
        visited.append(s)
        return policy.policy_moments(s)

    amortised_prior(policy.ensemble, recording_policy, states, 3)
    th.testing.assert_close(visited[2], states + 2 * SPEED * expected_mean, atol=1e-5, rtol=0)
    # Deterministic: the prior is a function of the state and the weights.
    th.testing.assert_close(policy.amortised_prior(states)[0], mean, rtol=0, atol=0)


def test_confident_prior_that_the_model_agrees_with_is_kept():
    # Fig. 6.9: the amortised proposal alone (Algorithm 3) keeps a prior that the scores agree with.
    policy = linear_policy(target=(0.5, -0.3), log_std=-4.0, proposal="amortised")
    states = th.zeros(1, 2)
    action = policy.plan(states, deterministic=True)
    prior_mean, _ = policy.amortised_prior(states)
    th.testing.assert_close(action, prior_mean[:, 0], atol=5e-3, rtol=0)
    assert policy.last_plan["kl_init_final"] < 5.0


@pytest.mark.parametrize(("share", "bound"), [(0.5, 0.05), (0.9, 0.1)])
def test_mixture_stays_near_a_prior_that_the_model_agrees_with(share, bound):
    # A share of the first candidates comes from N(0, 1) at an episode's start. Those near the target score
    # as well as the prior's and pull the plan a little, the more the larger their share; the far ones get
    # little weight, so the plan stays far nearer the prior than the broad start (measured: 2.5% of the
    # distance between the starts at a share of 0.5, 6.3% at 0.9).
    policy = linear_policy(target=(0.5, -0.3), log_std=-4.0, proposal="mixture", proposal_share=share)
    states = th.zeros(1, 2)
    action = policy.plan(states, deterministic=True)
    prior_mean, _ = policy.amortised_prior(states)
    distance_between_starts = th.linalg.norm(prior_mean[:, 0]).item()
    assert th.linalg.norm(action - prior_mean[:, 0]).item() < bound * distance_between_starts


def test_wrong_prior_is_corrected():
    a_star = th.tensor([0.5, -0.3])

    def reward_fn(s, a, s_next):
        return -(a - a_star).square().sum(-1)

    # The actor prefers (-0.5, 0.3); the model's reward says (0.5, -0.3). Fig. 6.9's dynamics are those of
    # the thesis' proposal (Algorithm 3): the mixture's broad candidates correct both priors alike.
    states = th.zeros(1, 2)
    uncertain = linear_policy(target=(-0.5, 0.3), log_std=-0.5, reward_fn=reward_fn, proposal="amortised")
    prior_mean, _ = uncertain.amortised_prior(states)
    prior_error = th.linalg.norm(prior_mean[0, 0] - a_star)
    uncertain_error = th.linalg.norm(uncertain.plan(states, deterministic=True) - a_star)
    assert uncertain_error < 0.35 * prior_error
    # A confident but wrong prior is still moved towards the model's optimum, but less far.
    confident = linear_policy(target=(-0.5, 0.3), log_std=-2.0, reward_fn=reward_fn, proposal="amortised")
    confident_error = th.linalg.norm(confident.plan(states, deterministic=True) - a_star)
    assert uncertain_error < confident_error < 0.9 * prior_error
    agreeing = linear_policy(target=(0.5, -0.3), log_std=-2.0, reward_fn=reward_fn, proposal="amortised")
    agreeing.plan(states, deterministic=True)
    assert confident.last_plan["kl_init_final"] > 10 * agreeing.last_plan["kl_init_final"]


@pytest.mark.parametrize("scale", [1e6, 1e30, -1e30])
def test_extreme_returns_give_finite_plans(scale):
    def reward_fn(s, a, s_next):
        return scale * (a[..., 0] - a[..., 1])

    policy = linear_policy(reward_fn=reward_fn, log_std=-0.5)
    for deterministic in (True, False):
        action = policy.plan(th.zeros(3, 2), deterministic)
        assert th.isfinite(action).all() and action.abs().max() <= 1
        assert math.isfinite(policy.last_plan["kl_init_final"])


def test_early_stopping_rules():
    states = th.zeros(2, 2)
    full = linear_policy(log_std=-0.5, n_iterations=6)
    full.plan(states, deterministic=True)
    assert full.last_plan["iterations"] == 6
    # A loose KL tolerance stops after the first refit.
    loose = linear_policy(log_std=-0.5, n_iterations=6, kl_tol=1e6)
    loose.plan(states, deterministic=True)
    assert loose.last_plan["iterations"] == 1
    # Below the spread threshold the prior's mean is executed without iterating.
    skip = linear_policy(log_std=-4.0, n_iterations=6, std_tol=0.05)
    action = skip.plan(states, deterministic=True)
    prior_mean, _ = skip.amortised_prior(states)
    assert skip.last_plan["iterations"] == 0 and skip.last_plan["kl_init_final"] == 0
    assert skip.last_plan["planned_share"] == 0
    th.testing.assert_close(action, prior_mean[:, 0], rtol=0, atol=0)
    # Above it, planning runs.
    wide = linear_policy(log_std=-0.5, n_iterations=6, std_tol=0.05)
    wide.plan(states, deterministic=True)
    assert wide.last_plan["iterations"] == 6 and wide.last_plan["planned_share"] == 1


def test_gsde_spread_is_the_state_dependent_std():
    env = gym.make("Pendulum-v1", max_episode_steps=40)
    model = CHI(
        "MlpPolicy",
        env,
        use_sde=True,
        learning_starts=30,
        buffer_size=300,
        batch_size=16,
        ensemble_size=2,
        horizon=3,
        n_candidates=12,
        n_iterations=2,
        n_epochs=2,
        policy_kwargs=dict(net_arch=[16, 16], model_net_arch=[16], reward_net_arch=[16], log_std_init=-1.0),
        seed=0,
    )
    model.learn(60)
    assert model.policy.plans
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(3)]))
    mu, sigma = model.policy.policy_moments(obs)
    # Monte Carlo over gSDE's exploration matrices: u = mu + latent @ E, E_ij ~ N(0, std_ij^2).
    actor = model.actor
    with th.no_grad():
        latent = actor.latent_pi(actor.extract_features(obs, actor.features_extractor))
        std = actor.action_dist.get_std(actor.log_std)
        gen = th.Generator().manual_seed(0)
        noise = th.randn((20_000, *std.shape), generator=gen) * std
        samples = mu + th.einsum("bl,nla->nba", latent, noise)
    th.testing.assert_close(sigma, samples.std(0), rtol=3e-2, atol=1e-3)
    th.testing.assert_close(mu, samples.mean(0), rtol=0, atol=5e-2 * float(sigma.max()))
    prior_mean, prior_std = model.policy.amortised_prior(obs)
    expected_mean, expected_std = squashed_gaussian_moments(mu, sigma)
    th.testing.assert_close(prior_mean[:, 0], expected_mean)
    th.testing.assert_close(prior_std[:, 0], expected_std)
    action, _ = model.predict(obs.numpy(), deterministic=True)
    assert action.shape == (3, 1)


class _Episodes(BaseCallback):
    """Records, per episode, whether the goal was reached."""

    def __init__(self) -> None:
        super().__init__()
        self.reached: list[bool] = []
        self._now = False

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self._now |= bool(info.get("is_success"))
        if self.locals["dones"][0]:
            self.reached.append(self._now)
            self._now = False
        return True


def point_mass_chi(**kwargs) -> CHI:
    env = gym.make("sb3_aif/PointMassWall-v0", episode_steps=50)
    config = dict(
        seed=0,
        learning_starts=50,
        batch_size=64,
        ensemble_size=3,
        horizon=8,
        n_candidates=64,
        n_iterations=3,
        beta=0.2,
        n_epochs=30,
        model_batch_size=32,
        policy_kwargs=dict(net_arch=[32, 32], model_net_arch=[32, 32], reward_net_arch=[32, 32]),
    )
    return CHI("MlpPolicy", env, **{**config, **kwargs})


def test_chi_reaches_the_point_mass_goal():
    """One random episode, then CHI plans its way through the hole within a few episodes.

    The task's reward is given (``reward_fn``), so the test isolates what CHI learns and does each step:
    the dynamics fits, SAC's prior and the planner. A reward learned from one random episode near the
    start extrapolates poorly to the goal and needs more episodes (see the measurement in the README).
    """
    goal = th.tensor([0.95, 0.95])
    model = point_mass_chi(reward_fn=lambda s, a, s_next: -th.linalg.norm(s_next - goal, dim=-1))
    episodes = _Episodes()
    model.learn(5 * 50, callback=episodes)
    assert not episodes.reached[0], "the random warm-up episode should not reach the goal"
    assert any(episodes.reached), episodes.reached


def test_models_fit_the_replay_buffer():
    """The ensemble and reward model are fitted on aligned (s_t, a_t, s_{t+1}, r_t) rows of the buffer."""
    model = point_mass_chi(n_epochs=60, model_batch_size=16)
    model.learn(2 * 50)
    states, actions, next_states, rewards = replay_transitions(model.replay_buffer, model.device)
    assert states.shape == (100, 2) and rewards.shape == (100,)
    with th.no_grad():
        predicted, _ = model.policy.ensemble.next_state_moments(states, actions)
        reward = model.policy.reward_model(states, actions, next_states)
    # The true dynamics move by 0.05 * a per step; the reward is minus the distance after the move.
    th.testing.assert_close(next_states, (states + SPEED * actions).clamp(0, 1), atol=1e-5, rtol=0)
    # Errors well below a step (0.05) and the spread of the rewards: no row is paired with the wrong step
    # (a row off by one would be out by the next move, 0.025 on average over uniform actions). Rows against
    # a wall, where the clamp bends the dynamics, are fitted less closely than the rest.
    assert (predicted.mean(0) - next_states).abs().mean() < 0.2 * SPEED
    assert (reward - rewards).abs().mean() < 0.3 * rewards.std()


def test_terminal_value_is_the_critic_at_the_imagined_final_state():
    # Zero reward: a sequence's score is gamma^H times SAC's value of where the model says it ends.
    policy = linear_policy(reward_fn=lambda s, a, n: th.zeros(s.shape[:1]), terminal_value=True, gamma=0.9)
    states = th.tensor([[0.1, -0.2]])
    actions = th.rand(1, 6, policy.planner.horizon, 2, generator=th.Generator().manual_seed(0)) * 2 - 1
    scores = policy.score_sequences(states, actions, None, policy.gamma, policy.value)
    final = states[:, None] + SPEED * actions.sum(2)  # (1, N, 2): the linear model's mean trajectory
    with th.no_grad():
        q = th.cat(policy.critic(final[0], policy.actor(final[0], deterministic=True)), dim=1)
    expected = 0.9**policy.planner.horizon * q.min(dim=1).values
    th.testing.assert_close(scores.score[0], expected.double(), atol=1e-4, rtol=1e-4)
    with th.no_grad():
        th.testing.assert_close(policy.value(final[0]), q.min(dim=1).values)


def test_terminal_value_needs_the_reward_objective():
    from aif_core import Objective

    with pytest.raises(ValueError, match="objective='reward'"):
        linear_policy(terminal_value=True, objective=Objective("feef"))


def test_terminal_value_auto_is_on_with_the_reward_objective_and_the_actor_proposal():
    from aif_core import Objective

    assert linear_policy().terminal_value is True  # the default "auto", objective "reward"
    assert linear_policy(objective=Objective("feef")).terminal_value is False
    assert linear_policy(proposal="previous").terminal_value is False  # the planner without SAC
    assert linear_policy(terminal_value=False).terminal_value is False
    with pytest.raises(ValueError, match="True, False or 'auto'"):
        linear_policy(terminal_value="on")


def test_no_prior_plans_from_the_shifted_previous_plan_and_never_asks_the_actor():
    a_star = th.tensor([0.5, -0.3])

    def reward_fn(s, a, s_next):
        return -(a - a_star).square().sum(-1)

    states = th.zeros(2, 2)
    policy = linear_policy(target=(-0.5, 0.3), log_std=-4.0, reward_fn=reward_fn, proposal="previous")
    with th.no_grad():
        policy.actor.mu.bias.fill_(math.nan)  # an actor that would poison any plan it proposed
    first = policy.plan(states)
    assert th.isfinite(first).all()
    # The confident, wrong actor is ignored: the plan goes where the reward is.
    assert th.linalg.norm(first - a_star, dim=-1).max() < 0.2
    kept = policy._warm_start.clone()
    assert kept.shape == (2, policy.planner.horizon, 2) and (kept[:, -1] == 0).all()
    # The next learning-time plan starts from that shifted plan, with the planner's broad initial spread.
    mean, std = policy.warm_started(policy.planner, 2, states.device, deterministic=False)
    th.testing.assert_close(mean, kept)
    th.testing.assert_close(std, th.ones_like(std))
    # An episode's end forgets its env's warm start only; a deterministic plan never reads one.
    policy.reset_plans(th.tensor([True, False]))
    assert (policy._warm_start[0] == 0).all() and (policy._warm_start[1] == kept[1]).all()
    mean, _ = policy.warm_started(policy.planner, 2, states.device, deterministic=True)
    assert (mean == 0).all()


def test_unknown_proposal_raises():
    with pytest.raises(ValueError, match="unknown proposal 'actor'"):
        linear_policy(proposal="actor")


def test_mixture_proposal_follows_the_scores_when_the_prior_is_confidently_wrong():
    a_star = th.tensor([0.5, -0.3])

    def reward_fn(s, a, s_next):
        return -(a - a_star).square().sum(-1)

    states = th.zeros(1, 2)
    errors = {}
    for proposal in ("amortised", "previous", "mixture"):
        th.manual_seed(0)
        policy = linear_policy(target=(-0.5, 0.3), log_std=-4.0, reward_fn=reward_fn, proposal=proposal)
        errors[proposal] = th.linalg.norm(policy.plan(states) - a_star).item()
    assert errors["amortised"] > 1.0  # the confident prior holds the plan far from a*
    assert errors["mixture"] < 0.15 and errors["previous"] < 0.15
    with pytest.raises(ValueError, match="proposal_share"):
        linear_policy(proposal="mixture", proposal_share=1.5)


def small_policy(**kwargs) -> CHIPolicy:
    """A CHIPolicy on 3-D states and 2-D actions with SAC's [8, 8] networks."""
    space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    return CHIPolicy(
        space, spaces.Box(-1.0, 1.0, (2,), np.float32), lambda _: 1e-3, net_arch=[8, 8], **kwargs
    )


def test_the_prior_reads_the_actors_layers_alone_with_the_same_numbers():
    policy = small_policy()
    moments = policy.prior_policy
    assert isinstance(moments, ActorMoments)
    states = th.randn(16, 3, generator=th.Generator().manual_seed(0)) * 3
    with th.no_grad():
        policy.actor.log_std.bias.fill_(5.0)  # above SAC's cap: the clamp is part of the moments
        for got, expected in zip(moments(states), policy.policy_moments(states), strict=True):
            th.testing.assert_close(got, expected, rtol=0, atol=0)
    # The layers are shared, not registered twice: the state dict is SAC's plus the models'.
    assert not any(key.startswith("prior_policy") for key in policy.state_dict())
    with th.no_grad():
        policy.actor.mu.bias.add_(1.0)  # an update in place: the moments follow it
        th.testing.assert_close(moments(states)[0], policy.policy_moments(states)[0], rtol=0, atol=0)


def test_the_terminal_value_reads_the_layers_alone_with_the_same_numbers():
    policy = small_policy()
    value = policy.value_fn
    assert isinstance(value, CriticValue)
    states = th.randn(16, 3, generator=th.Generator().manual_seed(1)) * 3
    with th.no_grad():
        th.testing.assert_close(value(states), policy.value(states), rtol=0, atol=0)
        th.testing.assert_close(value(states.view(4, 4, 3)), policy.value(states).view(4, 4), rtol=0, atol=0)
    assert not any(key.startswith("value_fn") for key in policy.state_dict())
    with th.no_grad():
        policy.critic.qf1[0].bias.add_(1.0)  # updates in place, of a critic and of the actor: followed
        policy.actor.mu.weight.mul_(2.0)
        th.testing.assert_close(value(states), policy.value(states), rtol=0, atol=0)
    sde = small_policy(use_sde=True)
    assert sde.value_fn == sde.value
    with pytest.raises(ValueError, match="CriticValue"):
        CriticValue(sde.actor, sde.critic)


def test_under_gsde_the_prior_reads_the_actors_own_distribution():
    space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    policy = CHIPolicy(space, spaces.Box(-1.0, 1.0, (2,), np.float32), lambda _: 1e-3, use_sde=True)
    assert policy.prior_policy == policy.policy_moments
    with pytest.raises(ValueError, match="gSDE"):
        ActorMoments(policy.actor)


def test_a_later_process_loads_the_compiled_prior_from_disk(monkeypatch, tmp_path):
    from torch._dynamo.utils import counters

    from aif_core.precompiled import PRECOMPILED_DIR

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path))
    th._dynamo.reset()
    space = spaces.Box(-1.0, 1.0, (3,), np.float32)

    def policy() -> CHIPolicy:
        th.manual_seed(0)
        return CHIPolicy(
            space, spaces.Box(-1.0, 1.0, (2,), np.float32), lambda _: 1e-3, net_arch=[8], ensemble_size=2,
            model_net_arch=[8], horizon=3, compile_rollout=True,
        )  # fmt: skip

    states = th.randn(4, 3, generator=th.Generator().manual_seed(1))
    first = policy()
    eager = amortised_prior(first.ensemble, first.policy_moments, states, 3)
    for got, expected in zip(first.amortised_prior(states), eager, strict=True):
        th.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
    assert len(list((tmp_path / PRECOMPILED_DIR).glob("amortised_prior-*.bin"))) == 1

    th._dynamo.reset()  # a new process: nothing traced in memory
    graphs = counters["stats"]["unique_graphs"]
    later = policy()
    for got, expected in zip(later.amortised_prior(states), eager, strict=True):
        th.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
    assert later.compiled_rollout.precompiled_loads == 1
    assert counters["stats"]["unique_graphs"] == graphs
