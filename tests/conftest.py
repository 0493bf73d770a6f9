"""Fixtures shared by every test folder."""

import pytest
import torch as th


@pytest.fixture
def threads():
    """``threads(n)`` sets torch's intra-op threads for the test; the previous count comes back after."""
    before = th.get_num_threads()
    yield th.set_num_threads
    th.set_num_threads(before)
