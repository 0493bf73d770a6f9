"""The ``ch4`` suite: thesis ch. 4's chemotaxis experiments, every strategy's agents as one tensor program.

One learning run of ``learn_steps`` steps per preference setting holds ``n_agents`` agents of each of the
four strategies (EFE, instrumental, epistemic, random) side by side; the quantities of Fig. 4.3-4.6 are read
off it. Learning durations of Fig. 4.3A / 4.4A are prefixes of that run (the thesis learned a fresh model
per duration; a prefix has the same distribution, but durations share agents). Tests (1000 steps from 400
units, EFE actions, no learning, §4.4.1) start from the models saved at each duration.

Settings the thesis does not give, chosen on seed 1 (not reported) and run once on seed 0: initial
Dirichlet concentrations uniform in (0, 1) (the thesis: "randomly initialised"; with xi = 0.001 only a
scale near 1 lets 4000 steps change the model), xi = 0.005 (the original code's value; with the text's
0.001, 9-18% of random and epistemic models still fail after 4000 steps on seed 1), preferences with
log-odds 16 for the positive gradient (the original code's one-hot plus e^-16), actions by argmax of phi_u
(§4.3.1). The "true" model is the transition frequency under random actions over many steps.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from aif_core.discrete import (
    STRATEGIES,
    action_posterior,
    dirichlet_mean,
    efe_terms,
    enumerate_policies,
    infer_states,
    prune,
    strategy_weights,
    transition_log_prior,
    update_transitions,
)
from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.store import now
from sb3_aif.envs.chemotaxis import POSITIVE, RUN, gradient_observation, move, start_states


@dataclass
class Ch4Config:
    """Settings of the ch4 suite (thesis values unless noted).

    :param n_agents: agents per strategy (thesis: 300).
    :param learn_steps: length of the learning run (thesis: 4000 for §4.4.5).
    :param durations: learning durations whose models are tested (Fig. 4.3A, 4.4A).
    :param test_steps: steps of each test phase (thesis: 1000).
    :param start_distance: start distance from the source (thesis: 400).
    :param lr: Dirichlet learning rate xi (thesis text: 0.001; the original code and this suite: 0.005).
    :param delta: weight of instrumental value in EFE (thesis: 1/10).
    :param preference: rho_pos - rho_neg, the log-odds of the prior preference P(o_pos) (not given in the
        thesis; the original code's one-hot preference plus e^-16 is 16).
    :param transitions_steps: steps over which transitions are counted (Fig. 4.4B: 1000).
    :param accuracy_start: learning step at which active/passive errors start (§4.4.3: 300), summed over
        ``accuracy_steps`` (1000).
    :param bmr_prior_step: step whose model is the BMR prior (§4.4.4: 500); the posterior is 500 steps on.
    :param bootstrap_distance: units towards the source that count as chemotaxis (§4.4.5: 50).
    :param recovery_steps: EFE learning steps given to maladapted models (Fig. 4.6).
    :param true_model_agents: agents x ``learn_steps`` random steps that estimate the "true" model.
    :param seed: seed of the run.
    """

    n_agents: int = 300
    learn_steps: int = 4000
    durations: tuple[int, ...] = (0, 100, 250, 500, 1000, 2000, 4000)
    test_steps: int = 1000
    start_distance: float = 400.0
    lr: float = 0.005
    delta: float = 0.1
    preference: float = 16.0
    transitions_steps: int = 1000
    accuracy_start: int = 300
    accuracy_steps: int = 1000
    bmr_prior_step: int = 500
    bootstrap_distance: float = 50.0
    recovery_steps: int = 4000
    true_model_agents: int = 1000
    seed: int = 0
    strategies: tuple[str, ...] = field(default=STRATEGIES)


_LIKELIHOOD = th.eye(2, dtype=th.float64)  # known, unambiguous (§4.3.2)
_POLICIES = enumerate_policies(2, 1)


def log_preferences(preference: float) -> th.Tensor:
    """rho = ln P(o) with log-odds ``preference`` for the positive gradient."""
    logits = th.zeros(2, dtype=th.float64)
    logits[POSITIVE] = preference
    return th.log_softmax(logits, 0)


class Population:
    """Agents of several strategies stepping one shared tensor program (beliefs, models, bodies)."""

    def __init__(self, b: th.Tensor, strategy: list[str], rho: th.Tensor, cfg: Ch4Config, gen: th.Generator):
        self.b, self.rho, self.cfg, self.gen = b, rho, cfg, gen
        weights = th.tensor([strategy_weights(s, cfg.delta) for s in strategy], dtype=th.float64)
        self.w_nov, self.w_ins = weights[:, :1], weights[:, 1:]
        self.random = th.tensor([s == "random" for s in strategy])
        self.reset()

    def reset(self) -> None:
        n = self.b.shape[0]
        self.position, self.heading = start_states(n, self.cfg.start_distance, self.gen)
        self.belief: th.Tensor | None = None
        self.action = th.zeros(n, dtype=th.long)
        self.obs = gradient_observation(self.position, self.heading)

    def step(self, learn: bool) -> dict[str, th.Tensor]:
        """Observe, infer (eq. 4.7), learn (eq. 4.9), score (eq. 4.14), act; returns the step's quantities."""
        obs = gradient_observation(self.position, self.heading)
        prior = None if self.belief is None else transition_log_prior(self.b, self.belief, self.action)
        belief = infer_states(_LIKELIHOOD.log(), obs, prior)
        if learn and self.belief is not None:
            self.b = update_transitions(self.b, belief, self.belief, self.action, self.cfg.lr)
        terms = efe_terms(belief, self.b, _LIKELIHOOD, self.rho, _POLICIES)
        q_u = action_posterior(terms.neg_efe(self.w_nov, self.w_ins), _POLICIES, 2, 1.0)
        chosen = q_u.argmax(-1)
        uniform = th.randint(2, chosen.shape, generator=self.gen)
        action = th.where(self.random, uniform, chosen)
        new_heading = th.rand(action.shape, generator=self.gen, dtype=th.float64) * 2 * np.pi
        out = dict(
            obs=obs, prev_obs=self.obs, prev_action=self.action, belief=belief, action=action, terms=terms
        )
        self.position, self.heading = move(self.position, self.heading, action, new_heading)
        self.belief, self.action, self.obs = belief, action, obs
        return out

    def distance(self) -> th.Tensor:
        return self.position.norm(dim=-1)


def test_models(b: th.Tensor, cfg: Ch4Config, gen: th.Generator) -> th.Tensor:
    """Final distance from the source after ``test_steps`` EFE steps without learning (§4.4.1)."""
    pop = Population(b, ["efe"] * b.shape[0], log_preferences(cfg.preference), cfg, gen)
    for _ in range(cfg.test_steps):
        pop.step(learn=False)
    return pop.distance()


def true_model(cfg: Ch4Config, gen: th.Generator) -> th.Tensor:
    """P(o' | o, u) under random actions, (U, S', S), from ``true_model_agents`` x ``learn_steps`` steps."""
    n = cfg.true_model_agents
    position, heading = start_states(n, cfg.start_distance, gen)
    counts = th.zeros(2, 2, 2, dtype=th.float64)
    obs = gradient_observation(position, heading)
    for _ in range(cfg.learn_steps):
        action = th.randint(2, (n,), generator=gen)
        position, heading = move(
            position, heading, action, th.rand(n, generator=gen, dtype=th.float64) * 2 * np.pi
        )
        nxt = gradient_observation(position, heading)
        counts.index_put_((action, nxt, obs), th.ones(n, dtype=th.float64), accumulate=True)
        obs = nxt
    return dirichlet_mean(counts)


def categorical_kl(p: th.Tensor, q: th.Tensor) -> th.Tensor:
    """KL(p || q) of categorical columns over axis -2 (terms with p = 0 contribute 0)."""
    return th.where(p > 0, p * (p.log() - q.log()), th.zeros_like(p)).sum(-2)


def learning_run(
    cfg: Ch4Config, rho: th.Tensor, truth: th.Tensor, gen: th.Generator, full: bool = True
) -> dict[str, Any]:
    """One learning run of every strategy: transition counts, model snapshots, errors, BMR, timings."""
    strategies = [s for s in cfg.strategies for _ in range(cfg.n_agents)]
    n = len(strategies)
    b0 = th.rand(n, 2, 2, 2, generator=gen, dtype=th.float64)
    pop = Population(b0.clone(), strategies, rho, cfg, gen)
    counts = th.zeros(n, 2, 2, 2, dtype=th.float64)
    active = th.zeros(n, dtype=th.float64)
    passive = th.zeros(n, dtype=th.float64)
    snapshots: dict[int, th.Tensor] = {0: b0.clone()}
    steps = cfg.learn_steps if full else cfg.transitions_steps
    idx = th.arange(n)
    start = time.perf_counter()
    for t in range(1, steps + 1):
        out = pop.step(learn=True)
        if 1 < t <= cfg.transitions_steps + 1:  # transitions of the first 1000 steps (obs_{t-1} -> obs_t)
            counts[idx, out["prev_action"], out["obs"], out["prev_obs"]] += 1
        if cfg.accuracy_start < t <= cfg.accuracy_start + cfg.accuracy_steps:
            learned = dirichlet_mean(pop.b)
            random_u = th.randint(2, (n,), generator=gen)
            for u, acc in ((out["action"], active), (random_u, passive)):
                pred = th.einsum("nij,nj->ni", learned[idx, u], out["belief"])
                target = th.einsum("nij,nj->ni", truth[u], out["belief"])
                acc += (pred - target).square().mean(-1)
        if t in cfg.durations or t == cfg.bmr_prior_step or t == 2 * cfg.bmr_prior_step:
            snapshots[t] = pop.b.clone()
    seconds = time.perf_counter() - start
    return dict(
        strategies=strategies, b0=b0, snapshots=snapshots, counts=counts, active=active, passive=passive,
        seconds=seconds, agent_steps=n * steps,
    )  # fmt: skip


def one_agent_loop_seconds(cfg: Ch4Config, steps: int) -> float:
    """Seconds per agent-step of the same program with one agent (N = 1): the Python-loop baseline."""
    one = Ch4Config(**{**asdict(cfg), "n_agents": 1, "strategies": ("efe",)})
    gen = th.Generator().manual_seed(cfg.seed)
    b = th.rand(1, 2, 2, 2, generator=gen, dtype=th.float64)
    pop = Population(b, ["efe"], log_preferences(cfg.preference), one, gen)
    start = time.perf_counter()
    for _ in range(steps):
        pop.step(learn=True)
    return (time.perf_counter() - start) / steps


def recovery_run(b: th.Tensor, cfg: Ch4Config, gen: th.Generator) -> dict[str, Any]:
    """EFE agents learning from maladapted models (Fig. 4.6): -G terms of run and tumble per step."""
    pop = Population(b.clone(), ["efe"] * b.shape[0], log_preferences(cfg.preference), cfg, gen)
    trace = {k: [] for k in ("nov_run", "nov_tumble", "ins_run", "ins_tumble", "running")}
    for _ in range(cfg.recovery_steps):
        out = pop.step(learn=True)
        nov, ins = out["terms"].novelty, out["terms"].instrumental
        trace["nov_run"].append(nov[0, RUN].item())
        trace["nov_tumble"].append(nov[0, 1 - RUN].item())
        trace["ins_run"].append(cfg.delta * ins[0, RUN].item())
        trace["ins_tumble"].append(cfg.delta * ins[0, 1 - RUN].item())
        trace["running"].append(float((out["action"] == RUN).double().mean()))
    return dict(b=pop.b, trace=trace)


def per_strategy(values: th.Tensor, strategies: list[str]) -> dict[str, th.Tensor]:
    """Split an (N, ...) tensor into each strategy's agents."""
    names = np.array(strategies)
    return {s: values[th.as_tensor(names == s)] for s in dict.fromkeys(strategies)}


def run_ch4(cfg: Ch4Config, out: Path) -> dict[str, Any]:
    """Run every experiment and write ``results.json``; returns the results."""
    th.set_num_threads(1)
    gen = th.Generator().manual_seed(cfg.seed)
    rho = log_preferences(cfg.preference)
    wall = time.perf_counter()
    truth = true_model(cfg, gen)
    main = learning_run(cfg, rho, truth, gen)
    strategies = main["strategies"]
    res: dict[str, Any] = dict(
        config=asdict(cfg), date=now(), commit=commit_info(), machine=machine_info(),
        threads=th.get_num_threads(), true_model=truth.tolist(),
    )  # fmt: skip
    # Fig. 4.3A and 4.4A: test distance and KL(true || learned) per learning duration.
    res["distance"], res["kl_true"] = {}, {}
    for d in cfg.durations:
        b = main["snapshots"][d]
        dist = per_strategy(test_models(b, cfg, gen), strategies)
        kl = per_strategy(categorical_kl(truth, dirichlet_mean(b)).sum((-1, -2)), strategies)
        res["distance"][d] = {s: v.tolist() for s, v in dist.items()}
        res["kl_true"][d] = {s: v.tolist() for s, v in kl.items()}
    # Fig. 4.4B-C: transition shares over the first 1000 steps, change of each distribution.
    res["transitions"] = _transitions(main, strategies)
    # Fig. 4.4D-E: the same with reversed preferences.
    reversed_run = learning_run(cfg, rho.flip(0), truth, gen, full=False)
    res["transitions_reversed"] = _transitions(reversed_run, strategies)
    # §4.4.3: cumulative active and passive squared errors.
    res["active_error"] = {s: v.tolist() for s, v in per_strategy(main["active"], strategies).items()}
    res["passive_error"] = {s: v.tolist() for s, v in per_strategy(main["passive"], strategies).items()}
    # Fig. 4.5: BMR with the step-500 model as prior and the step-1000 model as posterior.
    _, pruned, _, _ = prune(main["snapshots"][cfg.bmr_prior_step], main["snapshots"][2 * cfg.bmr_prior_step])
    res["pruned"] = {s: v.double().tolist() for s, v in per_strategy(pruned, strategies).items()}
    # §4.4.5: chemotaxis after learn_steps; Fig. 4.6: recovery of the failed instrumental models.
    final = th.tensor([res["distance"][cfg.learn_steps][s] for s in cfg.strategies]).reshape(-1)
    failed = (cfg.start_distance - final) < cfg.bootstrap_distance
    res["failed"] = {s: v.tolist() for s, v in per_strategy(failed, strategies).items()}
    bad = main["snapshots"][cfg.learn_steps][failed & th.tensor([s == "instrumental" for s in strategies])]
    if bad.shape[0]:
        rec = recovery_run(bad, cfg, gen)
        res["recovery"] = dict(
            n_models=bad.shape[0], trace=rec["trace"],
            moved=(cfg.start_distance - test_models(rec["b"], cfg, gen)).tolist(),
        )  # fmt: skip
    # Speed: batched agent-steps per second vs the same program with one agent.
    loop = one_agent_loop_seconds(cfg, 2000)
    batched = main["seconds"] / main["agent_steps"]
    res["speed"] = dict(
        learn_seconds=main["seconds"], agent_steps=main["agent_steps"], s_per_agent_step=batched,
        one_agent_s_per_step=loop, speedup=loop / batched,
    )  # fmt: skip
    res["wall_seconds"] = time.perf_counter() - wall
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(res, default=str) + "\n")
    return res


def _transitions(run: dict[str, Any], strategies: list[str]) -> dict[str, Any]:
    """Per strategy: mean share (%) of each (u, s', s) transition, and KL(final || initial) of each column
    E[theta^u_{:, s}] over the run's first ``transitions_steps`` steps (Fig. 4.4B-C)."""
    counts = run["counts"]
    shares = counts / counts.sum((1, 2, 3), keepdim=True) * 100
    last = max(k for k in run["snapshots"] if k <= 1000) if len(run["snapshots"]) > 1 else 0
    change = categorical_kl(dirichlet_mean(run["snapshots"][last]), dirichlet_mean(run["b0"]))
    return {
        s: dict(share=v.mean(0).tolist(), change=c.mean(0).tolist())
        for (s, v), c in zip(
            per_strategy(shares, strategies).items(), per_strategy(change, strategies).values()
        )
    }


#: Profile -> agents per strategy; "test" is a seconds-long smoke run of the same program.
PROFILE_AGENTS = {"cpu": 300, "thesis": 300, "test": 8}


def run_suite(
    profile: str, results_dir: Path, seeds: list[int] | None = None, parts: list[str] | None = None
) -> int:
    """``python -m benchmarks run --suite ch4 [--task chemotaxis toy_text toy_text:taxi ...]``: the
    chemotaxis experiments (seed 0 by default) into ``<results>/ch4/<profile>/results.json`` and the
    toy-text comparison of :mod:`benchmarks.suites.toy_text` (seeds 0-4) into ``toy_text-<task>.json``;
    returns the exit status."""
    if profile not in PROFILE_AGENTS:
        print(f"the ch4 suite has profiles {', '.join(PROFILE_AGENTS)}, not {profile!r}")
        return 2
    from benchmarks.suites.toy_text import TASKS, run_toy_text, write_report

    known = {"chemotaxis", "toy_text", *(f"toy_text:{t}" for t in TASKS)}
    unknown = sorted(set(parts or ()) - known)
    if unknown:
        print(f"the ch4 suite has the parts chemotaxis and toy_text (or toy_text:<task>), not {unknown}")
        return 2
    small = profile == "test"
    out = Path(results_dir) / "ch4" / profile
    if parts is None or "chemotaxis" in parts:
        cfg = Ch4Config(
            n_agents=PROFILE_AGENTS[profile],
            seed=(seeds or [0])[0],
            learn_steps=200 if small else Ch4Config.learn_steps,
            durations=(0, 100, 200) if small else Ch4Config.durations,
            test_steps=100 if small else Ch4Config.test_steps,
            transitions_steps=100 if small else Ch4Config.transitions_steps,
            accuracy_start=20 if small else Ch4Config.accuracy_start,
            accuracy_steps=100 if small else Ch4Config.accuracy_steps,
            bmr_prior_step=50 if small else Ch4Config.bmr_prior_step,
            recovery_steps=100 if small else Ch4Config.recovery_steps,
            true_model_agents=50 if small else Ch4Config.true_model_agents,
        )
        res = run_ch4(cfg, out)
        print(f"wrote {out / 'results.json'} in {res['wall_seconds']:.1f}s", flush=True)
    toy = [p.removeprefix("toy_text:") for p in parts or ("toy_text",) if p.startswith("toy_text")]
    if toy:
        tasks = tuple(t for t in TASKS if "toy_text" in toy or t in toy)
        run_toy_text(out, tuple(seeds or ((0,) if small else (0, 1, 2, 3, 4))), 300 if small else None, tasks)
        print(f"wrote {', '.join(f'toy_text-{t}.json' for t in tasks)} and {write_report(out)}", flush=True)
    return 0
