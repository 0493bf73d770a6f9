"""Members' rows split into batches of a multiple of the thread count
(:meth:`aif_core.GaussianEnsemble.thread_balanced`): the same values and gradients, the split where it
applies, and the rollout's blocks split too."""

from __future__ import annotations

import contextlib
import math

import pytest
import torch as th

from aif_core import CompiledRollout, GaussianEnsemble, Objective, RewardModel, score_sequences
from aif_core import cpu_blocks as blocks_module
from aif_core.cpu_blocks import cpu_block_rows
from aif_core.ensemble import MAX_SPLIT, balanced_split


def _ensemble(n_members: int = 5) -> GaussianEnsemble:
    th.manual_seed(0)
    ensemble = GaussianEnsemble(3, 2, ensemble_size=n_members + 1, hidden_sizes=(16, 16), n_elites=n_members)
    ensemble.fit_normalizers(th.randn(50, 3) * 3 + 1, th.rand(50, 2), th.randn(50, 3) * 2)
    return ensemble


@pytest.mark.parametrize(
    ("n_members", "n_threads", "device", "split"),
    [(5, 1, "cpu", 1), (5, 2, "cpu", 2), (5, 4, "cpu", 4), (4, 2, "cpu", 1), (4, 6, "cpu", 3),
     (5, 16, "cpu", 3), (5, 64, "cpu", 8), (5, 2, "cuda", 1)],
)  # fmt: skip
def test_the_split_makes_the_batches_a_multiple_of_the_threads(threads, n_members, n_threads, device, split):
    ensemble = _ensemble(n_members)
    threads(n_threads)
    layers = [*ensemble.hidden, ensemble.head]
    with ensemble.thread_balanced(th.device(device)):
        assert ensemble.row_split == split
        assert ensemble.balanced_threads == (n_threads if device == "cpu" else 1)
        for layer in layers:
            if split == 1:
                assert layer.split is None
            else:
                for repeated, param in zip(layer.split, (layer.weight, layer.bias), strict=True):
                    assert repeated.shape == (n_members * split, *param.shape[1:])
                    # Batch e k + j is member e (the elites only, the last member never predicts).
                    th.testing.assert_close(repeated[::split], param[:n_members], rtol=0, atol=0)
                    th.testing.assert_close(repeated[split - 1 :: split], param[:n_members], rtol=0, atol=0)
    assert ensemble.row_split == ensemble.balanced_threads == 1
    assert all(layer.split is None for layer in layers)


def test_the_split_is_the_most_even_one_within_the_cap():
    for n_members in range(1, 10):
        for n_threads in range(1, 70):
            k = balanced_split(n_members, n_threads)
            # The busiest thread's batches, times the threads, over all batches: 1 when the threads share
            # them evenly; no k within the cap does better, and no smaller k does as well.
            waste = [
                n_threads * -(-n_members * j // n_threads) / (n_members * j) for j in range(1, MAX_SPLIT + 1)
            ]
            assert waste[k - 1] == min(waste) and min(waste) not in waste[: k - 1]
            if n_threads // math.gcd(n_members, n_threads) <= MAX_SPLIT:  # a perfect split within the cap
                assert k == n_threads // math.gcd(n_members, n_threads) and waste[k - 1] == 1


def test_split_layers_compute_the_same_values_and_gradients(threads):
    ensemble = _ensemble()
    threads(2)
    states, actions = th.randn(6, 3), th.rand(6, 2)
    member_states = th.randn(5, 8, 3)  # one batch per member, as a member-fixed rollout evaluates them
    member_actions = th.rand(5, 8, 2)
    outputs = []
    for balanced in (False, True):
        ensemble.zero_grad()
        with ensemble.thread_balanced(th.device("cpu")) if balanced else contextlib.nullcontext():
            mean, logvar = ensemble(states, actions)
            member_mean = ensemble.head_mean(ensemble.features(member_states, member_actions))
            features = ensemble.features(member_states[:, :7], member_actions[:, :7])  # 7 rows: not split
            variance = ensemble.mean_variance(features)[1]
            (mean.sum() + logvar.sum() + member_mean.sum() + variance.sum()).backward()
        grads = [p.grad.clone() for p in (ensemble.hidden[0].weight, ensemble.head.weight)]
        outputs.append([mean, logvar, member_mean, variance, *grads])
    for plain, split in zip(*outputs, strict=True):
        th.testing.assert_close(split, plain, rtol=1e-5, atol=1e-6)
    assert outputs[0][-1].abs().sum() > 0  # the gradients are not trivially equal zeros


def test_the_ensemble_multiplies_with_split_weights_where_the_rows_divide(threads):
    ensemble = _ensemble()
    threads(2)
    x, a = th.randn(5, 4, 3), th.rand(5, 4, 2)
    with th.no_grad(), ensemble.thread_balanced(th.device("cpu")):
        plain = [ensemble.features(x[:, :3], a[:, :3]), ensemble.features(x[:4], a[:4])]
        last = ensemble.hidden[-1]
        # Split weights of zeros show which path ran: the last layer's bias alone where the split is used.
        last.split = (th.zeros_like(last.split[0]), last.split[1])
        th.testing.assert_close(ensemble.features(x, a), ensemble.activation(last.bias[:5]).expand(5, 4, 16))
        # 3 rows (k = 2 does not divide them) and 4 members (not every predicting one) run unsplit.
        th.testing.assert_close(ensemble.features(x[:, :3], a[:, :3]), plain[0], rtol=0, atol=0)
        th.testing.assert_close(ensemble.features(x[:4], a[:4]), plain[1], rtol=0, atol=0)


def test_the_hidden_activations_run_on_the_split_batches(threads):
    ensemble = _ensemble()
    threads(2)
    shapes = []
    ensemble.activation.register_forward_hook(lambda module, inputs, output: shapes.append(output.shape))
    with th.no_grad(), ensemble.thread_balanced(th.device("cpu")):
        features = ensemble.features(th.randn(5, 8, 3), th.rand(5, 8, 2))
        assert shapes == [(10, 4, 16)] * 2 and features.shape == (5, 8, 16)  # the members' layout again
        shapes.clear()
        ensemble.features(th.randn(6, 3), th.rand(6, 2))  # shared inputs: every member on the same 6 rows
        assert shapes == [(10, 3, 16)] * 2
        shapes.clear()
        ensemble.features(th.randn(5, 7, 3), th.rand(5, 7, 2))
        assert shapes == [(5, 7, 16)] * 2


def test_the_split_is_undone_when_the_block_raises(threads):
    ensemble = _ensemble()
    threads(2)
    with pytest.raises(RuntimeError, match="inside"), ensemble.thread_balanced(th.device("cpu")):
        raise RuntimeError("inside")
    assert ensemble.row_split == ensemble.balanced_threads == 1 and ensemble.head.split is None


@pytest.mark.usefixtures("fresh_compiles")
@pytest.mark.parametrize("compiled", [False, True])
def test_scores_on_two_threads_equal_the_one_thread_scores(threads, monkeypatch, compiled):
    ensemble = _ensemble()
    reward = RewardModel(3, 2, hidden_sizes=(16,), next_state=True)
    objective = Objective("feef", preferred_reward=None, ig_variance_floor=0.3)
    states, actions = th.randn(2, 3), th.rand(2, 5, 2, 2) * 2 - 1
    # Blocks of 3 rows per member on 1 thread; on 2, twice the floats and a multiple of k = 2: 6 rows, 4
    # blocks of the 20 particles per member (the last of 2 rows), 2 of the 10 probe rows (the last of 4).
    monkeypatch.setattr(blocks_module, "CPU_BLOCK_FLOATS", 3 * ensemble.n_members * ensemble.widest_layer)
    seen = []  # (rows per block, the ensemble's split) of every traced step
    traced = blocks_module.step_block_rows

    def step_block_rows(ensemble, device):
        seen.append((traced(ensemble, device), ensemble.row_split))
        return seen[-1][0]

    monkeypatch.setattr(blocks_module, "step_block_rows", step_block_rows)
    scores = []
    for n_threads in (1, 2):
        threads(n_threads)
        rollout = CompiledRollout() if compiled else None
        with th.no_grad():
            generator = th.Generator().manual_seed(1)
            scores.append(score_sequences(ensemble, reward, objective, states, actions, 10, generator, "ts",
                                          rollout=rollout))  # fmt: skip
        if compiled:
            assert rollout.fallback_reason is None
    assert ((3, 1) if compiled else (None, 1)) in seen and ((6, 2) if compiled else (None, 2)) in seen
    for name in ("score", "extrinsic", "epistemic"):
        th.testing.assert_close(getattr(scores[1], name), getattr(scores[0], name), rtol=1e-5, atol=1e-5)
    assert scores[0].epistemic.abs().min() > 0


@pytest.mark.usefixtures("fresh_compiles")
@pytest.mark.parametrize("n_threads", [1, 2])  # 1: no split, and the block's restore must not change that
def test_a_compiled_rollout_does_not_recompile_for_each_plans_split_weights(threads, n_threads):
    ensemble = _ensemble()
    reward = RewardModel(3, 2, hidden_sizes=(16,), next_state=True)
    threads(n_threads)
    rollout = CompiledRollout()
    states, actions = th.randn(1, 3), th.rand(1, 6, 3, 2) * 2 - 1
    from torch._dynamo.utils import counters

    counters.clear()
    with th.no_grad():
        for _ in range(3):  # every call repeats the weights afresh (new tensors of the same shapes)
            score_sequences(ensemble, reward, Objective("feef", preferred_reward=None), states, actions, 10,
                            None, "mean", rollout=rollout)  # fmt: skip
    assert rollout.fallback_reason is None
    # One graph, traced here or loaded from an earlier run's file (aif_core.precompiled), for all three.
    assert counters["stats"]["unique_graphs"] + rollout.precompiled_loads == 1
    assert cpu_block_rows(ensemble) == cpu_block_rows(_ensemble())  # the ensemble's split is undone
