"""TensorBoard: the logging page lists every key AIF, CHI and DiscreteAIF write, and only those."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import sb3_aif  # noqa: F401  (registers the tasks)
from sb3_aif import AIF, CHI, DiscreteAIF

LOGGING_PAGE = Path(__file__).resolve().parents[2] / "docs" / "guides" / "logging.md"
NETS = dict(net_arch=[8], model_net_arch=[8], reward_net_arch=[8])


def listed_keys() -> dict[str, dict[str, str]]:
    """algorithm -> {key: its "when" cell} from the logging page's table of logged keys."""
    text = LOGGING_PAGE.read_text()
    table = text[text.index("| key |", text.index("## Keys")) :]
    table = table[: table.index("\n\n")]
    keys: dict[str, dict[str, str]] = {}
    for line in table.splitlines()[2:]:
        key_cell, algorithms, when, _ = (c.strip() for c in line.strip("|").split(" | "))
        for algorithm in algorithms.split(", "):
            for key in re.findall(r"`([^`]+)`", key_cell):
                keys.setdefault(algorithm, {})[key] = when
    return keys


def logged_keys(model, steps: int, tmp_path: Path) -> set[str]:
    model.learn(steps)
    (run,) = (tmp_path / "tb").iterdir()
    events = EventAccumulator(str(run))
    events.Reload()
    return set(events.Tags()["scalars"])


def mountain_car() -> gym.Env:
    # Episodes of 10 steps (so some end), info["is_success"] on every step.
    return gym.make("sb3_aif/SparseMountainCar-v0", episode_steps=10)


#: Tiny planners and fits; default model settings (a held-out split, a learned reward, SAC's auto entropy).
TINY = dict(ensemble_size=2, horizon=3, n_candidates=16, n_iterations=2, n_epochs=2, seed=0)


@pytest.mark.parametrize("name", ["AIF", "CHI", "DiscreteAIF"])
def test_tensorboard_keys_are_the_logging_pages(name, tmp_path):
    tb = str(tmp_path / "tb")
    if name == "AIF":
        nets = dict(net_arch=[8], reward_net_arch=[8])
        model = AIF(mountain_car(), top_k=4, policy_kwargs=nets, tensorboard_log=tb, **TINY)
    elif name == "CHI":
        extra = dict(learning_starts=5, batch_size=8, policy_kwargs=NETS)
        model = CHI("MlpPolicy", mountain_car(), tensorboard_log=tb, **extra, **TINY)
    else:
        model = DiscreteAIF(gym.make("FrozenLake-v1"), tensorboard_log=tb, seed=0)
    listed = listed_keys()[name]
    # Default settings on a task with is_success: every listed key but gSDE's appears.
    expected = {key for key, when in listed.items() if "use_sde" not in when}
    assert logged_keys(model, 30 if name != "DiscreteAIF" else 60, tmp_path) == expected


def test_logging_page_lists_planned_share():
    assert "plan/planned_share" in listed_keys()["CHI"]
