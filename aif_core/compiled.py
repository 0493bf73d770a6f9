"""The imagined step compiled with ``torch.compile``, with a clean fallback to the eager step.

A plan runs :func:`aif_core.rollout.member_fixed_step` once per horizon step and iteration, on small
tensors: at the cpu profile's sizes most of its time is elementwise passes (normalisers, activations, the
log-variance clamps, the information gain) and their dispatch, not matmuls. Inductor fuses those passes
into a few C++ loops (it needs only the C++ compiler of the machine). The compiled step computes the same
values up to float rounding; compiling costs tens of seconds once per shape, so it pays off only after
many plans (the README's throughput paragraph says after how many).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import torch as th

from aif_core.rollout import member_fixed_step


class CompiledStep:
    """:func:`aif_core.rollout.member_fixed_step`, compiled; called exactly like it.

    The first call compiles for its shapes; a call with new shapes compiles again, with dynamic shapes
    (``torch.compile``'s default). If a compiled call raises and the eager step on the same inputs does not,
    the compiler was at fault (no C++ compiler, an unsupported platform or operator): the step warns once
    and stays eager from then on, and :attr:`fallback_reason` says why. An error of the inputs themselves
    is raised by the eager step, as it would be without compilation.

    :param backend: ``torch.compile``'s backend (default ``"inductor"``; ``"aot_eager"`` traces without
        generating code, for debugging).
    :param mode: ``torch.compile``'s mode (None: its default; ``"max-autotune-no-cudagraphs"`` searches
        kernels longer).
    """

    def __init__(self, backend: str | Callable[..., Any] = "inductor", mode: str | None = None) -> None:
        self.backend = backend
        self.mode = mode
        #: Why the step runs eagerly after a failed compilation, or None while it runs compiled.
        self.fallback_reason: str | None = None
        self._compiled = th.compile(member_fixed_step, backend=backend, mode=mode)

    def __call__(self, *args: Any) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        if self.fallback_reason is None:
            try:
                return self._compiled(*args)
            except Exception as exc:  # compiler or input? The eager step on the same inputs decides
                result = member_fixed_step(*args)  # raises if the inputs are at fault
                self.fallback_reason = f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
                warnings.warn(
                    f"torch.compile of the imagined step failed ({self.fallback_reason}); planning "
                    "continues with the eager step",
                    RuntimeWarning,
                    stacklevel=2,
                )
                return result
        return member_fixed_step(*args)

    @classmethod
    def for_planning(cls, compile_rollout: bool, propagation: str) -> CompiledStep | None:
        """The step a planner passes to :func:`aif_core.score_sequences`: a compiled one with
        ``compile_rollout`` (``ValueError`` for the mixture, whose member draws happen inside its own step,
        so only member-fixed particles have one), else None (the eager step)."""
        if not compile_rollout:
            return None
        if propagation == "mixture":
            raise ValueError(
                "compile_rollout compiles the step of member-fixed particles: use propagation='mean' or "
                "'ts', or compile_rollout=False with propagation='mixture'"
            )
        return cls()

    def __reduce__(self) -> tuple[type[CompiledStep], tuple[Any, str | None]]:
        # A compiled function neither pickles nor deep-copies: a copy (save/load, TorchRL collectors)
        # compiles afresh on its first call.
        return CompiledStep, (self.backend, self.mode)
