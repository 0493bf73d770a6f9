"""Every public class of torchrl_aif carries a runnable ``Examples:`` section: run them."""

from __future__ import annotations

import doctest
import importlib

import pytest

pytest.importorskip("torchrl")

MODULES = [
    "torchrl_aif.world_model",
    "torchrl_aif.envs",
    "torchrl_aif.planners",
    "torchrl_aif.losses.ensemble_model",
    "torchrl_aif.losses.efe",
    "torchrl_aif.benchmarking",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0
    assert result.failed == 0


def test_public_api():
    import torchrl_aif

    assert sorted(torchrl_aif.__all__) == [
        "AIFModelEnv",
        "EFELoss",
        "EFEPlanner",
        "EnsembleModelLoss",
        "EnsembleWorldModel",
        "PlanDistillationLoss",
    ]
    for name in torchrl_aif.__all__:
        assert "Examples:" in getattr(torchrl_aif, name).__doc__
