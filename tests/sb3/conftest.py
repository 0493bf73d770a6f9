"""Shared fixture of the SB3 adapter tests: one torch thread."""

import pytest


@pytest.fixture(autouse=True)
def _one_thread(threads):
    """Tiny networks run fastest, and steadiest on a shared machine, on one thread."""
    threads(1)
