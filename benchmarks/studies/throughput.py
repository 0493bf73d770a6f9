"""Throughput: how close the planner comes to the machine's matmul peak, and what share of an acting step
is planning (``python -m benchmarks.studies.throughput``; later the ``throughput`` suite).

Five measurements in one run, written to ``results/throughput.{json,md}``:

a. peak: dense fp32 ``th.mm`` of 2048 x 2048, best of several, all cores.
b. planner: ``SequencePlanner.plan`` on a Half-Cheetah-sized problem (17-d state, 6-d action, ensemble of
   5 x 3 x 400 SiLU, reward model AIF's default 2 x 200, 700 candidates, top 70, horizon 30, 7 iterations),
   objective FEEF with ``preferred_reward=None`` (Half-Cheetah has no known maximum reward, so the
   extrinsic value is the expected reward) and the default KL information gain, on *untrained* models (the
   cost does not depend on the weights), in two forms: the thesis' (one mixture particle, reward of
   (s, a)) and the package's defaults (one member-mean particle per member, reward of the state reached),
   the latter eager, compiled (``compile_rollout``) and with bfloat16 matmuls (``matmul_dtype``, eager and
   compiled; counted against the fp32 peak as the target is stated, the bfloat16 peak reported beside
   it). Achieved FLOP/s counts the matmuls only (:func:`plan_matmul_flops`); everything else (sampling,
   information gain, top-k, refits) is overhead against that count.
c. decisions: ms per ``policy.plan`` of the cpu profile's agents as the benchmark jobs build them (AIF,
   CEM-MPC and CHI on Half-Cheetah run, AIF on Mountain Car), eager, compiled and with bfloat16 matmuls,
   interleaved; the compile time (first compiled plan minus an eager one) and the plans after which
   compiling pays off. With ``--baseline PATH`` (another checkout, e.g. a git worktree of an earlier
   commit) also that checkout's eager plans of the same agents against this one's, eager and compiled,
   each in a fresh worker process, interleaved plan by plan (:func:`baseline_times`).
   Then where an AIF decision's time goes: the same agents without their epistemic term, and also with a
   reward that costs nothing, interleaved; the differences are the probe with the information gain and
   the reward model (:func:`decision_parts`).
d. acting: AIF on Half-Cheetah run; after one random episode and a first fit, the planning share is the
   summed plan time over the summed wall time of the acting steps (plan, env step, buffer insert),
   fits excluded. On CPU the planner of (b) takes seconds per step, so (c) uses a smaller planner
   (:data:`ACTING_CPU`) unless ``--acting full``.
e. SAC: SB3 SAC's (default) training steps per second on the same env, after its learning starts.

The machine is often shared: the load average before the run is recorded with the numbers.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from aif_core import (
    CompiledRollout,
    GaussianEnsemble,
    Objective,
    RewardModel,
    SequencePlanner,
    check_matmul_dtype,
    score_sequences,
)
from benchmarks.harness.machine import (
    commit_info,
    device_problem,
    machine_info,
)
from benchmarks.harness.runners import REPO
from benchmarks.harness.store import now, write_report
from benchmarks.studies.agent_timing import CheckoutPlans, benchmark_agent, first_plan, plan_seconds
from benchmarks.studies.matmul_floor import floor_seconds, recorded_products
from benchmarks.studies.throughput_report import PEAK_TARGET, markdown

RESULTS = Path(__file__).resolve().parents[1] / "results"


@dataclass(frozen=True)
class PlannerConfig:
    """Sizes of a planning problem."""

    state_dim: int = 17
    action_dim: int = 6
    ensemble_size: int = 5
    hidden: tuple[int, ...] = (400, 400, 400)
    reward_hidden: tuple[int, ...] = (200, 200)
    n_candidates: int = 700
    top_k: int = 70
    horizon: int = 30
    n_iterations: int = 7
    n_particles: int = 1
    propagation: str = "mixture"
    reward_next_state: bool = False
    #: The matmuls' precision (``matmul_dtype``): None (float32) or ``"bfloat16"``.
    matmul_dtype: str | None = None


HALF_CHEETAH = PlannerConfig()
#: HALF_CHEETAH's sizes with the package's defaults: a member-mean particle per member, reward of s'.
HALF_CHEETAH_DEFAULTS = replace(HALF_CHEETAH, propagation="mean", n_particles=5, reward_next_state=True)
#: The acting measurement's planner on CPU: ~40x fewer FLOPs per plan than HALF_CHEETAH.
ACTING_CPU = replace(
    HALF_CHEETAH_DEFAULTS, hidden=(200, 200, 200), n_candidates=200, top_k=20, horizon=15, n_iterations=4
)


def _sync(device: th.device) -> None:
    if device.type == "cuda":
        th.cuda.synchronize(device)


def peak_matmul_flops(
    n: int = 2048, repeats: int = 10, device: str = "cpu", dtype: th.dtype = th.float32, max_s: float = 10.0
) -> dict[str, float]:
    """Best-of-``repeats`` FLOP/s of an n x n matmul in ``dtype`` (2 n^3 FLOPs), fewer repeats once the timed
    ones have taken ``max_s`` seconds (a CPU without native bfloat16 matmuls takes a minute for one)."""
    dev = th.device(device)
    a, b = th.randn(n, n, device=dev, dtype=dtype), th.randn(n, n, device=dev, dtype=dtype)
    out = th.empty(n, n, device=dev, dtype=dtype)
    th.mm(a, b, out=out)  # warm-up: thread pool, allocator, kernels
    _sync(dev)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        th.mm(a, b, out=out)
        _sync(dev)
        times.append(time.perf_counter() - start)
        if sum(times) > max_s:
            break
    return dict(n=n, best_s=min(times), median_s=float(np.median(times)), flops=2 * n**3 / min(times))


def plan_matmul_flops(config: PlannerConfig, ensemble: GaussianEnsemble, reward: RewardModel) -> int:
    """Matmul FLOPs of one full plan: per imagined step, the mixture evaluates every member on each of the
    N * P particles; member-fixed particles evaluate their own member (the mean head alone for "mean")
    plus every member on one probe particle per candidate for the information gain; the reward model
    scores every particle."""
    rows = config.n_candidates * config.n_particles
    if config.propagation == "mixture":
        dynamics = ensemble.matmul_flops(rows)
    else:
        particles = ensemble.matmul_flops(rows // ensemble.n_members, config.propagation == "mean")
        dynamics = particles + ensemble.matmul_flops(config.n_candidates)
    return config.n_iterations * config.horizon * (dynamics + reward.matmul_flops(rows))


def build_planner(
    config: PlannerConfig, device: th.device, compiled: bool = False
) -> tuple[Callable[[int | None], None], int]:
    """Untrained models and a CEM planner, the imagined step compiled with ``compiled``; returns
    ``plan(n_iterations=None)`` and the matmul FLOPs of one full plan."""
    ensemble = GaussianEnsemble(config.state_dim, config.action_dim, config.ensemble_size, config.hidden)
    reward = RewardModel(
        config.state_dim, config.action_dim, config.reward_hidden, next_state=config.reward_next_state
    )
    ensemble, reward = ensemble.to(device), reward.to(device)
    objective = Objective("feef", preferred_reward=None)
    planner = SequencePlanner(
        config.action_dim, config.horizon, config.n_candidates, config.n_iterations, "cem", config.top_k
    )
    states = th.randn(1, config.state_dim, device=device)
    rollout = CompiledRollout() if compiled else None
    matmul_dtype = check_matmul_dtype(config.matmul_dtype)

    def score(actions: th.Tensor) -> th.Tensor:
        return score_sequences(
            ensemble, reward, objective, states, actions, config.n_particles, propagation=config.propagation,
            rollout=rollout, matmul_dtype=matmul_dtype,
        ).score  # fmt: skip

    @th.no_grad()
    def plan(n_iterations: int | None = None) -> None:
        # Fewer iterations (a warm-up) run the very same per-step shapes, only fewer of them.
        planner.n_iterations = n_iterations or config.n_iterations
        init_mean, _ = planner.initial(1, device)
        planner.plan(score, init_mean)
        _sync(device)

    return plan, plan_matmul_flops(config, ensemble, reward)


def planner_flops(
    config: PlannerConfig = HALF_CHEETAH, repeats: int = 3, device: str = "cpu", compiled: bool = False
) -> dict[str, Any]:
    """Time ``SequencePlanner.plan`` (after a one-iteration warm-up, which compiles the rollout with
    ``compiled``; ``warmup_s`` is its time) and report the achieved matmul FLOP/s.

    On a shared machine the available compute drifts during a run, so every call is bracketed by two short
    peak measurements and also compared with their mean: ``share_median`` is the median over calls of
    planner FLOP/s / peak FLOP/s at that moment.
    """
    plan, flops = build_planner(config, th.device(device), compiled)
    start = time.perf_counter()
    plan(1)
    warmup_s = time.perf_counter() - start
    times, shares = [], []
    for _ in range(repeats):
        before = peak_matmul_flops(repeats=3, device=device)["flops"]
        start = time.perf_counter()
        plan()
        times.append(time.perf_counter() - start)
        after = peak_matmul_flops(repeats=3, device=device)["flops"]
        shares.append(flops / times[-1] / (0.5 * (before + after)))
    median = float(np.median(times))
    return dict(
        config=asdict(config),
        compiled=compiled,
        matmul_flops_per_plan=flops,
        times_s=times,
        median_s=median,
        flops_median=flops / median,
        flops_best=flops / min(times),
        share_per_call=shares,
        share_median=float(np.median(shares)),
        warmup_s=warmup_s,
    )


#: The profiled problem: HALF_CHEETAH's per-step shapes, 5 steps and one iteration (the cost per step
#: is the same at every step and iteration, so this is where the time of a full plan goes, 42x cheaper).
PROFILED = replace(HALF_CHEETAH_DEFAULTS, horizon=5, n_iterations=1)

#: The planner forms of (b): label -> (problem, compiled).
PLANNER_FORMS = {
    "thesis (mixture, 1 particle), eager": (HALF_CHEETAH, False),
    "defaults (member means, 5 particles), eager": (HALF_CHEETAH_DEFAULTS, False),
    "defaults, compiled": (HALF_CHEETAH_DEFAULTS, True),
    "defaults, bfloat16 matmuls, eager": (replace(HALF_CHEETAH_DEFAULTS, matmul_dtype="bfloat16"), False),
    "defaults, bfloat16 matmuls, compiled": (replace(HALF_CHEETAH_DEFAULTS, matmul_dtype="bfloat16"), True),
}


def planner_forms(peak_flops: float, peak_bfloat16_flops: float) -> tuple[dict[str, Any], list[str]]:
    """The forms of :data:`PLANNER_FORMS` worth timing on a machine with these matmul peaks, and the labels
    left out: without native bfloat16 matmuls (a bfloat16 peak below the fp32 one; 3% of it on a CPU
    without AVX-512 BF16 or AMX) a thesis-sized bfloat16 plan takes minutes and says only what the peaks
    say. The decisions' bfloat16 column still times the cpu profile's agents."""
    if peak_bfloat16_flops >= peak_flops:
        return dict(PLANNER_FORMS), []
    kept = {label: form for label, form in PLANNER_FORMS.items() if form[0].matmul_dtype is None}
    return kept, [label for label in PLANNER_FORMS if label not in kept]


def profile_planner(config: PlannerConfig = PROFILED, device: str = "cpu", rows: int = 15) -> str:
    """torch.profiler's operator table (sorted by self time) of one plan call."""
    from torch.profiler import ProfilerActivity, profile

    dev = th.device(device)
    plan, _ = build_planner(config, dev)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if dev.type == "cuda" else [])
    plan()
    with profile(activities=activities) as prof:
        plan()
    sort = "self_cuda_time_total" if dev.type == "cuda" else "self_cpu_time_total"
    return prof.key_averages().table(sort_by=sort, row_limit=rows)


def profile_decision(
    algorithm: str = "aif",
    task: str = "half_cheetah_run",
    profile: str = "cpu",
    plans: int = 5,
    rows: int = 15,
) -> dict[str, Any]:
    """Where a compiled decision's time goes, kernel by kernel: torch.profiler over ``plans`` plans of the
    benchmark agent, its rollout compiled with inductor's kernel profiling on (each generated C++ kernel
    then reports itself; the matmuls are the ``aoti_torch_cpu_*mm*`` calls). The graph is compiled afresh,
    with inductor's caches and the on-disk graph files off, so that it neither loads an unprofiled graph
    nor leaves its profiled one for a later run.

    :return: ``table``, the profiler's table sorted by self time, and ``matmul_share``, the matmul calls'
        share of the total self time.
    """
    from torch._inductor import config
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as profiler

    policy, obs, env = benchmark_agent(algorithm, task, profile, "cpu")
    env.close()
    policy.compiled_rollout = CompiledRollout(precompiled=False)
    with config.patch({"cpp.enable_kernel_profile": True, "force_disable_caches": True}):
        for _ in range(2):  # compiles, then warms up
            policy.plan(obs)
        with profiler(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(plans):
                policy.plan(obs)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    matmuls = sum(e.self_cpu_time_total for e in events if _is_matmul_call(e.key))
    return dict(
        algorithm=algorithm,
        task=task,
        plans=plans,
        matmul_share=matmuls / total,
        table=events.table(sort_by="self_cpu_time_total", row_limit=rows, max_name_column_width=70),
    )


def _is_matmul_call(name: str) -> bool:
    """Whether a profiler row of a compiled graph is a matmul (inductor's C++ wrapper calls aten's
    ``bmm_out``, ``mm_out``, ``addmm_out`` ... as ``aoti_torch_cpu_<op>``)."""
    return name.startswith("aoti_torch_cpu_") and "mm" in name


#: (algorithm, task) pairs of :func:`decision_times`: the cpu profile's planners, dense and sparse tasks;
#: CHI beside its planner without the prior at the same candidates (what the prior's rollout costs).
DECISION_AGENTS = (
    ("aif", "half_cheetah_run"),
    ("cem-mpc", "half_cheetah_run"),
    ("chi", "half_cheetah_run"),
    ("chi-no-prior", "half_cheetah_run"),
    ("aif", "mountain_car"),
)


def decision_times(
    algorithm: str, task: str, profile: str = "cpu", plans: int = 10, device: str = "cpu"
) -> dict[str, Any]:
    """ms per ``policy.plan`` of a benchmark agent (untrained, built as its jobs build it), eager, with the
    compiled rollout and with bfloat16 matmuls (eager), interleaved so that a drifting machine load hits all
    alike.

    ``compile_s`` is the first compiled plan of a fresh process with an empty inductor cache folder (as on
    a fresh machine) less the first eager plan of another, and ``break_even_plans`` the plans after which
    the compiled path has saved that time (None when it is not faster). ``warm_start_s`` is the first
    compiled plan of a fresh process whose on-disk caches hold these shapes (this process fills them).
    ``flops`` counts the matmuls of one plan, 2 per multiply-add of every product an eager plan runs
    (:func:`benchmarks.studies.matmul_floor.recorded_products`; elementwise work is not counted), and
    ``peak_flops`` is the fp32 matmul peak (:func:`peak_matmul_flops`) measured on the same thread just
    before the timed plans, so that the share of the peak a compiled plan reaches is a ratio of two numbers
    of this run. ``floor_ms`` is the same products alone, replayed back to back at their shapes, timed
    beside that peak: no plan of these sizes beats it.
    """
    policy, obs, env = benchmark_agent(algorithm, task, profile, device)

    plan_seconds(policy, obs)  # warm-up
    products = recorded_products(policy, obs)
    flops = sum(p.flops for p in products)
    # A cold compile, as on a fresh machine: a fresh process (dynamo's in-process cache would hold an
    # earlier agent's graph of the same shapes) with an empty inductor cache folder, against that process'
    # first eager plan.
    with tempfile.TemporaryDirectory() as empty:
        compile_s = max(
            0.0,
            first_plan(algorithm, task, profile, cache_dir=empty)
            - first_plan(algorithm, task, profile, compiled=False),
        )
    policy.compiled_rollout = CompiledRollout()
    plan_seconds(policy, obs)  # compiles (or loads) in this process
    peak = peak_matmul_flops(device=device)["flops"]
    floor_s = floor_seconds(products, device=device)
    eager, compiled, low = [], [], []
    for _ in range(plans):
        rollout, policy.compiled_rollout = policy.compiled_rollout, None
        eager.append(plan_seconds(policy, obs))
        policy.matmul_dtype = th.bfloat16
        low.append(plan_seconds(policy, obs))
        policy.matmul_dtype, policy.compiled_rollout = None, rollout
        compiled.append(plan_seconds(policy, obs))
    env.close()
    warm_start_s = first_plan(algorithm, task, profile)  # this process' compile filled the caches
    eager_ms, compiled_ms = 1e3 * float(np.median(eager)), 1e3 * float(np.median(compiled))
    bfloat16_ms = 1e3 * float(np.median(low))
    saved_ms = eager_ms - compiled_ms
    return dict(
        algorithm=algorithm,
        task=task,
        plans=plans,
        eager_ms=eager_ms,
        compiled_ms=compiled_ms,
        speedup=eager_ms / compiled_ms,
        flops=flops,
        peak_flops=peak,
        compiled_peak_share=flops / (compiled_ms / 1e3) / peak,
        floor_ms=1e3 * floor_s,
        floor_peak_share=flops / floor_s / peak,
        bfloat16_ms=bfloat16_ms,
        bfloat16_speedup=eager_ms / bfloat16_ms,
        compile_s=compile_s,
        warm_start_s=warm_start_s,
        break_even_plans=int(np.ceil(1e3 * compile_s / saved_ms)) if saved_ms > 0 else None,
        fallback_reason=policy.compiled_rollout.fallback_reason,
    )


def baseline_times(
    algorithm: str, task: str, baseline: Path, profile: str = "cpu", plans: int = 10
) -> dict[str, Any]:
    """ms per ``policy.plan`` of a benchmark agent in another checkout (``baseline``, eager) and in this one
    (eager and compiled), each in a fresh worker process on one thread (:class:`CheckoutPlans`), their plans
    interleaved one by one; the speedups of this checkout over the baseline."""
    workers = {
        "baseline": CheckoutPlans(baseline, algorithm, task, profile),
        "eager": CheckoutPlans(REPO, algorithm, task, profile),
        "compiled": CheckoutPlans(REPO, algorithm, task, profile, compiled=True),
    }
    try:
        ms = _interleaved_ms(workers, plans)
    finally:
        for worker in workers.values():
            worker.close()
    return dict(
        algorithm=algorithm,
        task=task,
        plans=plans,
        baseline_ms=ms["baseline"],
        eager_ms=ms["eager"],
        compiled_ms=ms["compiled"],
        eager_vs_baseline=ms["baseline"] / ms["eager"],
        compiled_vs_baseline=ms["baseline"] / ms["compiled"],
    )


def _interleaved_ms(
    calls: dict[str, Callable[[], float]], plans: int, warm_up: bool = False
) -> dict[str, float]:
    """Median milliseconds of each call's returned seconds over ``plans`` rounds, the calls interleaved one
    by one so that a drifting machine load hits all alike; with ``warm_up`` a first round is not counted."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    for repeat in range(plans + warm_up):
        for name, call in calls.items():
            seconds = call()
            if repeat >= warm_up:
                times[name].append(seconds)
    return {name: 1e3 * float(np.median(t)) for name, t in times.items()}


#: Tasks of :func:`decision_parts` (the AIF agents of :data:`DECISION_AGENTS`).
PARTS_TASKS = ("half_cheetah_run", "mountain_car")


def decision_parts(
    algorithm: str = "aif",
    task: str = "half_cheetah_run",
    profile: str = "cpu",
    plans: int = 10,
    device: str = "cpu",
) -> dict[str, Any]:
    """Where an active-inference agent's decision time goes: eager ms per ``policy.plan`` of the benchmark
    agent, of the same agent without its epistemic term (``info_weight=0``: no probe particles, no
    information gain), and of that one with a reward that costs nothing (the first dimension of the state
    reached, so no reward-model matmuls); interleaved, so that a drifting machine load hits all three
    alike. The differences are the parts' costs: ``probe_ms`` (every member on one probe state per
    candidate and the information gain), ``reward_ms`` (the learned reward model) and ``particles_ms``
    (what is left: each member on its own particles, and the planner). A fourth variant, the full agent
    with the ensemble's activation replaced by the identity, gives ``activation_ms``: the passes of that
    activation over every hidden layer's outputs, particles' and probe rows' alike (a part of the first and
    last costs above).
    """
    policy, obs, env = benchmark_agent(algorithm, task, profile, device)
    objective, reward_fn = policy.objective, policy.reward_fn
    activation = policy.ensemble.activation
    without_probe = replace(objective, info_weight=0.0)

    def free_reward(states: th.Tensor, actions: th.Tensor, next_states: th.Tensor) -> th.Tensor:
        return next_states[..., 0]

    def variant(variant_objective: Objective, variant_reward: Any) -> Callable[[], float]:
        def plan() -> float:
            policy.objective, policy.reward_fn = variant_objective, variant_reward
            return plan_seconds(policy, obs)

        return plan

    def linear_ensemble() -> float:
        policy.ensemble.activation = th.nn.Identity()
        try:
            return variant(objective, reward_fn)()
        finally:
            policy.ensemble.activation = activation

    variants = {
        "full": variant(objective, reward_fn),
        "no_probe": variant(without_probe, reward_fn),
        "particles": variant(without_probe, free_reward),
        "no_activation": linear_ensemble,
    }
    try:
        ms = _interleaved_ms(variants, plans, warm_up=True)
    finally:
        policy.objective, policy.reward_fn = objective, reward_fn
        env.close()
    return dict(
        algorithm=algorithm,
        task=task,
        plans=plans,
        full_ms=ms["full"],
        probe_ms=ms["full"] - ms["no_probe"],
        reward_ms=ms["no_probe"] - ms["particles"],
        particles_ms=ms["particles"],
        activation=type(activation).__name__,
        activation_ms=ms["full"] - ms["no_activation"],
    )


class StepTimer(BaseCallback):
    """Wall time of every acting step (time between consecutive steps of a rollout; the fits between
    rollouts are excluded) and the plan time per step from AIF's ``plan/time_ms`` running mean."""

    def __init__(self, skip_steps: int = 0) -> None:
        super().__init__()
        self.skip_steps = skip_steps
        self.step_times: list[float] = []
        self.plan_ms_total = 0.0
        self.planned_steps = 0
        self._last = 0.0

    def _on_rollout_start(self) -> None:
        self._last = time.perf_counter()

    def _on_step(self) -> bool:
        t = time.perf_counter()
        if self.num_timesteps > self.skip_steps:
            self.step_times.append(t - self._last)
        if np.asarray(self.locals["dones"]).any():
            # The logger dumps (and clears) at each episode end; read the episode's mean and count first.
            key = "plan/time_ms"
            if key in self.logger.name_to_value and self.num_timesteps > self.skip_steps:
                self.plan_ms_total += self.logger.name_to_value[key] * self.logger.name_to_count[key]
                self.planned_steps += self.logger.name_to_count[key]
        self._last = time.perf_counter()
        return True


def aif_acting(
    config: PlannerConfig,
    episodes: int = 4,
    episode_steps: int = 100,
    action_repeat: int = 2,
    device: str = "cpu",
) -> dict[str, Any]:
    """Planning share of AIF's acting steps on Half-Cheetah run (one random episode, then planned ones)."""
    from benchmarks.suites.profiles import TaskSettings
    from benchmarks.suites.tasks import TASKS, make_env
    from sb3_aif import AIF

    settings = TaskSettings(episode_steps, action_repeat, episodes + 1)
    env = make_env(TASKS["half_cheetah_run"], settings)
    model = AIF(
        "MlpPolicy",
        env,
        objective="feef",
        preferred_reward=None,
        ensemble_size=config.ensemble_size,
        horizon=config.horizon,
        n_candidates=config.n_candidates,
        top_k=config.top_k,
        n_iterations=config.n_iterations,
        n_particles=config.n_particles,
        propagation=config.propagation,
        reward_next_state=config.reward_next_state,
        n_epochs=5,  # the fits are not measured; a few epochs keep the run short
        policy_kwargs=dict(net_arch=list(config.hidden), reward_net_arch=list(config.reward_hidden)),
        seed=0,
        device=device,
    )
    timer = StepTimer(skip_steps=settings.decisions)  # the first (random) episode is not an acting step
    model.learn(settings.total_timesteps, callback=timer, log_interval=1)
    total = float(np.sum(timer.step_times))
    plan = timer.plan_ms_total / 1e3
    return dict(
        config=asdict(config),
        episode_steps=episode_steps,
        action_repeat=action_repeat,
        acting_steps=len(timer.step_times),
        planned_steps=timer.planned_steps,
        step_ms=1e3 * total / max(1, len(timer.step_times)),
        plan_ms=1e3 * plan / max(1, timer.planned_steps),
        planning_share=plan / total if total else float("nan"),
    )


def sac_steps_per_second(
    steps: int = 1100, episode_steps: int = 100, action_repeat: int = 2
) -> dict[str, Any]:
    """SB3 SAC (defaults: learning_starts 100, one gradient step per env step) on Half-Cheetah run."""
    from stable_baselines3 import SAC

    from benchmarks.suites.profiles import TaskSettings
    from benchmarks.suites.tasks import TASKS, make_env

    env = make_env(TASKS["half_cheetah_run"], TaskSettings(episode_steps, action_repeat, 1))
    model = SAC("MlpPolicy", env, seed=0, device="cpu")
    marks: dict[str, float] = {}

    class Clock(BaseCallback):
        # Wall clock from the last random step to the end: env steps and gradient steps together.
        def _on_step(self) -> bool:
            if self.num_timesteps == model.learning_starts:
                marks["start"] = time.perf_counter()
            return True

    model.learn(steps, callback=Clock())
    trained = steps - model.learning_starts
    return dict(training_steps=trained, steps_per_s=trained / (time.perf_counter() - marks["start"]))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.studies.throughput", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--device", default="cpu", help="torch device of all measurements but SAC's")
    parser.add_argument("--acting", choices=("small", "full"), default="small", help="planner of (c)")
    parser.add_argument("--profile", action="store_true", help="profile the planner even when on target")
    parser.add_argument("--results-dir", type=Path, default=RESULTS)
    parser.add_argument(
        "--threads", type=int, nargs="+", default=None, help="thread counts of (b) (default: all cores, 1)"
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="root of another checkout (e.g. a git worktree of an earlier commit) whose eager decisions (c) "
        "are timed beside this one's",
    )
    args = parser.parse_args(argv)
    problem = device_problem(args.device)
    if problem is not None:
        parser.error(problem)
    if args.baseline is not None and not any(
        (args.baseline / "benchmarks" / layout / "algorithms.py").is_file() for layout in ("suites", "")
    ):
        parser.error(
            f"--baseline {args.baseline} is not a checkout of this project (no "
            f"benchmarks/suites/algorithms.py)"
        )
    cores = os.cpu_count() or 1
    result: dict[str, Any] = dict(
        date=now(),
        commit=commit_info(),
        machine=machine_info(),
        device=args.device,
        load_average=[round(x, 2) for x in os.getloadavg()],
        runs=[],
    )
    # All cores (the measurement asked for), and one thread as a control: on a shared machine extra
    # threads can cost more than they give.
    for threads in dict.fromkeys(args.threads or (cores, 1)):
        th.set_num_threads(threads)
        run: dict[str, Any] = dict(threads=threads, peak=peak_matmul_flops(device=args.device), planners={})
        run["peak_bfloat16"] = peak_matmul_flops(device=args.device, dtype=th.bfloat16)
        forms, run["skipped"] = planner_forms(run["peak"]["flops"], run["peak_bfloat16"]["flops"])
        for label, (config, compiled) in forms.items():
            plan = run["planners"][label] = planner_flops(config, device=args.device, compiled=compiled)
            print(
                f"{threads} threads, {label}: peak {run['peak']['flops'] / 1e9:.1f} GFLOP/s, planner "
                f"{plan['flops_median'] / 1e9:.1f} GFLOP/s = {100 * plan['share_median']:.0f}% of peak",
                flush=True,
            )
        if min(p["share_median"] for p in run["planners"].values()) < PEAK_TARGET or args.profile:
            run["profile"] = profile_planner(device=args.device)
        result["runs"].append(run)
    # Benchmark jobs run one thread each: the decisions are timed as they run there.
    th.set_num_threads(1)
    result["decisions"] = dict(
        threads=1, agents=[decision_times(a, t, device=args.device) for a, t in DECISION_AGENTS]
    )
    if args.baseline is not None:
        result["decisions"]["baseline"] = dict(
            commit=commit_info(args.baseline),
            agents=[baseline_times(a, t, args.baseline) for a, t in DECISION_AGENTS],
        )
    for d in result["decisions"]["agents"]:
        speed = f"{d['speedup']:.2f}x compiled, {d['compile_s']:.0f} s to compile"
        print(f"{d['algorithm']} on {d['task']}: {speed}", flush=True)
    result["decision_parts"] = [decision_parts("aif", task, device=args.device) for task in PARTS_TASKS]
    if args.device == "cpu":  # inductor's kernel profiling is a CPU option
        result["decision_profile"] = profile_decision()
    for d in result["decision_parts"]:
        probe = f"probe and information gain {d['probe_ms']:.0f} of {d['full_ms']:.0f} ms"
        print(f"aif on {d['task']}: {probe}", flush=True)
    # Acting and SAC as a user runs them: all cores, or the most threads asked for.
    acting_threads = max(args.threads) if args.threads else cores
    th.set_num_threads(acting_threads)
    acting = HALF_CHEETAH if args.acting == "full" else ACTING_CPU
    result["acting"] = dict(threads=acting_threads, **aif_acting(acting, device=args.device))
    print(f"AIF planning share of acting steps: {100 * result['acting']['planning_share']:.1f}%", flush=True)
    result["sac"] = dict(threads=acting_threads, **sac_steps_per_second())
    print(f"SAC: {result['sac']['steps_per_s']:.1f} training steps/s", flush=True)
    write_report(args.results_dir, "throughput", result, markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
