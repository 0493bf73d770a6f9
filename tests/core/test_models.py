"""Ensemble, reward model, training and particle rollouts against hand computations."""

import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.nn import functional as F

from aif_core import (
    CompiledRollout,
    GaussianEnsemble,
    Objective,
    RewardModel,
    fit_ensemble,
    fit_reward,
    imagine_step,
    information_gain,
    score_sequences,
)
from aif_core import cpu_blocks as blocks_module
from aif_core.cpu_blocks import CPU_BLOCK_FLOATS, row_blocks, step_block_rows
from aif_core.training import gaussian_nll, reward_loss, split_holdout


def test_batched_members_equal_a_loop_over_members():
    th.manual_seed(0)
    model = GaussianEnsemble(3, 2, ensemble_size=4, hidden_sizes=(8, 8))
    states, actions = th.randn(5, 3), th.randn(5, 2)
    mean, logvar = model(states, actions)
    assert mean.shape == logvar.shape == (4, 5, 3)
    x = model.input_normalizer(th.cat([states, actions], -1))
    for i in range(4):
        h = x
        for layer in model.hidden:
            h = F.silu(h @ layer.weight[i] + layer.bias[i])
        out = h @ model.head.weight[i] + model.head.bias[i]
        th.testing.assert_close(mean[i], out[:, :3])
    assert (logvar <= model.max_logvar).all() and (logvar >= model.min_logvar).all()


@settings(max_examples=40, deadline=None)
@given(
    scale=st.floats(0.1, 30.0),
    max_logvar=st.floats(-3.0, 3.0),
    width=st.floats(0.5, 20.0),
    seed=st.integers(0, 1000),
)
def test_mean_variance_is_the_exponential_of_the_soft_clamped_log_variance(scale, max_logvar, width, seed):
    # Raw log-variances from far below the lower bound to far above the upper one.
    th.manual_seed(seed)
    model = GaussianEnsemble(3, 2, ensemble_size=4, hidden_sizes=(8,))
    with th.no_grad():
        model.max_logvar.uniform_(max_logvar - 0.5, max_logvar + 0.5)
        model.min_logvar.copy_(model.max_logvar - width)
    features = scale * th.randn(4, 50, 8)
    mean, logvar = model.moments(features)
    mean_v, var = model.mean_variance(features)
    assert th.equal(mean_v, mean)
    th.testing.assert_close(var, logvar.exp(), rtol=2e-5, atol=0)
    low, high = model.min_logvar.exp(), model.min_logvar.exp() + model.max_logvar.exp()
    assert (var >= low).all() and (var <= high * (1 + 1e-6)).all()


def test_sampled_next_states_follow_the_mixture():
    th.manual_seed(0)
    model = GaussianEnsemble(1, 1, ensemble_size=2, hidden_sizes=(4,))
    model.delta_normalizer.mean.fill_(0.5)
    model.delta_normalizer.std.fill_(2.0)
    n = 200_000
    states = th.zeros(n, 1)
    mean = th.tensor([-1.0, 1.0]).view(2, 1, 1).expand(2, n, 1)
    logvar = th.log(th.tensor([0.25, 1.0])).view(2, 1, 1).expand(2, n, 1)
    x = model.sample_next_state(states, mean, logvar, th.Generator().manual_seed(0))
    # In raw units the members are N(0.5 - 2, 1) and N(0.5 + 2, 4): mixture mean 0.5, var 0.5*(1+4) + 4.
    assert x.mean().item() == pytest.approx(0.5, abs=0.02)
    assert x.var().item() == pytest.approx(6.5, rel=0.02)


def test_fit_ensemble_learns_a_linear_system_and_members_differ(linear_data):
    th.manual_seed(0)
    states, actions, next_states = linear_data()
    model = GaussianEnsemble(3, 2, ensemble_size=3, hidden_sizes=(32, 32))
    before = gaussian_nll(*model(states, actions), model.delta_normalizer(next_states - states))
    fit = fit_ensemble(model, states, actions, next_states, n_epochs=60, batch_size=64)
    mean, var = model.next_state_moments(states, actions)
    assert fit.holdout_loss is None and fit.n_train == 600
    assert (mean - next_states).abs().mean() < 0.02
    assert fit.train_loss < before.mean().item() - 1.0
    assert not th.allclose(mean[0], mean[1])  # bootstraps and initialisations differ per member


def test_holdout_keeps_each_members_best_epoch(linear_data):
    th.manual_seed(0)
    states, actions, next_states = linear_data(300)
    model = GaussianEnsemble(3, 2, ensemble_size=2, hidden_sizes=(16,))
    fit = fit_ensemble(model, states, actions, next_states, n_epochs=5, holdout_ratio=0.2)
    assert fit.n_train == 240 and fit.holdout_loss is not None
    assert th.isfinite(th.tensor(fit.holdout_loss))


def test_cold_start_reinitialises_and_warm_start_keeps_weights(linear_data):
    th.manual_seed(0)
    states, actions, next_states = linear_data(200)
    model = GaussianEnsemble(3, 2, ensemble_size=2, hidden_sizes=(16,))
    fit_ensemble(model, states, actions, next_states, n_epochs=20)
    trained = model.head.weight.detach().clone()
    fit_ensemble(model, states, actions, next_states, n_epochs=0, cold_start=False)
    assert th.equal(model.head.weight, trained)
    fit_ensemble(model, states, actions, next_states, n_epochs=0, cold_start=True)
    assert not th.equal(model.head.weight, trained)


def test_fit_reward_on_aligned_pairs(linear_data):
    th.manual_seed(0)
    states, actions, _ = linear_data()
    rewards = states[:, 0] * actions[:, 1]
    model = RewardModel(3, 2, hidden_sizes=(64, 64))
    fit = fit_reward(model, states, actions, rewards, n_epochs=80, batch_size=64)
    assert fit.train_loss < 0.01
    assert (model(states, actions) - rewards).abs().mean() < 0.1


def test_fits_build_their_optimizer_with_the_given_factory(linear_data):
    th.manual_seed(0)
    states, actions, _ = linear_data(40)
    rewards = states[:, 0] - actions[:, 1]
    model = RewardModel(3, 2, hidden_sizes=(8,))
    # Hand computation: one full-batch gradient step of plain SGD from the same weights and normalisers.
    expected = RewardModel(3, 2, hidden_sizes=(8,))
    expected.load_state_dict(model.state_dict())
    expected.fit_normalizers(states, actions, rewards)
    reward_loss(expected, states, actions, rewards).backward()
    with th.no_grad():
        for param in expected.parameters():
            param -= 0.1 * param.grad
    built: list[float] = []

    def sgd(params, lr):
        built.append(lr)
        return th.optim.SGD(params, lr=lr)

    fit = dict(n_epochs=1, batch_size=40, learning_rate=0.1, cold_start=False, make_optimizer=sgd)
    fit_reward(model, states, actions, rewards, **fit)
    assert built == [0.1]
    for key, value in expected.state_dict().items():
        th.testing.assert_close(model.state_dict()[key], value)
    with pytest.raises(ValueError, match="give the weight decay to the optimizer it builds"):
        fit_ensemble(GaussianEnsemble(3, 2, 2, (8,)), states, actions, states, weight_decay=1e-4, **fit)


def test_a_sparse_reward_held_out_keeps_a_finite_held_out_error():
    # One rewarded row of 40, held out: the training targets are all 0. The normaliser still sees the
    # reward's scale, so the held-out error stays of order 1 instead of (1 / 1e-6)^2 / 20.
    states, actions = th.randn(40, 3), th.rand(40, 2)
    rewards = th.zeros(40)
    rewards[7] = 1.0

    def holds_out_row_7(seed: int) -> bool:
        th.manual_seed(seed)  # fit_reward's first random draw is this split (no cold start)
        return 7 in split_holdout(40, 0.5, th.device("cpu"))[1].tolist()

    model = RewardModel(3, 2, (8,))
    th.manual_seed(next(s for s in range(100) if holds_out_row_7(s)))
    fit = fit_reward(model, states, actions, rewards, n_epochs=5, holdout_ratio=0.5, cold_start=False)
    assert fit.holdout_mse < 100
    th.testing.assert_close(model.reward_normalizer.std, rewards.std().view(1))


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_fitting_non_finite_data_raises(linear_data, bad):
    states, actions, next_states = linear_data(50)
    states[3, 1] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        fit_ensemble(GaussianEnsemble(3, 2, 2, (8,)), states, actions, next_states, n_epochs=1)
    with pytest.raises(ValueError, match="NaN or inf"):
        fit_reward(RewardModel(3, 2, (8,)), states, actions, states[:, 0], n_epochs=1)


def constant_drift_ensemble(drift: th.Tensor, n_members: int = 3) -> GaussianEnsemble:
    """An ensemble whose every member predicts s + drift with (almost) no noise."""
    model = GaussianEnsemble(drift.numel(), 1, n_members, hidden_sizes=(4,))
    with th.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
        model.head.bias[..., drift.numel() :] = -30.0  # log-variance at its lower bound
        model.min_logvar.fill_(-30.0)
        model.delta_normalizer.mean.copy_(drift)
    return model


def test_rollout_scores_a_known_trajectory():
    # s_tau = s_0 + tau * c; the reward of step tau is scored on (s_tau, a_tau): sum_tau (s_tau[0] + a_tau).
    drift = th.tensor([0.5, -1.0])
    model = constant_drift_ensemble(drift)

    def reward_fn(s, a, s_next):
        return s[:, 0] + a[:, 0]

    states = th.tensor([[1.0, 0.0], [-2.0, 3.0]])
    actions = th.rand(2, 4, 3, 1) * 2 - 1
    scores = score_sequences(model, reward_fn, Objective("reward"), states, actions, n_particles=3)
    tau = th.arange(3.0)
    expected = (states[:, None, 0:1] + 0.5 * tau).sum(-1) + actions[..., 0].sum(-1)
    # The score is float64: the extrinsic sum is, so that extreme rewards cannot overflow it.
    th.testing.assert_close(scores.score, expected.double(), atol=1e-4, rtol=0)
    th.testing.assert_close(scores.epistemic, th.zeros(2, 4))


def test_every_member_is_evaluated_on_the_same_particle_state():
    th.manual_seed(0)
    model = GaussianEnsemble(2, 1, ensemble_size=4, hidden_sizes=(8,))
    states, actions = th.randn(6, 2), th.rand(6, 1)
    objective = Objective("info")
    _, _, epistemic = imagine_step(model, lambda s, a, n: s[:, 0], objective, states, actions)
    th.testing.assert_close(epistemic, information_gain(*model(states, actions)))


def test_rollout_rejects_mismatched_states():
    model = GaussianEnsemble(2, 1, ensemble_size=2, hidden_sizes=(4,))
    with pytest.raises(ValueError, match="states must have shape"):
        score_sequences(model, RewardModel(2, 1, (4,)), Objective(), th.zeros(3, 2), th.zeros(2, 5, 4, 1))


def test_reward_model_learns_offset_rewards_as_well_as_centred_ones(linear_data):
    # Point-mass-like rewards: far from zero with a small spread. Target normalisation makes the fit
    # as accurate, relative to the spread, as for centred rewards.
    th.manual_seed(0)
    states, actions, _ = linear_data()
    centred = 0.08 * th.tanh(states[:, 0])
    errors = []
    for offset in (0.0, -1.2):
        model = RewardModel(3, 2, hidden_sizes=(32, 32))
        fit_reward(model, states, actions, centred + offset, n_epochs=20, batch_size=64)
        errors.append((model(states, actions) - centred - offset).abs().mean().item())
    assert errors[1] < 0.01 and errors[1] < 2 * errors[0] + 1e-3


@pytest.mark.parametrize("n_rows", [60_000, 60_001])  # divisible by E, and not
def test_one_member_sampling_draws_from_the_same_mixture(n_rows):
    th.manual_seed(0)
    model = GaussianEnsemble(2, 1, ensemble_size=3, hidden_sizes=(8,))
    with th.no_grad():
        model.head.bias.normal_(0.0, 1.0)  # members that disagree clearly
    states = th.tensor([[0.3, -0.2]]).expand(n_rows, 2).contiguous()
    actions = th.full((n_rows, 1), 0.5)
    gen = th.Generator().manual_seed(1)
    all_members = model.sample_next_state(states, *model(states, actions), gen)
    one_member = model.sample_one_member(states, actions, gen)
    assert th.isfinite(one_member).all()
    th.testing.assert_close(one_member.mean(0), all_members.mean(0), atol=0.03, rtol=0)
    th.testing.assert_close(one_member.std(0), all_members.std(0), atol=0.03, rtol=0.03)


def test_reward_objective_rollout_uses_one_member_and_stays_differentiable():
    th.manual_seed(0)
    model = GaussianEnsemble(2, 1, ensemble_size=4, hidden_sizes=(8,))
    states = th.randn(7, 2)
    actions = (th.rand(7, 1) * 2 - 1).requires_grad_()
    next_states, ext, epi = imagine_step(model, lambda s, a, n: n[:, 0], Objective("reward"), states, actions)
    assert next_states.shape == (7, 2) and th.equal(epi, th.zeros(7))
    ext.sum().backward()
    assert actions.grad is not None and th.isfinite(actions.grad).all()


def test_row_blocks_partition_the_rows():
    for n_rows in (1, 7, 700):
        for size in (1, 131, 1000):
            blocks = row_blocks(n_rows, size)
            assert [i for b in blocks for i in range(n_rows)[b]] == list(range(n_rows))
            assert all(b.stop - b.start <= size for b in blocks) and len(blocks) == -(-n_rows // size)
    assert row_blocks(700, None) == [slice(0, 700)]


def test_steps_are_blocked_only_while_compiling_on_cpu(monkeypatch, threads):
    ensemble = GaussianEnsemble(17, 6, ensemble_size=5, hidden_sizes=(400, 400))
    threads(1)
    assert step_block_rows(ensemble, th.device("cpu")) is None  # eager: one block
    monkeypatch.setattr(th.compiler, "is_compiling", lambda: True)
    assert CPU_BLOCK_FLOATS == 2**18
    assert step_block_rows(ensemble, th.device("cpu")) == 131  # 2^18 / (5 x 400)
    assert step_block_rows(ensemble, th.device("meta")) is None  # not a CPU: one batch
    # Each thread's share of a block within the floats: 2 threads, twice the rows; 3 threads, whose split
    # (k = 3) rounds them down to a multiple of 3.
    for n_threads, rows in ((2, 262), (3, 393), (4, 524)):
        threads(n_threads)
        with ensemble.thread_balanced(th.device("cpu")):
            assert step_block_rows(ensemble, th.device("cpu")) == rows
    # 4 members (elites) on 3 threads: k = 3 as well; 2^18 x 3 / (4 x 400) = 491.52 rows.
    ensemble = GaussianEnsemble(17, 6, ensemble_size=5, hidden_sizes=(400, 400), n_elites=4)
    threads(3)
    with ensemble.thread_balanced(th.device("cpu")):
        assert ensemble.row_split == 3 and step_block_rows(ensemble, th.device("cpu")) == 489


@pytest.mark.usefixtures("fresh_compiles")
@pytest.mark.parametrize("propagation", ["mean", "ts"])
def test_compiled_scores_in_row_blocks_equal_the_eager_scores(monkeypatch, threads, propagation):
    threads(1)  # the blocks' rows follow the threads (tests/core/test_thread_balanced.py)
    th.manual_seed(0)
    ensemble = GaussianEnsemble(3, 2, ensemble_size=4, hidden_sizes=(16, 16))
    reward = RewardModel(3, 2, hidden_sizes=(16,), next_state=True)
    ensemble.fit_normalizers(th.randn(50, 3) * 3 + 1, th.rand(50, 2), th.randn(50, 3) * 2)
    objective = Objective("feef", preferred_reward=None, ig_variance_floor=0.3)
    states, actions = th.randn(2, 3), th.rand(2, 5, 2, 2) * 2 - 1
    # 3 rows per block: 7 blocks of the 20 particles per member, 4 of the 10 probe rows.
    monkeypatch.setattr(blocks_module, "CPU_BLOCK_FLOATS", 3 * ensemble.n_members * ensemble.widest_layer)
    sizes = []
    traced = blocks_module.step_block_rows
    monkeypatch.setattr(
        blocks_module, "step_block_rows", lambda *args: sizes.append(traced(*args)) or sizes[-1]
    )
    scores = []
    for rollout in (None, CompiledRollout()):
        with th.no_grad():
            generator = th.Generator().manual_seed(1)
            scores.append(score_sequences(ensemble, reward, objective, states, actions, 8, generator,
                                          propagation, rollout=rollout))  # fmt: skip
    assert None in sizes and 3 in sizes  # the eager rollout ran one block, the compiled one blocks of 3
    for name in ("score", "extrinsic", "epistemic"):
        th.testing.assert_close(getattr(scores[1], name), getattr(scores[0], name), rtol=1e-5, atol=1e-5)
    assert scores[0].epistemic.abs().min() > 0


class _Dispatched(th.utils._python_dispatch.TorchDispatchMode):
    """Records the aten operators dispatched inside it."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops.append(func.overloadpacket.__name__)
        return func(*args, **(kwargs or {}))


@pytest.mark.parametrize("n_elites", [None, 2])
def test_eager_layers_take_views_of_their_members_only_where_some_predict(n_elites):
    """An eager plan is bound by the operators it dispatches: a prediction of every member must not slice the
    weights, the biases or the log-variance bounds (one alias or slice per layer call before), while elites
    take views of the first E' members."""
    ensemble = GaussianEnsemble(3, 2, ensemble_size=4, hidden_sizes=(8, 8), n_elites=n_elites)
    states, actions = th.randn(6, 3), th.rand(6, 2)
    with th.no_grad(), _Dispatched() as dispatched:
        mean, variance = ensemble.mean_variance(ensemble.features(states, actions))
    assert mean.shape == variance.shape == (ensemble.n_members, 6, 3)
    views = [op for op in dispatched.ops if op in ("slice", "alias")]
    if n_elites is None:
        assert views == []
    else:  # 3 layers' weights and biases, and the two bounds
        assert len(views) == 8
