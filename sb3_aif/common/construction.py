"""Constructor steps AIF and CHI share: the ``(env)`` shorthand, early space and buffer checks, reserved
kwargs and the argument checks (the numeric ones are :mod:`aif_core.validation`'s, shared with the TorchRL
classes)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import TrainFrequencyUnit

from aif_core import Objective
from aif_core.validation import check_fraction, check_int, check_positive, warn_pointless
from sb3_aif.common.spaces import check_spaces


def resolve_policy_and_env(
    algorithm: str,
    aliases: Iterable[str],
    policy: Any,
    env: Any,
    verbose: int,
    init_setup_model: bool,
    check: Callable[[Any, Any, str], None] = check_spaces,
) -> tuple[Any, Any]:
    """Turn ``Algo(env)`` / ``Algo("EnvId-v0")`` into ``Algo("MlpPolicy", env)`` and check the env's spaces.

    The spaces are checked before SB3 wraps the env, whose own errors for these spaces point elsewhere.
    ``env`` may be None only when loading (``init_setup_model=False``); ``check(observation_space,
    action_space, algorithm)`` raises for unsupported spaces.
    """
    if env is None and not isinstance(policy, type) and not (isinstance(policy, str) and policy in aliases):
        policy, env = "MlpPolicy", policy
    if env is None and init_setup_model:
        raise ValueError(
            f"{algorithm} needs an environment: {algorithm}('MlpPolicy', env) or {algorithm}(env)"
        )
    if env is not None:
        env = maybe_make_env(env, verbose)
        check(env.observation_space, env.action_space, algorithm)
    return policy, env


def check_policy_kwargs(
    algorithm: str, policy_kwargs: dict[str, Any] | None, reserved: Iterable[str]
) -> None:
    """Reject algorithm arguments given through ``policy_kwargs``, where they would be overwritten."""
    clash = sorted(set(policy_kwargs or {}) & set(reserved))
    if clash:
        raise ValueError(f"pass {clash} as {algorithm} arguments, not in policy_kwargs")


def check_replay_buffer_class(algorithm: str, replay_buffer_class: Any) -> None:
    """Refuse a buffer class whose data the model fits cannot read (None: SB3 picks one).

    The fits read every stored one-step (s_t, a_t, s_{t+1}, r_t) from the flat arrays of SB3's
    ``ReplayBuffer`` (:func:`sb3_aif.common.model_learning.replay_transitions`): it and its subclasses
    that keep them (``NStepReplayBuffer``, whose n-step returns are computed only when sampling) qualify;
    ``DictReplayBuffer`` and ``HerReplayBuffer`` store Dict observations, other buffers other data.
    """
    if replay_buffer_class is None:
        return
    if (
        not isinstance(replay_buffer_class, type)
        or not issubclass(replay_buffer_class, ReplayBuffer)
        or issubclass(replay_buffer_class, DictReplayBuffer)
    ):
        raise ValueError(
            f"{algorithm} fits its models on the flat one-step transitions of SB3's ReplayBuffer: "
            f"replay_buffer_class must be ReplayBuffer or a subclass that keeps its arrays, got "
            f"{replay_buffer_class!r} (DictReplayBuffer and HerReplayBuffer hold Dict observations, which "
            f"{algorithm} does not model)"
        )


def check_train_freq(name: str, freq: int | tuple[int, str]) -> tuple[int, str]:
    """A training frequency as a plain ``(n, unit)`` tuple (picklable, unlike SB3's TrainFreq), or
    ``ValueError`` naming the argument unless ``n`` is an integer >= 1 and the unit "step" or "episode"."""
    n, unit = (freq, "step") if not isinstance(freq, tuple) else freq
    if unit not in {u.value for u in TrainFrequencyUnit}:
        raise ValueError(f"the unit of {name} must be 'step' or 'episode', got {unit!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"the frequency of {name} must be an integer >= 1, got {n!r}")
    return int(n), unit


def check_arguments(
    objective: Objective,
    ensemble_size: int,
    n_epochs: int,
    holdout_ratio: float,
    counts: dict[str, int],
    learning_rates: dict[str, Any],
    train_freqs: dict[str, int | tuple[int, str]],
    patience: int | None = None,
    n_elites: int | None = None,
) -> None:
    """Reject bad training arguments at construction, naming each (rather than a late error in torch or an
    SB3 assertion), and warn about pointless ones (:func:`aif_core.validation.warn_pointless`).

    :param objective: the scoring objective.
    :param ensemble_size: members of the transition ensemble (>= 1).
    :param n_epochs: model epochs per fit (>= 0; 0 warns).
    :param holdout_ratio: held-out share of the model fits, in [0, 1).
    :param counts: integer arguments that must be >= 1 (batch and buffer sizes), by name.
    :param learning_rates: learning rates, floats or SB3 schedules (checked at progress 1), by name.
    :param train_freqs: training frequencies (:func:`check_train_freq`), by name.
    :param patience: epochs without held-out progress that end a fit (>= 1, needs a holdout), or None.
    :param n_elites: predicting members (in [1, ensemble_size], chosen on the holdout), or None.
    """
    check_int("ensemble_size", ensemble_size)
    check_int("n_epochs", n_epochs, minimum=0)
    check_fraction("holdout_ratio", holdout_ratio)
    for name, value in counts.items():
        check_int(name, value)
    for name, rate in learning_rates.items():
        if callable(rate):
            name, rate = f"{name} (the schedule's value at progress 1)", rate(1.0)
        check_positive(name, rate)
    for name, freq in train_freqs.items():
        check_train_freq(name, freq)
    for name, value, maximum in (("patience", patience, None), ("n_elites", n_elites, ensemble_size)):
        if value is None:
            continue
        check_int(name, value)
        if maximum is not None and value > maximum:
            raise ValueError(f"{name} must be <= ensemble_size={maximum}, got {value}")
        if holdout_ratio == 0:
            raise ValueError(f"{name} works on held-out data: set holdout_ratio > 0")
    warn_pointless(objective, ensemble_size, n_epochs)
