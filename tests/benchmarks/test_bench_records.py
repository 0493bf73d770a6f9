"""Job files: the JSON-lines schema of start, episode and done records, written by real tiny jobs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from gymnasium import spaces

from benchmarks.harness import store
from benchmarks.harness.jobs import Job, run_job
from benchmarks.harness.recording import CoverageGrid
from benchmarks.suites.profiles import PROFILES

JOB_FIELDS = {"suite": str, "task": str, "algorithm": str, "seed": int, "profile": str}
EPISODE_FIELDS = {
    **JOB_FIELDS,
    "episode": int,
    "env_steps": int,
    "return": float,
    "success": bool,
    "length": int,
    "wall_time": float,
    "coverage": float,
}


def check_types(record: dict, fields: dict) -> None:
    for name, kind in fields.items():
        assert isinstance(record[name], kind), (name, record[name])


def test_records_of_aif_and_sac_jobs(results_dir: Path) -> None:
    settings = PROFILES["test"].settings("mountain_car")
    for algorithm in ("aif", "sac"):
        job = Job("quick", "mountain_car", algorithm, 0, "test")
        outcome = run_job(job, results_dir, threads=1)
        assert outcome.status == "finished", outcome.error
        path = results_dir / "quick" / "test" / "mountain_car" / algorithm / "seed0.jsonl"
        assert job.path(results_dir) == path
        records = store.read_records(path)
        start, episodes, done = records[0], records[1:-1], records[-1]
        assert [start["type"], done["type"]] == ["start", "done"]
        assert {r["type"] for r in episodes} == {"episode"}
        check_types(start, JOB_FIELDS)
        assert start["episode_steps"] == settings.episode_steps
        assert start["action_repeat"] == settings.action_repeat
        assert start["total_timesteps"] == settings.total_timesteps
        assert {"machine", "commit", "hyperparameters", "started_at"} <= set(start)
        for r in episodes:
            check_types(r, EPISODE_FIELDS)
            assert 1 <= r["length"] <= settings.decisions
            assert 0.0 <= r["coverage"] <= 1.0
        assert [r["episode"] for r in episodes] == list(range(1, len(episodes) + 1))
        steps = [r["env_steps"] for r in episodes]
        assert steps == list(np.cumsum([r["length"] for r in episodes]))
        assert steps[-1] <= settings.total_timesteps
        coverage = [r["coverage"] for r in episodes]
        assert coverage == sorted(coverage) and coverage[-1] > coverage[0]
        assert done["episodes"] == len(episodes) and done["env_steps"] == settings.total_timesteps
        assert done["compile_seconds"] is None  # too few plans for compile_rollout="auto" to compile
        planned = [r for r in episodes if "plan_time_ms" in r]
        if algorithm == "aif":
            # Episode 1 is random; every later one is planned and carries the planner's statistics.
            assert "plan_time_ms" not in episodes[0] and len(planned) == len(episodes) - 1
            assert all(r["plan_time_ms"] > 0 and "model_nll" in r for r in planned)
        else:
            assert not planned
        # SAC's actor: its entropy on the episode's states beside the target its temperature steers to.
        for r in episodes:
            if algorithm == "sac":
                assert r["target_entropy"] == -1.0 and np.isfinite(r["actor_entropy"])
            else:
                assert "actor_entropy" not in r
        # A finished job is skipped, its file untouched.
        before = path.read_bytes()
        assert run_job(job, results_dir, threads=1).status == "skipped"
        assert path.read_bytes() == before


def test_recording_the_actor_entropy_leaves_the_run_unchanged(tmp_path: Path, monkeypatch) -> None:
    from benchmarks.harness.recording import RecorderCallback

    def temperatures(folder: Path) -> list[float]:
        job = Job("ch3", "mountain_car", "sac", 0, "test")
        assert run_job(job, folder, threads=1).status == "finished"
        episodes = [r for r in store.read_records(job.path(folder)) if r["type"] == "episode"]
        return [r["ent_coef"] for r in episodes if "ent_coef" in r]

    recorded = temperatures(tmp_path / "recorded")
    monkeypatch.setattr(RecorderCallback, "_actor_entropy", lambda self, n_steps: {})
    # SAC's learned temperature follows its sampled actions (the sparse task's returns are all 0). The
    # entropy's samples come from a forked generator, so the temperatures are the same without them.
    unrecorded = temperatures(tmp_path / "unrecorded")
    assert len(recorded) > 20 and len(set(recorded)) > 20
    assert unrecorded == recorded


def test_coverage_grid_counts_cells() -> None:
    grid = CoverageGrid(
        spaces.Box(np.array([0.0, -1.0], np.float32), np.array([1.0, 1.0], np.float32)), dims=(0, 1), bins=4
    )
    grid.update(np.array([[0.1, -0.9], [0.12, -0.95], [0.99, 0.99], [5.0, 5.0]]))  # the last is clipped
    assert grid.share == 2 / 16
    grid.update(np.array([[0.5, 0.0]]))
    assert grid.share == 3 / 16


def test_truncated_last_line_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "seed0.jsonl"
    path.write_text('{"type": "start"}\n{"type": "episode", "episode": 1}\n{"type": "epi')
    assert [r["type"] for r in store.read_records(path)] == ["start", "episode"]
    assert store.job_status(path) == "partial"
    assert store.set_aside(path).name == "seed0.jsonl.partial-1" and not path.exists()


def test_commit_info_is_dirty_for_code_changes_but_not_for_result_files(tmp_path, monkeypatch):
    import subprocess

    from benchmarks.harness import machine

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "benchmarks" / "results" / "seed0.jsonl").write_text("{}\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    monkeypatch.setattr(machine, "_REPO", tmp_path)
    assert machine.commit_info()["dirty"] is False
    (tmp_path / "benchmarks" / "results" / "seed0.jsonl").unlink()  # a rerun moves job files aside
    assert machine.commit_info()["dirty"] is False
    (tmp_path / "code.py").write_text("x = 2\n")
    info = machine.commit_info()
    assert info["dirty"] is True and len(info["commit"]) == 40
    # Another checkout's (a --baseline of the throughput harness), named explicitly.
    monkeypatch.setattr(machine, "_REPO", tmp_path / "not-a-checkout")
    assert machine.commit_info(tmp_path) == info


def test_the_machine_record_names_the_cpu_model(tmp_path):
    import platform

    from benchmarks.harness.machine import cpu_model, describe_machine, machine_info

    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: Foo\nmodel name\t: Foo CPU 9000 @ 3 GHz\nflags\t: fpu\n")
    assert cpu_model(str(cpuinfo)) == "Foo CPU 9000 @ 3 GHz"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: \n")  # no model: the platform's word for it
    assert cpu_model(str(cpuinfo)) == (platform.processor() or platform.machine())
    assert cpu_model(str(tmp_path / "absent")) == (platform.processor() or platform.machine())
    record = machine_info()
    assert record["processor"] == cpu_model() and f"{record['processor']}, " in describe_machine(record)
