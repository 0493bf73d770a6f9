"""Spec checks shared by the TorchRL adapters: clear errors at construction instead of shape errors later."""

from __future__ import annotations

import torch as th
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec


def leaf_spec(spec: TensorSpec, key: NestedKey, what: str) -> TensorSpec:
    """The leaf of ``spec`` at ``key`` (``spec`` itself when it is not a Composite)."""
    if not isinstance(spec, Composite):
        return spec
    if key not in spec.keys(True, True):
        raise ValueError(f"the {what} spec has no entry {key!r}; its keys are {list(spec.keys(True, True))}")
    return spec[key]


def action_bounds(
    spec: TensorSpec, key: NestedKey, action_dim: int | None = None
) -> tuple[th.Tensor, th.Tensor]:
    """Low and high bounds, each (A,), of a bounded continuous action spec.

    The core plans in [-1, 1]^A and maps affinely onto [low, high], so the spec must be bounded, continuous
    and one-dimensional; anything else is refused here, naming the key and the spec.
    """
    leaf = leaf_spec(spec, key, "action")
    if leaf.domain != "continuous":
        raise ValueError(
            f"action spec {key!r} is discrete ({type(leaf).__name__}, shape {tuple(leaf.shape)}); the "
            "active-inference planners and losses need a bounded continuous action spec"
        )
    if not isinstance(leaf, Bounded):
        raise ValueError(
            f"action spec {key!r} is unbounded ({type(leaf).__name__}, shape {tuple(leaf.shape)}); the core "
            "plans in [-1, 1] and maps onto the spec's bounds, so give the env a Bounded action spec"
        )
    low, high = leaf.space.low, leaf.space.high
    if low.dim() != 1:
        raise ValueError(f"action spec {key!r} must have shape (A,), got {tuple(leaf.shape)}")
    if not (th.isfinite(low).all() and th.isfinite(high).all() and (high > low).all()):
        raise ValueError(f"action spec {key!r} needs finite bounds with high > low, got {low} and {high}")
    if action_dim is not None and low.shape[0] != action_dim:
        raise ValueError(
            f"action spec {key!r} has shape {tuple(leaf.shape)}, but the world model takes actions of size "
            f"{action_dim}"
        )
    return low, high


def check_observation(spec: TensorSpec, key: NestedKey, state_dim: int) -> TensorSpec:
    """The observation leaf at ``key``, checked to be (S,) with S the ensemble's state size."""
    leaf = leaf_spec(spec, key, "observation")
    if leaf.domain != "continuous" or tuple(leaf.shape) != (state_dim,):
        raise ValueError(
            f"observation spec {key!r} has shape {tuple(leaf.shape)} ({leaf.domain}), but the world model "
            f"predicts continuous states of shape ({state_dim},)"
        )
    return leaf


def check_world_model_specs(
    world_model, observation_spec: TensorSpec, action_spec: TensorSpec, action_key: NestedKey
) -> None:
    """Check an ``EnsembleWorldModel`` against an env's specs; raise naming the key and the shapes."""
    ensemble = world_model.ensemble
    check_observation(observation_spec, world_model.observation_key, ensemble.state_dim)
    low, high = action_bounds(action_spec, action_key, ensemble.action_dim)
    wm_low, wm_high = world_model.action_low.to(low), world_model.action_high.to(high)
    if not (th.allclose(low, wm_low) and th.allclose(high, wm_high)):
        raise ValueError(
            f"action spec {action_key!r} has bounds [{low.tolist()}, {high.tolist()}] but the world model "
            f"maps actions from [{wm_low.tolist()}, {wm_high.tolist()}]; build the EnsembleWorldModel with "
            "action_spec=<this spec>"
        )
