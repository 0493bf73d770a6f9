"""The Ray runner against a local Ray instance started (and shut down) by the test: two tiny jobs."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest

from benchmarks.__main__ import run_jobs
from benchmarks.harness import store
from benchmarks.suites.registry import SUITES


@pytest.fixture
def local_ray():
    """A one-CPU local Ray instance without dashboard. A failure to start fails the test with Ray's reason.

    Its temp dir is a short path under /tmp (Ray's unix sockets must stay under 108 characters)."""
    import ray  # an ImportError fails the test: Ray is part of the benchmarks extra

    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    try:
        ray.init(
            address="local",  # a new instance, even where another cluster runs on this machine
            num_cpus=1,
            include_dashboard=False,
            _temp_dir=temp,
            object_store_memory=80 * 1024 * 1024,
            log_to_driver=False,
        )
    except Exception as exc:
        shutil.rmtree(temp, ignore_errors=True)
        pytest.fail(f"a local Ray instance could not start on this machine: {exc!r}")
    yield ray
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


def test_ray_runner_runs_two_jobs(local_ray, results_dir: Path) -> None:
    jobs = [j for j in SUITES["quick"].jobs("test", seeds=[0]) if j.algorithm in ("aif", "sac")]
    assert len(jobs) == 2
    assert run_jobs(jobs, results_dir, 1, 1, None, ray_address="auto", quiet=True) == 0
    for job in jobs:
        records = store.read_records(job.path(results_dir))
        assert records[0]["type"] == "start" and records[-1]["type"] == "done"
        assert records[0]["algorithm"] == job.algorithm and records[0]["torch_threads"] == 1
        assert records[-1]["episodes"] == sum(r["type"] == "episode" for r in records) > 0
    # The instance is still up (the runner leaves a cluster it did not start); a rerun skips both jobs.
    assert local_ray.is_initialized()
    assert run_jobs(jobs, results_dir, 1, 1, None, ray_address="auto", quiet=True) == 0
