"""Whole compiled graphs on disk (:mod:`aif_core.precompiled`): a later process loads them instead of tracing,
they follow the weights, and whatever a file cannot stand for takes the plain compiled path."""

from __future__ import annotations

import pytest
import torch as th
from torch._dynamo.utils import counters

from aif_core import (
    CompiledRollout,
    GaussianEnsemble,
    Objective,
    RewardModel,
    member_fixed_rollout,
    precompiled,
)
from aif_core.precompiled import PRECOMPILED_DIR, Undescribable, describe


def small_models(seed: int = 0, **ensemble_kwargs) -> tuple[GaussianEnsemble, RewardModel]:
    th.manual_seed(seed)
    ensemble = GaussianEnsemble(3, 2, ensemble_size=2, hidden_sizes=(8,), **ensemble_kwargs)
    reward = RewardModel(3, 2, hidden_sizes=(8,), next_state=True)
    return ensemble, reward


def rollout_args(ensemble, reward, reward_fn=None) -> tuple:
    """member_fixed_rollout's arguments: 2 states, 4 candidates of 3 steps, 2 particles, mean propagation."""
    objective = Objective("feef", preferred_reward=None, ig_variance_floor=0.3)
    states = th.randn(2, 3, generator=th.Generator().manual_seed(1))
    actions = th.rand(2, 4, 3, 2, generator=th.Generator().manual_seed(2)) * 2 - 1
    return (ensemble, reward_fn or reward, objective, states, actions, 2, None, False, 1.0, None)


def scores(rollout, args) -> th.Tensor:
    th.manual_seed(5)  # the probe members come from torch's global generator, as in SB3's plans
    with th.no_grad():
        return (rollout or member_fixed_rollout)(*args).score


@pytest.fixture
def cache_dir(monkeypatch, tmp_path):
    """A cache folder of the test's own and dynamo's in-memory graphs emptied, as in a fresh process."""
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path))
    th._dynamo.reset()
    return tmp_path / PRECOMPILED_DIR


def test_describe_tells_apart_what_a_file_keeps_no_guard_for():
    ensemble, reward = small_models()
    same_shapes, _ = small_models(seed=1)
    assert describe(ensemble) == describe(same_shapes)  # the weights are the graph's inputs, not its key
    assert describe(ensemble) != describe(reward)
    wider = GaussianEnsemble(3, 2, ensemble_size=2, hidden_sizes=(16,))
    assert describe(ensemble) != describe(wider)
    other_activation = small_models()[0]
    other_activation.activation = th.nn.ReLU()  # a class: the file keeps no guard on it
    assert describe(other_activation) != describe(ensemble)
    sine, cosine = small_models()[0], small_models()[0]
    sine.transform, cosine.transform = th.sin, th.cos  # a function held: an identity guard, dropped
    assert describe(sine) != describe(cosine)
    assert describe(th.zeros(2, 3)) != describe(th.zeros(3, 2))
    assert describe(th.zeros(2, 3)) != describe(th.zeros(2, 3, dtype=th.float64))
    assert describe(th.zeros(2, 3)) != describe(th.zeros(3, 2).T)  # same shape, other strides
    assert describe(1.0) != describe(0.99) and describe(1) != describe(1.0)

    offset = 2.0
    for undescribable in (lambda s, a, n: s.sum(-1), lambda s, a, n: s.sum(-1) + offset, th.Generator()):
        with pytest.raises(Undescribable):
            describe(undescribable)
    hooked = small_models()[1]
    hooked.register_forward_hook(lambda module, inputs, output: output * 2)
    with pytest.raises(Undescribable, match="hooks"):
        describe(hooked)


def test_a_later_process_loads_the_graph_instead_of_tracing_it_and_it_follows_the_weights(cache_dir):
    ensemble, reward = small_models()
    args = rollout_args(ensemble, reward)
    first = CompiledRollout()
    th.testing.assert_close(scores(first, args), scores(None, args), rtol=1e-5, atol=1e-5)
    files = list(cache_dir.glob("member_fixed_rollout-*.bin"))
    assert len(files) == 1 and first.precompiled_loads == 0 and first.compile_seconds > 0

    th._dynamo.reset()  # what a new process has: no traced code in memory
    graphs = counters["stats"]["unique_graphs"]
    later = CompiledRollout()
    th.testing.assert_close(scores(later, args), scores(None, args), rtol=1e-5, atol=1e-5)
    assert later.precompiled_loads == 1
    assert counters["stats"]["unique_graphs"] == graphs  # nothing was traced
    with th.no_grad():  # a refit changes the weights in place: the loaded graph reads them at each call
        for parameter in [*ensemble.parameters(), *reward.parameters()]:
            parameter.mul_(1.5)
    th.testing.assert_close(scores(later, args), scores(None, args), rtol=1e-5, atol=1e-5)

    # Other sizes are another file; a file written by an unreadable torch is compiled again.
    wider = GaussianEnsemble(3, 2, ensemble_size=2, hidden_sizes=(12,))
    wider_args = rollout_args(wider, reward)
    th.testing.assert_close(scores(later, wider_args), scores(None, wider_args), rtol=1e-5, atol=1e-5)
    assert len(list(cache_dir.glob("member_fixed_rollout-*.bin"))) == 2
    files[0].write_bytes(b"not a graph")
    th._dynamo.reset()
    again = CompiledRollout()
    th.testing.assert_close(scores(again, args), scores(None, args), rtol=1e-5, atol=1e-5)
    assert again.precompiled_loads == 0 and files[0].stat().st_size > len(b"not a graph")


def test_a_graph_of_trained_modules_is_read_back_and_their_gradients_are_kept(cache_dir):
    # A fit leaves each parameter its last gradient; a file whose guards kept them could not be read.
    ensemble, reward = small_models()
    args = rollout_args(ensemble, reward)
    loss = sum(p.square().sum() for p in [*ensemble.parameters(), *reward.parameters()])
    loss.backward()
    grads = {name: p.grad.clone() for name, p in [*ensemble.named_parameters(), *reward.named_parameters()]}
    first = CompiledRollout()
    th.testing.assert_close(scores(first, args), scores(None, args), rtol=1e-5, atol=1e-5)
    assert len(list(cache_dir.glob("member_fixed_rollout-*.bin"))) == 1
    assert not list(cache_dir.glob(".*")) and not list(cache_dir.glob("*.refused"))
    for name, p in [*ensemble.named_parameters(), *reward.named_parameters()]:
        th.testing.assert_close(p.grad, grads[name], rtol=0, atol=0)

    th._dynamo.reset()
    later = CompiledRollout()
    th.testing.assert_close(scores(later, args), scores(None, args), rtol=1e-5, atol=1e-5)
    assert later.precompiled_loads == 1


def test_what_a_file_cannot_stand_for_takes_the_plain_compiled_path(cache_dir):
    ensemble, reward = small_models()
    shift = th.tensor(0.5)

    def reward_fn(s, a, s_next):  # a closure: its captured tensor would be baked into a file
        return -(s_next - shift).square().sum(-1)

    args = rollout_args(ensemble, reward, reward_fn)
    rollout = CompiledRollout()
    th.testing.assert_close(scores(rollout, args), scores(None, args), rtol=1e-5, atol=1e-5)
    assert not cache_dir.exists() or not list(cache_dir.iterdir())
    assert rollout.fallback_reason is None and rollout.compile_seconds > 0  # compiled, by the plain path


def test_caches_turned_off_leave_no_file_and_no_marker(cache_dir):
    # A process that turns inductor's caches off (as the throughput study's cold compile does) compiles
    # by the plain path and leaves nothing that would stop a later process from writing the file.
    ensemble, reward = small_models()
    args = rollout_args(ensemble, reward)
    with th._inductor.config.patch(force_disable_caches=True):
        rollout = CompiledRollout()
        th.testing.assert_close(scores(rollout, args), scores(None, args), rtol=1e-5, atol=1e-5)
    assert not cache_dir.exists() or not list(cache_dir.iterdir())
    assert rollout.fallback_reason is None and rollout.compile_seconds > 0
    th._dynamo.reset()
    later = CompiledRollout()
    th.testing.assert_close(scores(later, args), scores(None, args), rtol=1e-5, atol=1e-5)
    assert len(list(cache_dir.glob("member_fixed_rollout-*.bin"))) == 1


def test_a_bound_method_argument_is_described_once(cache_dir, monkeypatch):
    # A method taken from its object anew at each call (a planner's terminal value) is the same argument:
    # the arguments are described at the first call only, not in the planner's every iteration.
    from aif_core import precompiled

    class Value:
        def value(self, states: th.Tensor) -> th.Tensor:
            return states.sum(-1)

    described = []
    original = precompiled.precompiled_path
    monkeypatch.setattr(precompiled, "precompiled_path", lambda *a: described.append(1) or original(*a))
    ensemble, reward = small_models()
    holder, rollout, base = Value(), CompiledRollout(), rollout_args(ensemble, reward)[:-1]
    for _ in range(3):
        args = (*base, holder.value)
        th.testing.assert_close(scores(rollout, args), scores(None, args), rtol=1e-5, atol=1e-5)
    assert len(described) == 1


def test_code_that_is_not_one_graph_is_marked_and_runs_compiled_by_the_plain_path(cache_dir):
    def split(x: th.Tensor) -> th.Tensor:
        y = x.sin()
        th._dynamo.graph_break()
        return y.cos()

    runner = compiled_function(split)
    x = th.randn(5)
    th.testing.assert_close(runner(x), x.sin().cos())
    refused = list(cache_dir.glob("split-*.refused"))
    assert len(refused) == 1 and "graph" in refused[0].read_text().lower()
    assert not list(cache_dir.glob("split-*.bin"))
    th.testing.assert_close(compiled_function(split)(x), x.sin().cos())  # the marker spares the attempt


def compiled_function(fn):
    """The compiled-call wrapper that :class:`aif_core.CompiledRollout` puts around each of its functions."""
    from aif_core.compiled import _Compiled

    return _Compiled(fn, "test function", "inductor", None, precompiled=True)


def test_the_key_covers_the_code_torch_and_the_machine(cache_dir):
    ensemble, reward = small_models()
    args = rollout_args(ensemble, reward)
    path = precompiled.precompiled_path(member_fixed_rollout, args, {"cpp_wrapper": True})
    assert path.parent == cache_dir and path.name.startswith("member_fixed_rollout-")
    assert path != precompiled.precompiled_path(member_fixed_rollout, args, {"cpp_wrapper": False})
    with th.no_grad():
        assert path != precompiled.precompiled_path(member_fixed_rollout, args, {"cpp_wrapper": True})
    precompiled.environment.cache_clear()
    try:
        original = th.__version__
        th.__version__ = "0.0.0"
        assert path != precompiled.precompiled_path(member_fixed_rollout, args, {"cpp_wrapper": True})
    finally:
        th.__version__ = original
        precompiled.environment.cache_clear()
