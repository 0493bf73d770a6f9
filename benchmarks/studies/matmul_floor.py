"""The matmuls of one plan alone: their shapes recorded from an eager plan, then replayed back to back.

The replay's time is the floor of any plan that runs those products: it has no elementwise work, no
sampling, no top-k and no Python between the products. A compiled plan's time over it says how much of the
decision is overhead that fusing or compiling could still remove, and the floor's own FLOP/s over the
machine's peak says how well the matmul kernels do at the plan's shapes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import torch as th
from torch.utils._python_dispatch import TorchDispatchMode

aten = th.ops.aten

#: The products of a plan: the ensemble's batched layers (``bmm``, ``baddbmm``) and every ``nn.Linear``
#: (``mm``, ``addmm``; ``matmul`` and ``linear`` reach the dispatcher as these).
PRODUCTS = (aten.mm, aten.bmm, aten.addmm, aten.baddbmm)


@dataclass(frozen=True)
class Product:
    """One recorded matmul: the shapes, strides and dtype of its two factors (a bias is not kept)."""

    a_shape: tuple[int, ...]
    a_stride: tuple[int, ...]
    b_shape: tuple[int, ...]
    b_stride: tuple[int, ...]
    dtype: th.dtype

    @property
    def flops(self) -> int:
        """2 per multiply-add, as torch's ``FlopCounterMode`` counts a product."""
        batch = self.a_shape[0] if len(self.a_shape) == 3 else 1
        return 2 * batch * self.a_shape[-2] * self.a_shape[-1] * self.b_shape[-1]


class _Recorder(TorchDispatchMode):
    """Records every product that reaches the dispatcher, and runs it."""

    def __init__(self) -> None:
        super().__init__()
        self.products: list[Product] = []

    def __torch_dispatch__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        if func.overloadpacket in PRODUCTS:
            a, b = args[-2], args[-1]  # addmm and baddbmm take (bias, a, b)
            self.products.append(Product(tuple(a.shape), a.stride(), tuple(b.shape), b.stride(), a.dtype))
        return func(*args, **(kwargs or {}))


def recorded_products(policy: Any, obs: th.Tensor) -> list[Product]:
    """The products of one eager ``policy.plan(obs)`` in the order it runs them (its compiled rollout, if
    any, set aside meanwhile: a compiled graph calls its kernels past the dispatcher)."""
    rollout, policy.compiled_rollout = policy.compiled_rollout, None
    try:
        with _Recorder() as recorder:
            policy.plan(obs)
    finally:
        policy.compiled_rollout = rollout
    return recorder.products


def floor_seconds(products: list[Product], device: str = "cpu", repeats: int = 10) -> float:
    """Best of ``repeats`` runs of ``products`` back to back, each into a preallocated output, on factors of
    the recorded shapes and strides (random values: a product's time does not depend on them).

    Products of one shape share their factors and output, so that the replay's memory is no larger than
    the plan's (where a layer reads what the one before it wrote, still in cache): independent tensors for
    each of a plan's thousand products would stream them from memory, slower than the plan itself.
    """
    dev = th.device(device)
    tensors: dict[Product, tuple[Any, th.Tensor, th.Tensor, th.Tensor]] = {}
    for p in dict.fromkeys(products):
        a = _strided_normal(p.a_shape, p.a_stride, p.dtype, dev)
        b = _strided_normal(p.b_shape, p.b_stride, p.dtype, dev)
        fn = th.bmm if a.dim() == 3 else th.mm
        tensors[p] = (fn, a, b, fn(a, b))
    calls = [tensors[p] for p in products]
    times = []
    for _ in range(repeats + 1):  # the first run warms the kernels and caches up; it is not counted
        if dev.type == "cuda":
            th.cuda.synchronize(dev)
        start = time.perf_counter()
        for fn, a, b, out in calls:
            fn(a, b, out=out)
        if dev.type == "cuda":
            th.cuda.synchronize(dev)
        times.append(time.perf_counter() - start)
    return min(times[1:])


def _strided_normal(
    shape: tuple[int, ...], stride: tuple[int, ...], dtype: th.dtype, device: th.device
) -> th.Tensor:
    """Standard-normal values seen through ``shape`` and ``stride`` (a zero stride, as of an expanded
    factor, repeats its values as the recorded factor did)."""
    size = 1 + sum((n - 1) * step for n, step in zip(shape, stride))
    return th.randn(size, dtype=dtype, device=device).as_strided(shape, stride)
