"""The claims summary on small synthetic result sets: every verdict (holds / does not hold / not run)."""

from __future__ import annotations

from pathlib import Path

from benchmarks.__main__ import main
from benchmarks.harness import store
from benchmarks.harness.store import JobRecords
from benchmarks.reports.claims import FAILS, HOLDS, NOT_RUN, evaluate


def job(suite: str, task: str, algorithm: str, seed: int, episodes: list[dict], **env_kwargs) -> JobRecords:
    fields = dict(suite=suite, task=task, algorithm=algorithm, seed=seed, profile="test")
    eps = [
        dict(type="episode", **fields, episode=i, env_steps=10 * i, length=10, wall_time=float(i), **e)
        for i, e in enumerate(episodes, start=1)
    ]
    start = dict(type="start", **fields, env_kwargs=env_kwargs)
    return JobRecords(Path(f"{suite}/{task}/{algorithm}/seed{seed}.jsonl"), start, eps, dict(type="done"))


def ep(ret: float = 0.0, success: bool | None = None, **extra: float) -> dict:
    return {"return": ret, "success": success, **extra}


def mountain_car(suite: str, algorithm: str, first: int | None, n: int = 20) -> list[JobRecords]:
    """Three seeds; success from episode ``first`` on (None: never); coverage grows to 0.9 or 0.3."""
    top = 0.9 if first else 0.3
    return [
        job(suite, "mountain_car", algorithm, s,
            [ep(float(first is not None and i >= first), first is not None and i >= first,
                coverage=top * i / n) for i in range(1, n + 1)])
        for s in range(3)
    ]  # fmt: skip


def verdicts(jobs: list[JobRecords]) -> dict[int, tuple[str, str]]:
    return {v.claim: (v.verdict, v.evidence) for v in evaluate(jobs)}


def test_nothing_run() -> None:
    result = verdicts([])
    assert {v for v, _ in result.values()} == {NOT_RUN}
    assert "suite ch3 task cup_catch has no finished jobs" in result[3][1]


def test_claims_1_2_hold_and_quick_alone_is_partial() -> None:
    ch3 = mountain_car("ch3", "aif", 2) + mountain_car("ch3", "aif-reward", None)
    ch3 += mountain_car("ch3", "aif-variance", None)
    result = verdicts(ch3)
    assert result[1][0] == HOLDS and result[2][0] == HOLDS
    # The quick suite (FEEF vs SAC) supplies FEEF's half only: not run, with the half that was measured.
    quick = verdicts(mountain_car("quick", "aif", 2))
    assert quick[1][0] == NOT_RUN and "FEEF half holds" in quick[1][1]
    assert verdicts(mountain_car("quick", "aif", 7))[1][0] == FAILS  # FEEF itself too slow
    # Reward agent exploring as well as FEEF: claims 1 and 2 fail.
    both = mountain_car("ch3", "aif", 2) + mountain_car("ch3", "aif-reward", 2)
    both += mountain_car("ch3", "aif-variance", None)
    assert verdicts(both)[1][0] == FAILS and verdicts(both)[2][0] == FAILS


def test_claims_3_4_5() -> None:
    cup = [job("ch3", "cup_catch", a, 0, [ep(r)] * 20) for a, r in
           (("aif", 100), ("aif-reward", 95), ("aif-variance", 90), ("sac", 10))]  # fmt: skip
    assert verdicts(cup)[3][0] == FAILS  # SAC far below the best
    cup[-1] = job("ch3", "cup_catch", "sac", 0, [ep(85)] * 20)
    assert verdicts(cup)[3][0] == HOLDS
    # The evidence counts, per agent, the episodes after the first catch that earned nothing, and the
    # seeds' range: here aif catches in episode 2, then loses 3 of the 18 episodes after it.
    returns = [0, 100, *([0] * 3), *([100] * 15)]
    cup[0] = job("ch3", "cup_catch", "aif", 0, [ep(r) for r in returns])
    cup.append(job("ch3", "cup_catch", "aif", 1, [ep(60)] * 20))
    evidence = verdicts(cup)[3][1]
    assert "episodes without a catch after the first catch: aif 3/37, aif-reward 0/19" in evidence
    assert "range of episodes 16-20: aif 60-100, aif-reward 95-95" in evidence
    cheetah = [job("ch3", "half_cheetah_run", a, 0, [ep(r)] * 10) for a, r in (("aif", 50), ("sac", 100))]
    assert verdicts(cheetah)[4][0] == FAILS  # worse on run: fails whatever flip shows
    cheetah = [job("ch3", t, a, 0, [ep(r)] * 10) for t in ("half_cheetah_run", "half_cheetah_flip")
               for a, r in (("aif", 200), ("sac", 100))]  # fmt: skip
    assert verdicts(cheetah)[4][0] == HOLDS
    assert verdicts(cheetah[:2])[4][0] == NOT_RUN  # run holds, flip missing
    coverage = (("aif-info", 0.8), ("random", 0.3))
    maze = [job("ch3", "ant_maze", a, 0, [ep(maze_coverage=c)] * 35) for a, c in coverage]
    assert verdicts(maze)[5][0] == HOLDS
    maze[0] = job("ch3", "ant_maze", "aif-info", 0, [ep(maze_coverage=0.35)] * 35)
    assert verdicts(maze)[5][0] == FAILS


def point_mass(std_after: float) -> JobRecords:
    # 8 episodes, the goal moves after episode 4 (goal_change_episode=4 counts episodes from 0).
    stds = [1.0, 0.8, 0.3, 0.2, std_after, 0.5, 0.3, 0.2]
    mse = [0.0, 0.0, 0.0, 0.0, 0.2, 0.4, 0.6, 0.8]
    episodes = [ep(-i, i in (3, 4), plan_amortised_std=s, plan_kl_init_final=2 * s, reward_holdout_mse=m,
                   actor_entropy=-1.5 - 0.1 * i, target_entropy=-2.0)
                for i, (s, m) in enumerate(zip(stds, mse, strict=True), start=1)]  # fmt: skip
    return job("ch6", "point_mass", "chi", 0, episodes, goal_change_episode=4)


def test_claims_6_7() -> None:
    assert verdicts([point_mass(0.9)])[6][0] == HOLDS
    verdict, evidence = verdicts([point_mass(0.1)])[6]
    assert verdict == FAILS  # no rise after the change
    # Diagnostics: episodes 1-4 before the change (goal_change_episode 4 counts from 0), 5-8 after.
    assert "return before / after the change -2.5 / -6.5" in evidence
    assert "reward_holdout_mse before / after the change 0 / 0.5" in evidence
    assert "success before / after the change 0.5 / 0" in evidence
    assert "actor_entropy before / after the change -1.75 / -2.15" in evidence
    assert "target entropy -2" in evidence and "ent_coef" not in evidence  # not recorded: not shown
    chi = [job("ch6", "half_cheetah_run", a, 0, [ep(r)] * 10) for a, r in
           (("chi", 300), ("sac", 100), ("cem-mpc", 200))]  # fmt: skip
    assert verdicts(chi)[7][0] == HOLDS
    assert verdicts(chi[:2])[7][0] == NOT_RUN and "cem-mpc" in verdicts(chi[:2])[7][1]
    chi[2] = job("ch6", "half_cheetah_run", "cem-mpc", 0, [ep(400)] * 10)
    assert verdicts(chi)[7][0] == FAILS


def test_report_writes_the_claims_table(results_dir: Path) -> None:
    fields = dict(suite="quick", task="mountain_car", algorithm="aif", seed=0, profile="test")
    with store.RecordWriter(results_dir / "quick" / "test" / "mountain_car" / "aif" / "seed0.jsonl") as w:
        w.write(dict(type="start", **fields, env_id="x", episode_steps=30, action_repeat=3,
                     decisions_per_episode=10, budget_episodes=2, total_timesteps=20, commit=None,
                     started_at="2026-01-01T00:00:00+00:00"))  # fmt: skip
        for i in (1, 2):
            w.write(dict(type="episode", **fields, episode=i, env_steps=10 * i, length=10, wall_time=1.0,
                         success=i == 2, coverage=0.1 * i, **{"return": float(i == 2)}))  # fmt: skip
        w.write(dict(type="done", **fields, episodes=2, env_steps=20, wall_time=2.0,
                     finished_at="2026-01-01T00:01:00+00:00"))  # fmt: skip
    assert main(["report", "--results-dir", str(results_dir)]) == 0
    text = (results_dir / "claims-test.md").read_text()
    # 7 + the six ch4 claims + the four ch61 claims + the three ch5 claims
    assert text.count("**not run**") == 20 and "FEEF half holds" in text
    assert "quick/test/mountain_car/aif seeds 0" in text and "## Verdict rules" in text
