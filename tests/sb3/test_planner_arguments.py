"""Each algorithm's planner and model arguments are listed once: the algorithm, its policy, the policy's
saved constructor parameters and both docstrings agree with the one table."""

from __future__ import annotations

import inspect
import re

import pytest

from sb3_aif import AIF, CHI
from sb3_aif.aif import policies as aif_policies
from sb3_aif.chi import policies as chi_policies

CASES = [
    (AIF, aif_policies.AIFPolicy, aif_policies.PLANNER_ARGUMENTS, "sb3_aif/SparseMountainCar-v0"),
    (CHI, chi_policies.CHIPolicy, chi_policies.PLANNER_ARGUMENTS, "sb3_aif/PointMassWall-v0"),
]


@pytest.mark.parametrize(("algorithm", "policy", "table", "env_id"), CASES, ids=["aif", "chi"])
def test_the_table_is_what_both_signatures_and_docstrings_hold(algorithm, policy, table, env_id):
    for cls in (algorithm, policy):
        parameters = inspect.signature(cls.__init__).parameters
        documented = set(re.findall(r":param (\w+):", inspect.getdoc(cls) or ""))
        missing = [name for name in table if name not in parameters or name not in documented]
        assert missing == [], f"{cls.__name__} lacks or leaves undocumented {missing}"
        assert parameters[table[0]].default is not inspect.Parameter.empty


@pytest.mark.parametrize(("algorithm", "policy", "table", "env_id"), CASES, ids=["aif", "chi"])
def test_every_argument_reaches_the_policy_and_its_saved_parameters(algorithm, policy, table, env_id):
    """Non-default values of the table's arguments arrive in the policy, are saved with it and rebuild it."""
    changed = dict(ensemble_size=3, horizon=4, n_candidates=12, n_iterations=2, momentum=0.25)
    changed["top_k" if algorithm is AIF else "kappa"] = 3 if algorithm is AIF else 0.5
    model = algorithm("MlpPolicy", env_id, seed=0, **changed)
    saved = model.policy._get_constructor_parameters()
    for name in table:
        assert saved[name] == getattr(model, name), name
    for name, value in changed.items():
        assert model.policy.planner_arguments[name] == value
    rebuilt = type(model.policy)(**saved)
    assert rebuilt.planner_arguments == model.policy.planner_arguments
    assert rebuilt.planner.horizon == 4 and rebuilt.planner.n_candidates == 12
