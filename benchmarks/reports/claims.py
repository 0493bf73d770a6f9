"""The thesis' claims of §3.5 and §6.2.5 (numbered 1-7): the evidence each takes from the job files and the
rule that turns it into a verdict, ``holds``, ``does not hold`` or ``not run`` (with the reason).

Conventions: only finished jobs count; a statistic is first computed per seed, then averaged over seeds;
episodes are numbered from 1 and episode 1 of a model-based agent is random data collection, so its
"single trial" is episode 2. A return "at episode n" is the mean over episodes n-4..n, a (cumulative)
coverage "at episode n" its value after episode n; with fewer than n episodes the job's last episodes are
used and the evidence says so. "Last 5" is a job's last five episodes. Every verdict lists the jobs it used.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from benchmarks.harness.store import JobRecords

HOLDS, FAILS, NOT_RUN = "holds", "does not hold", "not run"

#: Rule constants (see each claim's ``rule`` text).
SINGLE_TRIAL_EPISODE = 2  # claim 1: first success no later than this episode
FAIL_SUCCESS_RATE = 0.5  # claim 1: "on average fail to explore" = mean success rate below this
COVERAGE_RATIO, COVERAGE_MARGIN = 1.25, 0.10  # claims 2, 5: ratio and absolute margin over the baseline
SIMILAR_SHARE = 0.8  # claim 3: every agent within 80% of the best agent's return by episode 20
BETTER_MARGIN = 0.2  # claims 4: better by at least 20% of |SAC's return|

Index = dict[tuple[str, str, str], list[JobRecords]]


@dataclass
class Verdict:
    """One row of the claims table."""

    claim: int
    statement: str
    rule: str
    verdict: str
    evidence: str
    jobs: str


def index(jobs: Sequence[JobRecords]) -> Index:
    """Finished jobs by (suite, task, algorithm)."""
    out: Index = defaultdict(list)
    for j in jobs:
        if j.finished and j.start and j.episodes:
            out[(j.start["suite"], j.start["task"], j.start["algorithm"])].append(j)
    return out


def _used(groups: dict[str, list[JobRecords]]) -> str:
    parts = []
    for jobs in groups.values():
        if jobs:
            s = jobs[0].start
            seeds = ",".join(str(j.start["seed"]) for j in sorted(jobs, key=lambda j: j.start["seed"]))
            parts.append(f"{s['suite']}/{s['profile']}/{s['task']}/{s['algorithm']} seeds {seeds}")
    return "; ".join(parts) or "none"


def _missing(suite: str, task: str, algorithms: Sequence[str], idx: Index) -> str | None:
    absent = [a for a in algorithms if not idx.get((suite, task, a))]
    return f"suite {suite} task {task} has no finished jobs of {', '.join(absent)}" if absent else None


def window(job: JobRecords, key: str, at: int | None = None, width: int = 5) -> tuple[float, str]:
    """Mean of ``key`` over episodes at-width+1..at (None: the last ``width``), and a note if short."""
    values = [e[key] for e in job.episodes if e.get(key) is not None]
    note = ""
    if at is not None and len(values) < at:
        who = f"{job.start['algorithm']} seed {job.start['seed']}"
        note, at = f" ({who} has {len(values)} < {at} episodes: its last {width})", None
    chunk = values[-width:] if at is None else values[max(0, at - width) : at]
    return float(np.mean(chunk)) if chunk else float("nan"), note


def seed_mean(jobs: list[JobRecords], stat: Callable[[JobRecords], float]) -> float:
    return float(np.mean([stat(j) for j in jobs]))


def claim1(idx: Index) -> Verdict:
    statement = (
        "Sparse Mountain Car: FEEF reaches optimal performance in a single trial; reward and variance fail"
    )
    rule = (
        f"holds if FEEF's first success is at episode <= {SINGLE_TRIAL_EPISODE} (the first planned one) in a "
        f"majority of seeds AND aif-reward's and aif-variance's mean success rates are < {FAIL_SUCCESS_RATE} "
        "and below FEEF's; FEEF from ch3, else from the quick suite (FEEF vs SAC: the FEEF half only)"
    )
    suite = "ch3" if idx.get(("ch3", "mountain_car", "aif")) else "quick"
    groups = {a: idx.get((s, "mountain_car", a), []) for s, a in ((suite, "aif"), ("ch3", "aif-reward"),
                                                                  ("ch3", "aif-variance"))}  # fmt: skip
    if not groups["aif"]:
        return Verdict(1, statement, rule, NOT_RUN, "suites ch3 and quick task mountain_car have no finished "
                       "aif jobs", "none")  # fmt: skip
    firsts = [next((e["episode"] for e in j.episodes if e.get("success")), None) for j in groups["aif"]]
    quick = sum(f is not None and f <= SINGLE_TRIAL_EPISODE for f in firsts)
    feef_ok = quick > len(firsts) / 2
    rate = {a: seed_mean(js, lambda j: np.mean([bool(e.get("success")) for e in j.episodes]))
            for a, js in groups.items() if js}  # fmt: skip
    evidence = (
        f"FEEF first success per seed: {', '.join('never' if f is None else str(f) for f in firsts)} "
        f"({quick}/{len(firsts)} by episode {SINGLE_TRIAL_EPISODE}); mean success rates: "
        + ", ".join(f"{a} {r:.2f}" for a, r in rate.items())
    )
    if not feef_ok:
        return Verdict(1, statement, rule, FAILS, evidence, _used(groups))
    missing = _missing("ch3", "mountain_car", ("aif-reward", "aif-variance"), idx)
    if missing:
        return Verdict(1, statement, rule, NOT_RUN, f"{missing}; FEEF half holds: {evidence}", _used(groups))
    ok = all(rate[a] < FAIL_SUCCESS_RATE and rate[a] < rate["aif"] for a in ("aif-reward", "aif-variance"))
    return Verdict(1, statement, rule, HOLDS if ok else FAILS, evidence, _used(groups))


def _compare_at(idx: Index, suite: str, task: str, key: str, agent: str, base: str, at: int) -> tuple:
    """(agent mean, base mean, notes) of ``key`` at episode ``at``, or None with the reason."""
    missing = _missing(suite, task, (agent, base), idx)
    if missing:
        return None, missing
    out, notes = [], ""
    for a in (agent, base):
        values = [window(j, key, at, width=1) for j in idx[(suite, task, a)]]
        out.append(float(np.mean([v for v, _ in values])))
        notes += "".join(n for _, n in values)
    return (out[0], out[1], notes), None


def _coverage_claim(n: int, statement: str, idx: Index, task: str, key: str, agent: str, base: str,
                    at: int) -> Verdict:  # fmt: skip
    rule = (
        f"holds if {agent}'s mean {key} at episode {at} is >= {COVERAGE_RATIO} x {base}'s and >= {base}'s "
        f"+ {COVERAGE_MARGIN} (shares of cells)"
    )
    groups = {a: idx.get(("ch3", task, a), []) for a in (agent, base)}
    result, reason = _compare_at(idx, "ch3", task, key, agent, base, at)
    if result is None:
        return Verdict(n, statement, rule, NOT_RUN, reason, _used(groups))
    mine, theirs, notes = result
    ok = mine >= COVERAGE_RATIO * theirs and mine >= theirs + COVERAGE_MARGIN
    first = seed_mean(idx[("ch3", task, base)], lambda j: j.episodes[0].get(key, float("nan")))
    evidence = (
        f"{key} at episode {at}: {agent} {mine:.2f}, {base} {theirs:.2f}{notes}; {base} after its first "
        f"(random) episode {first:.2f}"
    )
    return Verdict(n, statement, rule, HOLDS if ok else FAILS, evidence, _used(groups))


def claim3(idx: Index) -> Verdict:
    statement = "Cup Catch: all agents similar, asymptote in about 20 episodes"
    agents = ("aif", "aif-reward", "aif-variance", "sac")
    rule = (
        f"holds if every agent's mean return over episodes 16-20 is >= {SIMILAR_SHARE} x the best agent's "
        "and the best is > 0 (some catching); with more than 20 episodes the best agent's episodes 16-20 "
        "also reach "
        f"{SIMILAR_SHARE} x its last five (the asymptote)"
    )
    groups = {a: idx.get(("ch3", "cup_catch", a), []) for a in agents}
    missing = _missing("ch3", "cup_catch", agents, idx)
    if missing:
        return Verdict(3, statement, rule, NOT_RUN, missing, _used(groups))
    per_seed = {a: [window(j, "return", 20)[0] for j in js] for a, js in groups.items()}
    at20 = {a: float(np.mean(v)) for a, v in per_seed.items()}
    notes = "".join(window(j, "return", 20)[1] for js in groups.values() for j in js)
    best = max(at20, key=at20.get)
    ok = at20[best] > 0 and all(v >= SIMILAR_SHARE * at20[best] for v in at20.values())
    last = seed_mean(groups[best], lambda j: window(j, "return")[0])
    if min(len(j.episodes) for j in groups[best]) > 20:
        ok = ok and at20[best] >= SIMILAR_SHARE * last
    evidence = (
        ", ".join(f"{a} {v:.1f}" for a, v in at20.items())
        + f" (episodes 16-20); {best} last 5: {last:.1f}"
        + notes
        + "; the seeds' range of episodes 16-20: "
        + ", ".join(f"{a} {min(v):.0f}-{max(v):.0f}" for a, v in per_seed.items())
        + "; episodes without a catch after the first catch: "
        + ", ".join(f"{a} {_lost(js)}" for a, js in groups.items())
    )
    return Verdict(3, statement, rule, HOLDS if ok else FAILS, evidence, _used(groups))


def _lost(jobs: list[JobRecords]) -> str:
    """'k/n': of the n episodes after each seed's first rewarded one, the k that earned nothing."""
    lost = total = 0
    for job in jobs:
        returns = [e["return"] for e in job.episodes]
        first = next((i for i, r in enumerate(returns) if r > 0), len(returns))
        after = returns[first + 1 :]
        lost, total = lost + sum(r <= 0 for r in after), total + len(after)
    return f"{lost}/{total}"


def _better(idx: Index, suite: str, task: str, agent: str, base: str) -> tuple[bool | None, str]:
    missing = _missing(suite, task, (agent, base), idx)
    if missing:
        return None, missing
    mine, theirs = (seed_mean(idx[(suite, task, a)], lambda j: window(j, "return")[0]) for a in (agent, base))
    return mine >= theirs + BETTER_MARGIN * abs(theirs), f"{task}: {agent} {mine:.1f} vs {base} {theirs:.1f}"


def _combine(parts: list[tuple[bool | None, str]]) -> str:
    if any(ok is False for ok, _ in parts):
        return FAILS
    return NOT_RUN if any(ok is None for ok, _ in parts) else HOLDS


def claim4(idx: Index) -> Verdict:
    statement = (
        "Half-Cheetah run and flip: FEEF substantially better than SAC after the budget (100 episodes)"
    )
    rule = (
        f"holds if on both tasks AIF's mean return over its last 5 episodes is >= SAC's + {BETTER_MARGIN} x "
        "|SAC's|; does not hold if it fails on either task"
    )
    tasks = ("half_cheetah_run", "half_cheetah_flip")
    parts = [_better(idx, "ch3", t, "aif", "sac") for t in tasks]
    groups = {f"{t}{a}": idx.get(("ch3", t, a), []) for t in tasks for a in ("aif", "sac")}
    return Verdict(4, statement, rule, _combine(parts), "; ".join(m for _, m in parts), _used(groups))


def _segment_means(job: JobRecords, key: str) -> tuple[float, float, float] | None:
    """Means of ``key`` over the first and last quarter of the planned episodes before the goal change,
    and over as many episodes right after it; None without a change or values."""
    change = (job.start.get("env_kwargs") or {}).get("goal_change_episode")
    if change is None:
        return None
    before = [e[key] for e in job.episodes if key in e and e["episode"] <= change]  # env counts from 0
    after = [e[key] for e in job.episodes if key in e and e["episode"] > change]
    q = max(1, len(before) // 4)
    if len(before) < 2 or not after:
        return None
    return float(np.mean(before[:q])), float(np.mean(before[-q:])), float(np.mean(after[:q]))


def claim6(idx: Index) -> Verdict:
    statement = (
        "CHI point mass: amortised std and KL(initial||final) fall over learning and rise after the goal "
        "moves"
    )
    rule = (
        "for plan_amortised_std and plan_kl_init_final (episode means), averaged over seeds: holds if the "
        "last quarter of the planned episodes before the goal change is below the first quarter AND the same "
        "number of episodes right after the change is above that last quarter, for both"
    )
    jobs = idx.get(("ch6", "point_mass", "chi"), [])
    if not jobs:
        return Verdict(
            6, statement, rule, NOT_RUN, "suite ch6 task point_mass has no finished chi jobs", "none"
        )
    ok, parts = True, []
    for key in ("plan_amortised_std", "plan_kl_init_final"):
        segs = [s for s in (_segment_means(j, key) for j in jobs) if s is not None]
        if not segs:
            return Verdict(6, statement, rule, NOT_RUN, f"no {key} values around a goal change",
                           _used({"chi": jobs}))  # fmt: skip
        early, late, after = np.mean(segs, axis=0)
        ok = ok and late < early and after > late
        parts.append(f"{key}: early {early:.3g}, before change {late:.3g}, after change {after:.3g}")
    parts.append(_goal_change_diagnostics(jobs))
    return Verdict(6, statement, rule, HOLDS if ok else FAILS, "; ".join(parts), _used({"chi": jobs}))


def _goal_change_diagnostics(jobs: list[JobRecords]) -> str:
    """Seed means before and after the goal change (no bearing on the verdict) of the return, the reward
    model's held-out error (the goal is not observed, so rewards of both goals are fitted at once), the
    share of episodes that reach the goal, and SAC's actor entropy and temperature beside its target
    entropy (a learned temperature holds the entropy near the target, and with it the amortised std)."""
    keys = ("return", "reward_holdout_mse", "success", "actor_entropy", "ent_coef")
    halves: dict[str, list[tuple[float, float]]] = {key: [] for key in keys}
    for job in jobs:
        change = job.start["env_kwargs"]["goal_change_episode"]
        for key, pair in halves.items():
            values = [(e["episode"] > change, float(e[key])) for e in job.episodes if e.get(key) is not None]
            before, after = ([v for late, v in values if late is side] for side in (False, True))
            if before and after:
                pair.append((float(np.mean(before)), float(np.mean(after))))
    text = [f"{name} before / after the change {b:.3g} / {a:.3g}"
            for name, pairs in halves.items() if pairs for b, a in [np.mean(pairs, axis=0)]]  # fmt: skip
    targets = {e["target_entropy"] for j in jobs for e in j.episodes if e.get("target_entropy") is not None}
    text += [f"target entropy {t:.3g}" for t in sorted(targets)]
    return "diagnostics (seed means): " + ", ".join(text) if text else "no diagnostics recorded"


def _mean_return(job: JobRecords) -> float:
    return float(np.mean([e["return"] for e in job.episodes]))


def claim7(idx: Index) -> Verdict:
    statement = "CHI Half-Cheetah: better sample efficiency and asymptotic return than SAC and CEM-MPC"
    rule = (
        "holds if CHI's mean return over all episodes (sample efficiency) and over its last 5 episodes "
        "(asymptote) both exceed SAC's and CEM-MPC's"
    )
    task, names = "half_cheetah_run", ("chi", "sac", "cem-mpc")
    groups = {a: idx.get(("ch6", task, a), []) for a in names}
    if not groups["chi"]:
        return Verdict(7, statement, rule, NOT_RUN, f"suite ch6 task {task} has no finished chi jobs", "none")
    stats = {
        a: (seed_mean(js, _mean_return), seed_mean(js, lambda j: window(j, "return")[0]))
        for a, js in groups.items()
        if js
    }
    parts = [(stats["chi"][0] > stats[b][0] and stats["chi"][1] > stats[b][1]) if b in stats else None
             for b in ("sac", "cem-mpc")]  # fmt: skip
    evidence = "; ".join(f"{a}: all {m:.1f}, last 5 {f:.1f}" for a, (m, f) in stats.items())
    missing = _missing("ch6", task, names, idx)
    verdict = _combine([(p, "") for p in parts])
    return Verdict(7, statement, rule, verdict, evidence + (f"; {missing}" if missing else ""), _used(groups))


def evaluate(jobs: Sequence[JobRecords]) -> list[Verdict]:
    """All seven verdicts from the jobs of one profile."""
    idx = index(jobs)
    return [
        claim1(idx),
        _coverage_claim(
            2,
            "Mountain Car coverage: FEEF visits almost all states within 20 episodes, reward "
            "agent only what random actions reach",
            idx,
            "mountain_car",
            "coverage",
            "aif",
            "aif-reward",
            20,
        ),  # fmt: skip
        claim3(idx),
        claim4(idx),
        _coverage_claim(
            5,
            "Ant Maze: FEEF (information gain) covers substantially more of the maze than "
            "random after 35 episodes",
            idx,
            "ant_maze",
            "maze_coverage",
            "aif-info",
            "random",
            35,
        ),  # fmt: skip
        claim6(idx),
        claim7(idx),
    ]


def claims_markdown(profile: str, verdicts: list[Verdict]) -> str:
    """The claims table of one profile, with the rules below it."""
    lines = [
        f"# Thesis claims, profile `{profile}`",
        "",
        "Written by `python -m benchmarks report` from the finished jobs of every suite under this profile. "
        + " ".join(__doc__.split("\n\n")[1].split()),
        "",
        "| claim | verdict | evidence | jobs used |",
        "|---|---|---|---|",
    ]
    lines += [f"| {v.claim}. {v.statement} | **{v.verdict}** | {v.evidence} | {v.jobs} |" for v in verdicts]
    lines += ["", "## Verdict rules", ""] + [f"{v.claim}. {v.rule}." for v in verdicts]
    return "\n".join(lines) + "\n"
