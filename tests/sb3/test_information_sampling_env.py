"""The ch. 5 categorisation task: its layout rules, stimulus statistics and trial structure."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from aif_core.information_sampling import SamplingObserver
from sb3_aif.envs.information_sampling import (
    CATEGORIES,
    OMISSION,
    InformationSampling,
    check_categories,
    make_information_sampling,
    revealed_feature,
)


def test_default_layout_no_pair_identifies_a_category_but_two_pairings_do():
    check_categories(CATEGORIES, 4)
    for loc in range(6):
        assert sorted(np.unique(CATEGORIES[:, loc], return_counts=True)[1]) == [2, 2]
    # Any two locations of different pairings separate all four categories.
    for a in range(6):
        for b in range(6):
            codes = {tuple(row) for row in CATEGORIES[:, [a, b]]}
            assert (len(codes) == 4) == (a % 3 != b % 3)


@pytest.mark.parametrize(
    "layout, message",
    [
        ([[0, 1], [0, 1]], "distinct"),
        ([[0, 1], [0, 2], [1, 1]], "identifies"),
        ([[0, 4], [0, 4]], r"\[0, 4\)"),
        ([0, 1, 2], "2-d"),
    ],
)
def test_invalid_layouts_are_refused(layout, message):
    with pytest.raises(ValueError, match=message):
        InformationSampling(categories=layout)


def test_bad_arguments_and_actions_are_refused():
    with pytest.raises(ValueError, match="omission"):
        InformationSampling(omission=(0.2, 0.5))
    with pytest.raises(ValueError, match="n_reveals"):
        InformationSampling(n_reveals=0)
    env = InformationSampling()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(10)
    env.step(6)
    with pytest.raises(ValueError, match="reset"):
        env.step(0)


def test_omission_layout_is_a_shuffle_per_seeded_reset_and_kept_otherwise():
    env = InformationSampling()
    layouts = {tuple(env.reset(seed=s)[1]["omission"]) for s in range(20)}
    assert all(sorted(layout) == sorted(OMISSION) for layout in layouts) and len(layouts) > 5
    first = env.reset(seed=3)[1]["omission"]
    assert all(np.array_equal(env.reset()[1]["omission"], first) for _ in range(5))
    fixed = InformationSampling(shuffle_omission=False)
    assert np.array_equal(fixed.reset(seed=1)[1]["omission"], OMISSION)


def test_stimuli_follow_the_category_table_and_omission_rates():
    env = InformationSampling(shuffle_omission=False)
    env.reset(seed=0)
    n, omitted, seen = 4000, np.zeros(6), []
    for _ in range(n):
        obs, info = env.reset()
        for loc in range(3):
            obs, *_ = env.step(loc)
        obs, reward, terminated, truncated, info = env.step(6)
        category = obs[-1] - 1
        seen.append(category)
        for loc in range(3):
            if revealed_feature(obs, loc) == -1:
                omitted[loc] += 1
            else:
                assert revealed_feature(obs, loc) == CATEGORIES[category, loc]
        assert (obs[3:6] == 0).all() and obs[6] == 3 and terminated and not truncated
        assert reward == float(category == 0) and info["answer"] == 0
    rates = omitted[:3] / n
    assert np.allclose(rates, OMISSION[:3], atol=4 * np.sqrt(0.25 / n))
    assert np.allclose(np.bincount(seen, minlength=4) / n, 0.25, atol=4 * np.sqrt(0.25 / n))


def test_trial_structure():
    env = make_information_sampling()
    obs, _ = env.reset(seed=5)
    assert obs.tolist() == [0] * 8 and revealed_feature(obs, 2) is None
    for k in range(3):
        obs, reward, terminated, *_ = env.step(2)  # a refixation uses a reveal
        assert obs[6] == k + 1 and not terminated and reward == 0
    obs, reward, terminated, _, info = env.step(0)  # no reveals left: unanswered
    assert terminated and reward == 0 and info["answer"] is None and obs[7] == info["category"] + 1
    env.reset()
    _, _, terminated, _, info = env.step(7)  # an answer ends the trial at once
    assert terminated and info["answer"] == 1


def test_expected_information_observer_learns_the_task():
    env = InformationSampling(omission=(0.0,) * 6, shuffle_omission=False)
    env.reset(seed=0)
    observer = SamplingObserver("expected_information", generator=th.Generator().manual_seed(0))
    correct = []
    for _ in range(60):
        obs, _ = env.reset()
        observer.begin_trial()
        for _ in range(3):
            loc = observer.fixate()
            obs, *_ = env.step(loc)
            observer.see(loc, revealed_feature(obs, loc))
        obs, reward, *_ = env.step(6 + observer.answer())
        observer.learn(int(obs[-1]) - 1)
        correct.append(reward)
    # Without omissions two reveals of different pairings identify the category once it is learned.
    assert np.mean(correct[-20:]) == 1.0
