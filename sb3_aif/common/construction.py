"""Constructor steps AIF and CHI share: the ``(env)`` shorthand, early space checks, reserved kwargs."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from stable_baselines3.common.base_class import maybe_make_env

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
