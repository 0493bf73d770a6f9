"""Whole compiled graphs kept on disk, so that a later process loads a rollout's graph instead of tracing it.

Inductor's own caches keep the generated kernels, but every process still traces the Python code with
dynamo before it can look them up: for the cpu profile's unrolled 15-step rollout that is 3-5 s, most of a
warm start. ``torch.compile(...).aot_compile`` captures the traced graph, its compiled kernels and its
guards in one file that a later process loads without tracing (``torch.compiler.load_compiled_function``).

Such a file keeps only the guards that survive a process: tensor shapes, dtypes and strides, constants
read from the arguments, the grad mode. It drops the ones on object identities: which function a module
calls, which class an argument is, the globals of the traced code. So the file's key covers what those
guards covered: :func:`describe` spells out every argument (each tensor's metadata, each module's class
and attributes, down to the functions it holds), and :func:`environment` the code and the machine (this
package's sources, torch, Python, the CPU's instruction sets). An argument that :func:`describe` cannot
spell out (a user's Python function, a hooked module) gets no file: its calls take the plain
``torch.compile`` path, which guards on everything in memory.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import hashlib
import os
import platform
import sys
import types
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch as th

#: The folder of the files, inside inductor's cache folder (``$TORCHINDUCTOR_CACHE_DIR``).
PRECOMPILED_DIR = "sb3_aif_precompiled"


class Undescribable(TypeError):
    """An argument whose behaviour :func:`describe` cannot pin down, so that no file may stand for it."""


def describe(value: Any) -> Any:
    """A hashable, process-independent spelling of ``value``: equal for two values that a traced graph
    treats alike, different wherever a guard dropped from the file would have told them apart.

    Tensors give their metadata (not their values: they are the graph's inputs). Modules give their class,
    their mode and every attribute, their parameters, buffers and submodules included. Dataclasses,
    enums, containers and constants give their contents; functions their qualified name, where that names
    a function of a module rather than a closure or a lambda.

    :param value: an argument of a compiled call, or an attribute of one.
    :raises Undescribable: for a module with hooks, a closure, a lambda or an object of another kind.
    """
    if value is None or isinstance(value, (bool, int, float, str)):
        return (type(value).__name__, value)
    if isinstance(value, th.Tensor):
        return ("tensor", tuple(value.shape), tuple(value.stride()), str(value.dtype), str(value.device),
                value.requires_grad)  # fmt: skip
    if isinstance(value, (th.dtype, th.device)):
        return (type(value).__name__, str(value))
    if isinstance(value, enum.Enum):
        return ("enum", _qualname(type(value)), value.name)
    if isinstance(value, (tuple, list)):
        return (type(value).__name__, tuple(describe(v) for v in value))
    if isinstance(value, dict):
        return ("dict", tuple(sorted((str(k), describe(v)) for k, v in value.items())))
    if isinstance(value, (set, frozenset)):
        return ("set", tuple(sorted(repr(describe(v)) for v in value)))
    if isinstance(value, th.nn.Module):
        return _describe_module(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = tuple((f.name, describe(getattr(value, f.name))) for f in dataclasses.fields(value))
        return ("dataclass", _qualname(type(value)), fields)
    if isinstance(value, (types.FunctionType, types.BuiltinFunctionType)):
        if getattr(value, "__closure__", None):
            raise Undescribable(f"a closure ({_qualname(value)}) may hold anything")
        if "<" in value.__qualname__:  # a lambda or a function defined inside another
            raise Undescribable(f"a local function ({_qualname(value)}) has no stable name")
        return ("function", _qualname(value))
    raise Undescribable(f"cannot describe an object of type {_qualname(type(value))}")


#: The hooks of a module that its call runs (the others act on state dicts).
_CALL_HOOKS = ("_forward_hooks", "_forward_pre_hooks", "_backward_hooks", "_backward_pre_hooks")


def _describe_module(module: th.nn.Module) -> Any:
    from torch.nn.modules import module as base

    hooked = [name for name in _CALL_HOOKS if getattr(module, name, None)]
    if hooked or base._global_forward_hooks or base._global_forward_pre_hooks:
        raise Undescribable(f"{_qualname(type(module))} has hooks ({hooked or 'global'}) that its call runs")
    attributes = tuple((name, describe(v)) for name, v in sorted(vars(module).items()) if "hook" not in name)
    return ("module", _qualname(type(module)), attributes)


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', type(obj).__qualname__)}"


@functools.cache
def environment() -> str:
    """A digest of what a file's graph depends on beyond its arguments: the sources of this package (the
    traced code and its globals), torch, Python and the machine's platform and CPU instruction sets."""
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    digest.update(f"{th.__version__} {sys.version} {platform.platform()} {platform.machine()}".encode())
    try:
        from torch._inductor import cpu_vec_isa

        digest.update(" ".join(sorted(cpu_vec_isa.x86_isa_checker())).encode())
    except Exception:  # another platform or torch: the platform string above still sets it apart
        pass
    return digest.hexdigest()


def precompiled_path(fn: Callable[..., Any], args: tuple[Any, ...], options: dict[str, Any]) -> Path:
    """The file of ``fn``'s graph for these arguments and inductor options, in :data:`PRECOMPILED_DIR`
    under ``$TORCHINDUCTOR_CACHE_DIR``.

    :raises Undescribable: where an argument cannot be described (see :func:`describe`).
    """
    key = repr((_qualname(fn), describe(args), sorted(options.items()), th.is_grad_enabled(), environment()))
    name = f"{fn.__name__}-{hashlib.sha256(key.encode()).hexdigest()[:32]}.bin"
    return Path(os.environ["TORCHINDUCTOR_CACHE_DIR"]) / PRECOMPILED_DIR / name


def load(path: Path, fn: Callable[..., Any]) -> Callable[..., Any]:
    """The graph in ``path``, callable like ``fn``; its globals are ``fn``'s module's."""
    with open(path, "rb") as file:
        return th.compiler.load_compiled_function(file, f_globals=sys.modules[fn.__module__].__dict__)


def compile_and_save(
    fn: Callable[..., Any], args: tuple[Any, ...], path: Path, backend: str | Callable[..., Any],
    mode: str | None,
) -> Callable[..., Any]:  # fmt: skip
    """``fn`` compiled as one graph for ``args`` and written to ``path`` (atomically: a concurrent reader
    sees the whole file or none), once the written file has been read back.

    The gradients that the arguments' tensors hold (a trained module's parameters) are set aside while the
    graph is compiled and written: the file's guards would keep each as a placeholder that cannot be read
    back, so every later process would compile the graph again. No guard reads a gradient, so the graph
    stands for the same calls.

    :raises Exception: whatever the compiler raises, e.g. where the code does not trace as one graph, or
        reading the file back raises (no file is left then).
    """
    compiler = th.compile(fn, backend=backend, mode=mode, dynamic=False, fullgraph=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = path.with_name(f".{path.name}.{os.getpid()}")
    with _gradients_set_aside(args):
        compiled = compiler.aot_compile((args, {}))
        compiled.save_compiled_function(str(written))
    try:
        load(written, fn)
        os.replace(written, path)
    finally:
        written.unlink(missing_ok=True)
    return compiled


@contextlib.contextmanager
def _gradients_set_aside(args: tuple[Any, ...]) -> Iterator[None]:
    """Within the block the arguments' parameters (those of the modules among them) and leaf tensors have no
    ``.grad``; after it, their own. Gradients held deeper (a module inside a container) stay, and the file's
    read-back refuses a file that they would spoil."""
    tensors = [t for a in args for t in (a.parameters() if isinstance(a, th.nn.Module) else [a])]
    held = [(t, t.grad) for t in tensors if isinstance(t, th.Tensor) and t.is_leaf and t.grad is not None]
    for tensor, _ in held:
        tensor.grad = None
    try:
        yield
    finally:
        for tensor, grad in held:
            tensor.grad = grad
