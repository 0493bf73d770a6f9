"""Shared fixture of the SB3 adapter tests: one torch thread."""

import pytest
import torch as th


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny networks run fastest, and steadiest on a shared machine, on one thread."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
