"""Constructor steps AIF and CHI share: the ``(env)`` shorthand, early space and buffer checks, reserved
kwargs."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

from sb3_aif.common.spaces import check_spaces


def resolve_policy_and_env(
    algorithm: str, aliases: Iterable[str], policy: Any, env: Any, verbose: int, init_setup_model: bool
) -> tuple[Any, Any]:
    """Turn ``Algo(env)`` / ``Algo("EnvId-v0")`` into ``Algo("MlpPolicy", env)`` and check the env's spaces.

    The spaces are checked before SB3 wraps the env, whose own errors for these spaces point elsewhere.
    ``env`` may be None only when loading (``init_setup_model=False``).
    """
    if env is None and not isinstance(policy, type) and not (isinstance(policy, str) and policy in aliases):
        policy, env = "MlpPolicy", policy
    if env is None and init_setup_model:
        raise ValueError(
            f"{algorithm} needs an environment: {algorithm}('MlpPolicy', env) or {algorithm}(env)"
        )
    if env is not None:
        env = maybe_make_env(env, verbose)
        check_spaces(env.observation_space, env.action_space, algorithm)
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
