"""Fixtures shared by every test folder, and torch's threads under pytest-xdist."""

import os

import pytest
import torch as th


def pytest_configure(config):
    """Under pytest-xdist each worker gets its share of the cores (``cores // workers``, at least one), so
    that the workers' torch threads do not oversubscribe the machine; a test that needs a thread count
    sets it with :func:`threads`."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    if workers > 0:
        th.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


@pytest.fixture
def threads():
    """``threads(n)`` sets torch's intra-op threads for the test; the previous count comes back after."""
    before = th.get_num_threads()
    yield th.set_num_threads
    th.set_num_threads(before)
