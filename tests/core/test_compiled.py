"""The compiled imagined rollout and amortised prior: the eager values, the rollout's random
draws included, and a clean fallback."""

from __future__ import annotations

import copy
import json
import os
import pickle
import platform

import pytest
import torch as th

from aif_core import (
    CompiledRollout,
    GaussianEnsemble,
    Objective,
    RewardModel,
    member_fixed_rollout,
    score_sequences,
)
from aif_core import compiled as compiled_module
from aif_core import cpu_blocks as blocks_module
from aif_core.cpu_blocks import cpu_block_rows
from aif_core.priors import amortised_prior
from aif_core.rollout import member_fixed_steps


@pytest.fixture(scope="module")
def models() -> tuple[GaussianEnsemble, RewardModel]:
    th.manual_seed(0)
    ensemble = GaussianEnsemble(3, 2, ensemble_size=4, hidden_sizes=(16, 16))
    reward = RewardModel(3, 2, hidden_sizes=(16,), next_state=True)
    # Non-trivial normalisers, so that folding them in or out would show.
    ensemble.fit_normalizers(th.randn(50, 3) * 3 + 1, th.rand(50, 2), th.randn(50, 3) * 2)
    reward.fit_normalizers(th.randn(50, 3), th.rand(50, 2), th.randn(50) * 10 + 5, th.randn(50, 3))
    return ensemble, reward


@pytest.mark.parametrize("propagation", ["mean", "ts"])
@pytest.mark.parametrize("seeded", [True, False])
def test_compiled_scores_match_the_eager_scores(models, propagation, seeded):
    ensemble, reward = models
    objective = Objective("feef", preferred_reward=None, ig_variance_floor=0.3)
    states = th.randn(2, 3)
    actions = th.rand(2, 16, 3, 2) * 2 - 1
    rollout = CompiledRollout()
    scores = []
    with th.no_grad():
        for r in (None, rollout):
            # A generator of the caller's, or torch's global one (SB3's plans while learning): the compiled
            # rollout must draw the same probe members and noise from either.
            th.manual_seed(3)
            generator = th.Generator().manual_seed(3) if seeded else None
            scores.append(score_sequences(ensemble, reward, objective, states, actions, 8, generator,
                                          propagation, rollout=r))  # fmt: skip
    assert rollout.fallback_reason is None
    for name in ("score", "extrinsic", "epistemic"):
        eager, compiled = getattr(scores[0], name), getattr(scores[1], name)
        assert compiled.dtype == eager.dtype
        th.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-5)
    assert scores[0].epistemic.abs().max() > 0  # the probe ran: a comparison of zeros would prove nothing


def test_cpu_rollouts_compile_with_the_cpp_wrapper_whole_or_in_chunks_of_steps(models, monkeypatch):
    ensemble, reward = models
    rollout = CompiledRollout()
    seen = []
    monkeypatch.setattr(
        rollout, "_rollout", lambda *args, cpp_wrapper=False: seen.append(("horizon", cpp_wrapper))
    )

    def steps(*args, cpp_wrapper=False):
        seen.append(("steps", cpp_wrapper, args[4].shape[2]))
        return member_fixed_steps(*args)  # eagerly: the end of the rollout needs the chunks' states

    monkeypatch.setattr(rollout, "_steps", steps)
    monkeypatch.setattr(compiled_module, "CHUNK_BLOCKS", 4)  # 2 blocks a step below: 2 steps a chunk
    block = cpu_block_rows(ensemble)  # rows per member of one block
    n = ensemble.n_members  # one particle per member: a candidate's rows per member are 1
    for n_cand, device in ((block, "cpu"), (block + 1, "cpu"), (block, "meta")):
        states, actions = th.zeros(1, 3, device=device), th.zeros(1, n_cand, 6, 2, device=device)
        with th.no_grad():
            rollout(ensemble, reward, Objective("reward"), states, actions, n, None, False, 0.9, None)
    # One block a step: the whole horizon in one graph; several: 3 runs of one 2-step graph; not a CPU:
    # the whole horizon with the Python wrapper.
    assert seen == [("horizon", True)] + [("steps", True, 2)] * 3 + [("horizon", False)]


def test_the_steps_of_a_compiled_run_divide_the_horizon_within_the_blocks(models):
    ensemble, _ = models
    block, n = cpu_block_rows(ensemble), ensemble.n_members
    feef, reward = Objective("feef", preferred_reward=None), Objective("reward")

    def chunk(objective: Objective, n_cand: int, horizon: int) -> int:
        actions = th.empty(1, n_cand, horizon, 2, device="meta")
        return CompiledRollout.chunk_steps(ensemble, objective, actions, n)

    # 3 blocks of particles and 3 of probe rows a step: at most 5 steps (30 blocks).
    assert [chunk(feef, 3 * block, h) for h in (30, 4, 7, 1)] == [5, 4, 1, 1]
    assert chunk(feef, 3 * block - 1, 30) == 5  # a partial block counts as a block
    assert chunk(feef, 6 * block, 30) == 2  # 12 blocks a step
    assert chunk(reward, 3 * block, 30) == 10  # no probe rows
    assert chunk(feef, 20 * block, 30) == 1  # 40 blocks a step: one step at a time


@pytest.mark.usefixtures("fresh_compiles")
def test_chunks_of_compiled_steps_score_as_the_eager_rollout_with_one_graph(models, monkeypatch):
    ensemble, reward = models
    objective = Objective("feef", preferred_reward=None, ig_variance_floor=0.3)
    # One start state and a particle per member (the thesis' form): the particles' first states are a
    # view of it, which must not make the first run a graph of its own.
    states, actions = th.randn(1, 3), th.rand(1, 10, 6, 2) * 2 - 1
    # Blocks of 3 rows per member: 4 of the 10 particles per member, 4 of the 10 probe rows; at most 16
    # blocks a run: 2 steps, 3 runs of the horizon of 6.
    monkeypatch.setattr(blocks_module, "CPU_BLOCK_FLOATS", 3 * ensemble.n_members * ensemble.widest_layer)
    monkeypatch.setattr(compiled_module, "CHUNK_BLOCKS", 16)
    rollout = CompiledRollout()
    assert rollout.chunk_steps(ensemble, objective, actions, 4) == 2
    from torch._dynamo.utils import counters

    counters.clear()
    scores = []
    with th.no_grad():
        for r in (None, rollout, rollout):  # the second compiled plan reuses the graph
            generator = th.Generator().manual_seed(1)
            scores.append(score_sequences(ensemble, reward, objective, states, actions, 4, generator, "ts",
                                          discount=0.9, terminal_value=lambda x: x.sum(-1),
                                          rollout=r))  # fmt: skip
    assert rollout.fallback_reason is None
    assert counters["stats"]["unique_graphs"] == 1
    for compiled in scores[1:]:
        for name in ("score", "extrinsic", "epistemic"):
            th.testing.assert_close(getattr(compiled, name), getattr(scores[0], name), rtol=1e-5, atol=1e-5)
    assert scores[0].epistemic.abs().min() > 0


def _rollout_args(models, states: th.Tensor) -> tuple:
    ensemble, reward = models
    actions = th.rand(2, 6, 3, 2) * 2 - 1
    return ensemble, reward, Objective("reward"), states, actions, 4, None, False, 1.0, None


def _failing_backend(graph, example_inputs):
    raise RuntimeError("no C++ compiler here")


def test_a_compiler_failure_falls_back_to_the_eager_rollout_with_a_warning(models):
    args = _rollout_args(models, th.randn(2, 3))
    rollout = CompiledRollout(backend=_failing_backend)
    warning = pytest.warns(RuntimeWarning, match="planning continues with the eager imagined rollout")
    with th.no_grad(), warning:
        result = rollout(*args)
    assert "no C++ compiler here" in rollout.fallback_reason
    expected = member_fixed_rollout(*args)
    th.testing.assert_close(result.score, expected.score)
    th.testing.assert_close(result.extrinsic, expected.extrinsic)
    with th.no_grad():
        rollout(*args)  # eager from now on: no second warning


def _policy_fn(states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    # A state-dependent pre-squash Gaussian over the 2-d action, wide enough that squashing matters.
    return th.tanh(states[:, :2]) * 2.0, 0.2 + states[:, 1:].abs()


def test_compiled_prior_is_the_eager_prior(models):
    ensemble, _ = models
    states = th.randn(4, 3)
    rollout = CompiledRollout()
    seconds = []
    with th.no_grad():
        eager = amortised_prior(ensemble, _policy_fn, states, 5)
        for _ in range(2):  # compiling, then the cached graph
            compiled = amortised_prior(ensemble, _policy_fn, states, 5, rollout=rollout)
            seconds.append(rollout.compile_seconds)
            for c, e in zip(compiled, eager):
                th.testing.assert_close(c, e, rtol=1e-5, atol=1e-6)
    assert rollout.fallback_reason is None
    assert seconds[0] > 0 and seconds[1] == seconds[0]  # the second call compiled nothing
    assert eager[0].std(1).min() > 0  # the imagined states moved the actor's mean along the horizon


def test_a_compiler_failure_of_the_prior_falls_back_to_the_eager_prior(models):
    ensemble, _ = models
    states = th.randn(2, 3)
    rollout = CompiledRollout(backend=_failing_backend)
    warning = pytest.warns(RuntimeWarning, match="planning continues with the eager amortised prior")
    with th.no_grad(), warning:
        mean, std = rollout.amortised_prior(ensemble, _policy_fn, states, 3)
    assert "no C++ compiler here" in rollout.fallback_reason
    expected = amortised_prior(ensemble, _policy_fn, states, 3)
    th.testing.assert_close(mean, expected[0])
    th.testing.assert_close(std, expected[1])


def test_bad_inputs_raise_the_eager_error_and_keep_the_compiled_path(models):
    rollout = CompiledRollout(backend="aot_eager")
    with th.no_grad(), pytest.raises(RuntimeError):
        rollout(*_rollout_args(models, th.randn(2, 7)))  # 7-d states for a 3-d model
    assert rollout.fallback_reason is None


def test_inductor_caches_go_to_a_lasting_folder_unless_the_user_chose_one(monkeypatch, tmp_path):
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    CompiledRollout(backend="aot_eager")
    assert compiled_module.default_cache_dir() == str(tmp_path / "sb3_aif" / "torchinductor")
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(tmp_path / "sb3_aif" / "torchinductor")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "mine"))
    CompiledRollout(backend="aot_eager")
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(tmp_path / "mine")


@pytest.mark.parametrize(
    ("choice", "propagation", "plans", "compiles"),
    [
        (True, "ts", None, True),
        (False, "ts", 10**6, False),
        ("auto", "ts", None, False),  # the budget is not known yet
        ("auto", "mean", compiled_module.AUTO_COMPILE_PLANS, True),
        ("auto", "mean", compiled_module.AUTO_COMPILE_PLANS - 1, False),
        ("auto", "mixture", 10**6, False),  # no compiled form
    ],
)
def test_which_planners_get_a_compiled_rollout(choice, propagation, plans, compiles):
    rollout = CompiledRollout.for_planning(choice, propagation, plans)
    assert isinstance(rollout, CompiledRollout) if compiles else rollout is None


@pytest.mark.parametrize("choice", ["yes", 1.0, None])
def test_compile_rollout_refuses_other_values(choice):
    with pytest.raises(ValueError, match="compile_rollout must be True, False or 'auto'"):
        CompiledRollout.for_planning(choice, "ts")


def test_a_compiled_rollout_copies_and_pickles_as_a_fresh_one():
    rollout = CompiledRollout(backend="aot_eager", mode=None)
    for clone in (copy.deepcopy(rollout), pickle.loads(pickle.dumps(rollout))):
        assert isinstance(clone, CompiledRollout) and clone is not rollout
        assert (clone.backend, clone.mode, clone.fallback_reason) == ("aot_eager", None, None)


@pytest.mark.usefixtures("fresh_compiles")
def test_compiled_reward_layers_add_the_bias_after_the_product(models):
    """Inductor on CPU rewrites a 2-D mm + bias into addmm, which copies the bias into every output row
    before the product; compiled, the reward model's layers must leave the add to the activation's pass."""
    from torch._inductor.utils import run_and_get_code

    _, reward = models
    rows = th.randn(64, 3), th.rand(64, 2), th.randn(64, 3)
    with th.no_grad():
        compiled, codes = run_and_get_code(th.compile(reward), *rows)
        eager = reward(*rows)
    th.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-5)
    code = "\n".join(codes)
    assert "mm" in code  # the products are in the generated code: the check below looks at the right text
    assert "addmm" not in code


@pytest.fixture
def vec_isa_probe(monkeypatch, tmp_path):
    """Inductor's vector-ISA setting as a fresh process has it (restored after), a cache folder of the
    test's own, and a count of the probes of :func:`torch._inductor.cpu_vec_isa.valid_vec_isa_list`."""
    from torch._inductor import config, cpu_vec_isa

    if platform.machine() != "x86_64" or platform.system() != "Linux":
        pytest.skip("the recorded probe applies to x86-64 Linux only")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path))
    probes = []
    probe = cpu_vec_isa.valid_vec_isa_list

    def counted() -> list:
        probes.append(1)
        return probe()

    monkeypatch.setattr(cpu_vec_isa, "valid_vec_isa_list", counted)
    with config.patch({"cpp.vec_isa_ok": None}):
        yield config, probes, tmp_path / compiled_module.VEC_ISA_RECORD


def test_a_vector_isa_probe_that_passed_is_recorded_and_skipped_by_later_processes(vec_isa_probe):
    config, probes, record = vec_isa_probe
    passed = compiled_module.settle_vec_isa()  # this machine's compiler builds every set, or not
    assert probes == [1] and record.is_file() is passed and (config.cpp.vec_isa_ok is True) is passed
    if not passed:
        pytest.skip("this machine's compiler does not build every vector set its CPU reports")
    config.cpp.vec_isa_ok = None  # a later process: same torch, compiler and CPU
    assert compiled_module.settle_vec_isa() is True
    assert probes == [1] and config.cpp.vec_isa_ok is True  # no second probe


def test_a_stale_or_failed_vector_isa_probe_leaves_inductors_own(vec_isa_probe, monkeypatch):
    from torch._inductor import cpu_vec_isa

    config, probes, record = vec_isa_probe
    record.write_text(json.dumps(dict(torch="0.0", compiler="cc", compiler_mtime=0.0, isas=["avx2"])))
    monkeypatch.setattr(cpu_vec_isa, "valid_vec_isa_list", lambda: probes.append(1) or [])  # a set failed
    assert compiled_module.settle_vec_isa() is False
    assert probes == [1] and config.cpp.vec_isa_ok is None
    assert json.loads(record.read_text())["torch"] == "0.0"  # nothing recorded over it


def test_the_users_vector_isa_choice_stands(vec_isa_probe):
    config, probes, record = vec_isa_probe
    config.cpp.vec_isa_ok = False
    assert compiled_module.settle_vec_isa() is False
    assert probes == [] and not record.exists() and config.cpp.vec_isa_ok is False


def test_the_cache_folder_is_ours_unless_the_user_chose_one(monkeypatch, tmp_path):
    # Importing parts of torch._dynamo sets $TORCHINDUCTOR_CACHE_DIR to inductor's default by itself: that
    # counts as unset, while a folder the user named is kept.
    from torch._inductor.runtime.cache_dir_utils import default_cache_dir as inductor_default

    from aif_core.compiled import default_cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    for before in (None, inductor_default()):
        if before is None:
            monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
        else:
            monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", before)
        CompiledRollout()
        assert (
            os.environ["TORCHINDUCTOR_CACHE_DIR"]
            == default_cache_dir()
            == str(tmp_path / "sb3_aif" / "torchinductor")
        )
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "mine"))
    CompiledRollout()
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(tmp_path / "mine")
