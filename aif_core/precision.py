"""Planning matmuls in a lower precision (``matmul_dtype``): bfloat16 or float16 weights and activations.

A plan is a long chain of batched matmuls through the ensemble and the reward model. On CPUs with AMX
(Intel Sapphire Rapids and later) and on GPUs, bfloat16 matmuls run many times faster than float32 ones;
the rest of the rollout (states, normalisers, log-variance clamps, information gain, scores) stays in the
parameters' dtype. Within :func:`matmul_precision` every layer multiplies with a copy of its weights cast
once for the block, each model casts its input once to that dtype and returns its outputs in the
parameters' dtype again. The copies are detached: the block is for planning, never for training.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager, ExitStack, contextmanager

import torch as th
from torch import nn
from torch.nn import functional as F

#: The accepted names of the lower-precision dtypes.
MATMUL_DTYPES = {"bfloat16": th.bfloat16, "float16": th.float16}


def check_matmul_dtype(value: object) -> th.dtype | None:
    """``value`` as the dtype of the planning matmuls: None for None or float32 (the parameters'
    precision), else a dtype of :data:`MATMUL_DTYPES` given by name or as itself; ``ValueError``
    otherwise."""
    if value is None or value in ("float32", th.float32):
        return None
    if isinstance(value, str) and value in MATMUL_DTYPES:
        return MATMUL_DTYPES[value]
    if isinstance(value, th.dtype) and value in MATMUL_DTYPES.values():
        return value
    raise ValueError(f"matmul_dtype must be None, 'float32' or one of {sorted(MATMUL_DTYPES)}, got {value!r}")


class CastableWeights:
    """Mixin of a layer with ``weight`` and ``bias``: :func:`cast_layers` gives it a low-precision copy."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        #: (weight, bias) detached and cast by :func:`cast_layers`, or None outside it. Set here, not as a
        #: class default: a compiled rollout guards on the instance's attributes, and the block's restore
        #: would otherwise add one (a float32 graph compiled before a bfloat16 plan recompiled after it).
        self.low_precision: tuple[th.Tensor, th.Tensor] | None = None

    def weights(self) -> tuple[th.Tensor, th.Tensor]:
        """The weight and bias the layer multiplies with: the low-precision pair while one is set."""
        return self.low_precision or (self.weight, self.bias)


def affine(x: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    """``x`` times ``weight`` plus ``bias``, the product of every :class:`CastableWeights` layer: a batched
    (E, B, in) x (E, in, out) + (E, 1, out) for a 3-D ``weight`` (the ensemble's), else ``nn.Linear``'s
    (..., in) x (out, in)^T + (out,).

    Eager, one fused call (``baddbmm`` / ``addmm``) is the faster: one operator instead of two. Compiled,
    the bias is added after the product, so that the add fuses into the activation's pass, where the fused
    call would first copy the bias into every row of its output. A 2-D product gets a leading unit
    dimension: on CPU inductor rewrites ``mm`` + bias back into ``addmm`` (and its bias copies) but not
    through the view between them.
    """
    if weight.dim() == 3:
        if th.compiler.is_compiling():
            return th.bmm(x, weight) + bias
        return th.baddbmm(bias, x, weight)
    if th.compiler.is_compiling():
        return F.linear(x[None], weight)[0] + bias
    return F.linear(x, weight, bias)


class CastableLinear(CastableWeights, nn.Linear):
    """``nn.Linear`` (same parameters and state dict) that multiplies with its low-precision pair while one is
    set; its input must then have that dtype."""

    def forward(self, x: th.Tensor) -> th.Tensor:
        return affine(x, *self.weights())


@contextmanager
def set_for_block(objects: Sequence[object], name: str, values: Sequence[object]) -> Iterator[None]:
    """For the block, attribute ``name`` of each of ``objects`` is the matching one of ``values``; the
    previous values are restored after, also when the block raises."""
    saved = [getattr(obj, name) for obj in objects]
    try:
        for obj, value in zip(objects, values, strict=True):
            setattr(obj, name, value)
        yield
    finally:
        for obj, value in zip(objects, saved, strict=True):
            setattr(obj, name, value)


def cast_layers(layers: Sequence[CastableWeights], dtype: th.dtype) -> AbstractContextManager[None]:
    """For the block, give every layer a ``low_precision`` pair: its weight and bias, detached and cast to
    ``dtype``; the previous pairs are restored after."""
    pairs = [(layer.weight.detach().to(dtype), layer.bias.detach().to(dtype)) for layer in layers]
    return set_for_block(layers, "low_precision", pairs)


@contextmanager
def matmul_precision(dtype: th.dtype | None, *models: object) -> Iterator[None]:
    """Run the matmuls of ``models`` in ``dtype`` for the block: each model with a ``matmul_precision``
    method (:class:`aif_core.GaussianEnsemble`, :class:`aif_core.RewardModel`) enters it; others (a
    user's reward function) are left as they are. ``dtype`` None changes nothing."""
    with ExitStack() as stack:
        if dtype is not None:
            for model in models:
                if hasattr(model, "matmul_precision"):
                    stack.enter_context(model.matmul_precision(dtype))
        yield
