"""The imagined rollouts compiled with ``torch.compile``, with a clean fallback to their eager forms.

A plan runs :func:`aif_core.rollout.member_fixed_rollout` once per iteration: H imagined steps on small
tensors. At the cpu profile's sizes most of its time is elementwise passes (normalisers, activations, the
log-variance clamps, the information gain) and their dispatch, about 230 operators a step, not matmuls.
Compiled as a whole, the horizon loop is unrolled into one graph and inductor fuses those passes into a few
C++ loops (it needs only the C++ compiler of the machine), which beats compiling one step at a time since
the fusions then cross the steps. At the thesis' sizes, where a step runs in several row blocks, a few
steps are compiled as one graph that serves the whole horizon (:meth:`CompiledRollout.chunk_steps`). CHI's
plan also rolls its actor through the model once (:func:`aif_core.priors.amortised_prior`): H steps of a
few dozen operators on one state each, pure dispatch, which compiling removes. The compiled forms compute
the same values up to float rounding, the rollout's random draws included (inductor falls back to aten's
random operators); compiling costs tens of seconds once per shape, so it pays off only after many plans
(the performance guide of the docs gives the measured break-even), and ``compile_rollout="auto"`` compiles
only a run that will plan at least :data:`AUTO_COMPILE_PLANS` times.

Inductor keeps what it compiled on disk (its FX-graph and kernel caches), so a later process with the same
shapes loads the kernels instead of generating them; on CPU each graph is also kept whole, traced and
compiled (:mod:`aif_core.precompiled`), so that a later process skips the tracing too. Its cache lives in
``$TORCHINDUCTOR_CACHE_DIR`` where that names a folder, else in :func:`default_cache_dir`, under the
user's cache folder, which outlives a reboot (inductor's own default is the temporary folder;
:func:`use_cache_dir`). Before its first CPU
kernel, every process also probes which vector instruction sets the C++ compiler can build and load, one
child Python per set (about 1.5 s on a 2-core machine, more than a warm start); :func:`settle_vec_isa`
records a probe that passed every set in that folder, so that later processes of the same torch, compiler
and CPU skip it.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
import types
import warnings
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th

from aif_core import precompiled
from aif_core.cpu_blocks import one_step_block, step_blocks
from aif_core.ensemble import GaussianEnsemble
from aif_core.objectives import Objective
from aif_core.priors import amortised_prior
from aif_core.rollout import RolloutState, SequenceScores, member_fixed_rollout, member_fixed_steps

#: The most row blocks (:func:`aif_core.cpu_blocks.cpu_block_rows`) of one compiled run of steps where a
#: step has several: inductor's C++ wrapper compiles in time proportional to the kernels of a graph, and
#: 30 blocks (5 thesis-sized steps on 2 threads) compile in well under a minute, less than the whole
#: horizon's graph with the Python wrapper.
CHUNK_BLOCKS = 30

#: ``compile_rollout="auto"`` compiles when a run will make at least this many plans. At the cpu profile's
#: sizes on one thread a compile with cold caches takes 15-105 s and saves 10-95 ms a plan, repaid after
#: 600-3,500 plans; where the graph is on disk (inductor's caches and :mod:`aif_core.precompiled`'s files)
#: the first compiled plan of a process takes under a second, repaid within tens of plans (the throughput
#: study's decision tables on two 2-core machines, each running a second job). A thousand plans sit near
#: the first:
#: a machine's first compile of these shapes may cost some tens of seconds once, every later run gains.
AUTO_COMPILE_PLANS = 1_000


def default_cache_dir() -> str:
    """Where inductor's caches go unless ``$TORCHINDUCTOR_CACHE_DIR`` says otherwise:
    ``$XDG_CACHE_HOME/sb3_aif/torchinductor``, ``~/.cache/sb3_aif/torchinductor`` without it."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "sb3_aif", "torchinductor")


def use_cache_dir() -> None:
    """Point inductor's caches at :func:`default_cache_dir` unless ``$TORCHINDUCTOR_CACHE_DIR`` names
    another folder than inductor's own default: importing parts of ``torch._dynamo`` sets the variable to
    that default in the temporary folder by itself, which is no choice of the user's."""
    from torch._inductor.runtime.cache_dir_utils import default_cache_dir as inductor_default

    current = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
    if current is None or os.path.abspath(current) == os.path.abspath(inductor_default()):
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = default_cache_dir()


#: The file of :func:`settle_vec_isa`'s record, in inductor's cache folder.
VEC_ISA_RECORD = "sb3_aif_vec_isa.json"

#: Whether this process has run :func:`settle_vec_isa` (the first compiled call on CPU runs it).
_vec_isa_settled = False


def settle_vec_isa() -> bool:
    """Skip inductor's per-process probe of the CPU's vector instruction sets where an earlier process of
    the same torch, C++ compiler and CPU found that the compiler builds and loads every one of them; else
    probe now and record a probe that passed every set. Returns whether the probe is skipped from now on
    (inductor's ``cpp.vec_isa_ok`` set to True, which then trusts every set the CPU reports).

    The record is read from and written to :data:`VEC_ISA_RECORD` in ``$TORCHINDUCTOR_CACHE_DIR``. Probing
    here, before the first compile, keeps inductor's cache keys the same in the first process as in later
    ones (the setting is part of them). A choice of the user's (``TORCHINDUCTOR_VEC_ISA_OK``), a set that
    failed its probe, or a platform other than x86-64 Linux leaves inductor's own probe in place.
    """
    from torch._inductor import config

    if config.cpp.vec_isa_ok is not None or platform.machine() != "x86_64" or platform.system() != "Linux":
        return bool(config.cpp.vec_isa_ok)
    try:
        from torch._inductor import cpu_vec_isa
        from torch._inductor.cpp_builder import get_cpp_compiler

        cpu_flags = set(cpu_vec_isa.x86_isa_checker())
        candidates = [
            isa for isa in cpu_vec_isa.supported_vec_isa_list if all(f in cpu_flags for f in str(isa).split())
        ]
        compiler = get_cpp_compiler()  # a name on the path or a path
        compiler = os.path.realpath(shutil.which(compiler) or compiler)
        key = dict(
            torch=th.__version__,
            compiler=compiler,
            compiler_mtime=os.stat(compiler).st_mtime,
            isas=sorted(str(isa) for isa in candidates),
        )
        path = os.path.join(os.environ["TORCHINDUCTOR_CACHE_DIR"], VEC_ISA_RECORD)
        if not (os.path.isfile(path) and _read_json(path) == key):
            if not candidates or len(cpu_vec_isa.valid_vec_isa_list()) != len(candidates):
                return False
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(f"{path}.{os.getpid()}", "w") as file:
                json.dump(key, file)
            os.replace(f"{path}.{os.getpid()}", path)  # atomic: a concurrent reader sees all or nothing
    except Exception:  # no compiler, another torch's internals: inductor's own probe decides, as without this
        return False
    config.cpp.vec_isa_ok = True
    return True


def _read_json(path: str) -> Any:
    """The JSON in ``path``, or None where it is not JSON."""
    try:
        with open(path) as file:
            return json.load(file)
    except (OSError, ValueError):
        return None


class _Compiled:
    """``fn`` through ``torch.compile``, falling back to ``fn`` for good when the compiler fails (see
    :class:`CompiledRollout`); ``label`` names it in the warning."""

    def __init__(
        self,
        fn: Callable[..., Any],
        label: str,
        backend: str | Callable[..., Any],
        mode: str | None,
        precompiled: bool,
    ) -> None:
        self.fn = fn
        self.label = label
        self.fallback_reason: str | None = None
        #: Wall time of the calls that compiled or loaded a graph (each also ran it once), in seconds.
        self.compile_seconds = 0.0
        #: Graphs loaded from :mod:`aif_core.precompiled`'s files by this object.
        self.precompiled_loads = 0
        self.backend, self.mode, self.precompiled = backend, mode, precompiled
        self._compiled = th.compile(fn, backend=backend, mode=mode, dynamic=False)
        self._graph_files: dict[Path, Callable[..., Any] | None] = {}  # None: this graph has no file
        self._chosen: dict[tuple[Any, ...], tuple[tuple[Any, ...], Path | None]] = {}  # see _call_graph_file
        from torch._dynamo.utils import counters  # loaded by th.compile already
        from torch._inductor import config  # loaded by th.compile's first call anyway; only then, here

        self._graphs = counters["stats"]  # "unique_graphs" counts the graphs dynamo made in this process

        # Inductor's own random numbers would differ from eager's: it falls back to aten's while compiling,
        # so the compiled rollout draws what the eager one draws from the same generator state.
        self._options = {flag: config.patch(fallback_random=True, cpp_wrapper=flag) for flag in (False, True)}

    def __call__(self, *args: Any, cpp_wrapper: bool = False) -> Any:
        """``fn(*args)``, compiled; a first call for its shapes compiles, with inductor's C++ wrapper when
        ``cpp_wrapper`` (see :meth:`CompiledRollout.__call__`)."""
        if self.fallback_reason is not None:
            return self.fn(*args)
        global _vec_isa_settled
        if not _vec_isa_settled and any(isinstance(a, th.Tensor) and a.device.type == "cpu" for a in args):
            _vec_isa_settled = True
            settle_vec_isa()
        graphs, loads, start = self._graphs["unique_graphs"], self.precompiled_loads, time.perf_counter()
        try:
            with self._options[cpp_wrapper]:
                result = self._call_graph_file(args, cpp_wrapper)
                if result is None:
                    result = self._compiled(*args)
            if self._graphs["unique_graphs"] > graphs or self.precompiled_loads > loads:
                self.compile_seconds += time.perf_counter() - start
            return result
        except Exception as exc:  # compiler or input? The eager form on the same inputs decides
            result = self.fn(*args)  # raises if the inputs are at fault
            self.fallback_reason = f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
            warnings.warn(
                f"torch.compile of the {self.label} failed ({self.fallback_reason}); planning continues with "
                f"the eager {self.label}",
                RuntimeWarning,
                stacklevel=3,
            )
            return result

    def _call_graph_file(self, args: tuple[Any, ...], cpp_wrapper: bool) -> Any:
        """``fn(*args)`` through the graph kept on disk for these arguments (:mod:`aif_core.precompiled`),
        compiled and written on the first call where there is none; None where this call has no file (not
        on CPU, inductor's caches turned off, an argument that cannot be described, code that is not one
        graph, a guard that fails): the plain compiled path then runs it."""
        if not self.precompiled or self._caches_off():
            return None
        # Describing the arguments takes about half a millisecond; the same objects with the same tensor
        # metadata (devices included) and constants are described once, and their file's graph then checks
        # its own guards.
        fast_key = (cpp_wrapper, th.is_grad_enabled(), *map(_argument_key, args))
        chosen = self._chosen.get(fast_key)
        if chosen is None or any(
            not _same(ref(), arg) for ref, arg in zip(chosen[0], args) if ref is not None
        ):
            path = None
            if any(isinstance(a, th.Tensor) and a.device.type == "cpu" for a in args):
                try:
                    options = dict(cpp_wrapper=cpp_wrapper, backend=str(self.backend), mode=self.mode)
                    path = precompiled.precompiled_path(self.fn, args, options)
                except precompiled.Undescribable:
                    pass
            if path is not None and path not in self._graph_files:
                self._graph_files[path] = self._open_graph_file(path, args)
            chosen = (tuple(map(_weak, args)), path)
            self._chosen[fast_key] = chosen
        path = chosen[1]
        graph = None if path is None else self._graph_files[path]
        if graph is None:
            return None
        try:
            return graph(*args)
        except Exception:  # a guard that the file kept failed: the plain path guards on everything
            self._graph_files[path] = None
            return None

    @staticmethod
    def _caches_off() -> bool:
        """Whether this process turned inductor's on-disk caches off (``force_disable_caches``, e.g. to time
        a cold compile): the graph files are such a cache, so none is read or written, and no marker is
        left that would keep later processes, whose caches are on, from writing one."""
        from torch._inductor import config  # loaded by th.compile already

        return bool(config.force_disable_caches)

    def _open_graph_file(self, path: Path, args: tuple[Any, ...]) -> Callable[..., Any] | None:
        """The graph in ``path``, or one compiled now and written there; None where the code does not
        compile as one graph (a marker file then spares later processes the attempt)."""
        refused = path.with_suffix(".refused")
        if refused.exists():
            return None
        if path.exists():
            try:
                graph = precompiled.load(path, self.fn)
                self.precompiled_loads += 1
                return graph
            except Exception:  # written by another torch or cut short: compile it again below
                pass
        try:
            return precompiled.compile_and_save(self.fn, args, path, self.backend, self.mode)
        except Exception as exc:
            refused.parent.mkdir(parents=True, exist_ok=True)
            refused.write_text(f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}\n")
            return None


def _argument_key(value: Any) -> Any:
    """What tells apart the calls of :meth:`_Compiled._call_graph_file` cheaply: a tensor's metadata, a
    constant's value, a bound method's object and function (each attribute access makes a new method
    object, so its identity would be new at every call), another object's identity."""
    if isinstance(value, th.Tensor):
        return (tuple(value.shape), value.stride(), value.dtype, value.device, value.requires_grad)
    if value is None or isinstance(value, (bool, int, float, str)):
        return (type(value), value)
    if isinstance(value, types.MethodType):
        return ("method", id(value.__self__), value.__func__)
    return id(value)


def _weak(value: Any) -> Callable[[], Any] | None:
    """A weak reference to an object identified by :func:`_argument_key`'s ``id`` (so that a new object
    at a freed address is not taken for it), None for a tensor or a constant."""
    if isinstance(value, th.Tensor) or value is None or isinstance(value, (bool, int, float, str)):
        return None
    try:
        return weakref.WeakMethod(value) if isinstance(value, types.MethodType) else weakref.ref(value)
    except TypeError:  # not weakly referable: keep it alive, so its address stays its own
        return lambda: value


def _same(kept: Any, value: Any) -> bool:
    """Whether ``value`` is the object :func:`_weak` kept: the same object, or the same bound method."""
    return kept is value or (isinstance(value, types.MethodType) and kept == value)


class CompiledRollout:
    """:func:`aif_core.rollout.member_fixed_rollout`, compiled, called exactly like it; and
    :meth:`amortised_prior`, :func:`aif_core.priors.amortised_prior` compiled, for CHI's planners.

    The first call of each compiles for its shapes (static: the loop over the steps is unrolled); a call
    with new shapes compiles again. On CPU the rollout is compiled with inductor's C++ wrapper: the whole
    horizon as one graph where a step is one row block (:func:`aif_core.cpu_blocks.one_step_block`), else
    :meth:`chunk_steps` steps at a time (:func:`aif_core.rollout.member_fixed_steps`), one graph run for
    every chunk of the horizon between an eager start and end; on other devices the whole horizon with the
    Python wrapper. If a compiled call raises and the eager function on the
    same inputs does not, the compiler was at fault (no C++ compiler, an unsupported platform or operator):
    that function warns once and stays eager from then on, and :attr:`fallback_reason` says why. An error
    of the inputs themselves is raised by the eager function, as it would be without compilation.

    :param backend: ``torch.compile``'s backend (default ``"inductor"``; ``"aot_eager"`` traces without
        generating code, for debugging).
    :param mode: ``torch.compile``'s mode (None: its default; ``"max-autotune-no-cudagraphs"`` searches
        kernels longer).
    :param precompiled: on CPU, keep each graph on disk as a whole, traced and compiled, so that a later
        process loads it instead of tracing the code again (:mod:`aif_core.precompiled`; only with a backend
        named by a string). Calls whose arguments it cannot describe, or whose code does not compile as one
        graph, take the plain compiled path.
    """

    def __init__(
        self,
        backend: str | Callable[..., Any] = "inductor",
        mode: str | None = None,
        precompiled: bool = True,
    ) -> None:
        use_cache_dir()
        self.backend = backend
        self.mode = mode
        self.precompiled = precompiled
        precompiled = precompiled and isinstance(backend, str)
        self._rollout = _Compiled(member_fixed_rollout, "imagined rollout", backend, mode, precompiled)
        self._steps = _Compiled(member_fixed_steps, "imagined rollout", backend, mode, precompiled)
        self._prior = _Compiled(amortised_prior, "amortised prior", backend, mode, precompiled)

    @property
    def fallback_reason(self) -> str | None:
        """Why the rollout or the prior runs eagerly after a failed compilation, or None while both run
        compiled."""
        return self._rollout.fallback_reason or self._steps.fallback_reason or self._prior.fallback_reason

    @property
    def precompiled_loads(self) -> int:
        """Graphs this object loaded from the files of earlier processes instead of tracing them."""
        return self._rollout.precompiled_loads + self._steps.precompiled_loads + self._prior.precompiled_loads

    @property
    def compile_seconds(self) -> float:
        """Wall time spent in the calls that compiled (the rollout's and the prior's graphs), in seconds."""
        return self._rollout.compile_seconds + self._steps.compile_seconds + self._prior.compile_seconds

    def __call__(self, *args: Any) -> SequenceScores:
        # Inductor's C++ wrapper calls the kernels from C++ instead of Python, saving a few microseconds a
        # kernel, which matters where a step is one row block (the cpu profile's sizes): the whole horizon
        # is one graph there. Where a CPU step runs in several row blocks (the thesis' sizes) the wrapper's
        # compile time grows with the blocks of the unrolled graph, beyond any useful bound for 30 steps,
        # so the steps are compiled a few at a time (:meth:`chunk_steps`), one graph serving every chunk.
        ensemble, _, objective, states, actions, n_particles = args[:6]  # member_fixed_rollout's arguments
        if states.device.type != "cpu":
            return self._rollout(*args)
        if one_step_block(ensemble, actions, n_particles):
            return self._rollout(*args, cpp_wrapper=True)
        chunk = self.chunk_steps(ensemble, objective, actions, n_particles)
        return member_fixed_rollout(*args, steps=self._compiled_steps, chunk=chunk)

    def _compiled_steps(self, *args: Any) -> RolloutState:
        """:func:`aif_core.rollout.member_fixed_steps`, compiled with the C++ wrapper; the discounts as a
        tensor, so that every chunk of the horizon runs the one graph."""
        *head, weights, sample_noise, generator = args
        weights = th.tensor(weights, dtype=th.float64)
        return self._steps(*head, weights, sample_noise, generator, cpp_wrapper=True)

    @staticmethod
    def chunk_steps(
        ensemble: GaussianEnsemble, objective: Objective, actions: th.Tensor, n_particles: int
    ) -> int:
        """Steps per compiled run where a CPU step has several row blocks: the largest divisor of the
        horizon (so that one graph serves every run) whose blocks, particles' and probe rows', number at
        most :data:`CHUNK_BLOCKS`; at least 1."""
        horizon = actions.shape[2]
        most = max(1, CHUNK_BLOCKS // step_blocks(ensemble, actions, n_particles, objective.uses_members))
        return max(k for k in range(1, min(most, horizon) + 1) if horizon % k == 0)

    def amortised_prior(self, *args: Any) -> tuple[th.Tensor, th.Tensor]:
        """:func:`aif_core.priors.amortised_prior`, compiled; called as it is (its ``rollout=self`` calls
        this)."""
        return self._prior(*args)

    @classmethod
    def for_planning(
        cls, compile_rollout: bool | str, propagation: str, plans: int | None = None
    ) -> CompiledRollout | None:
        """The rollout a planner passes to :func:`aif_core.score_sequences` (and CHI's planners to
        :func:`aif_core.priors.amortised_prior`), or None for the eager rollout.

        :param compile_rollout: True: a compiled one (``ValueError`` for the mixture, whose member draws
            happen inside each step, so only member-fixed particles have one); False: None; "auto": a
            compiled one where the particles are member-fixed and ``plans`` is at least
            :data:`AUTO_COMPILE_PLANS`, else None (also while ``plans`` is not known yet).
        :param propagation: the planner's particle propagation.
        :param plans: the plans the run will make, where known.
        """
        if not (isinstance(compile_rollout, bool) or compile_rollout == "auto"):
            raise ValueError(f"compile_rollout must be True, False or 'auto', got {compile_rollout!r}")
        if compile_rollout == "auto":
            member_fixed = propagation != "mixture"
            return cls() if member_fixed and plans is not None and plans >= AUTO_COMPILE_PLANS else None
        if not compile_rollout:
            return None
        if propagation == "mixture":
            raise ValueError(
                "compile_rollout compiles the rollout of member-fixed particles: use propagation='mean' or "
                "'ts', or compile_rollout=False with propagation='mixture'"
            )
        return cls()

    def __reduce__(self) -> tuple[type[CompiledRollout], tuple[Any, str | None, bool]]:
        # A compiled function neither pickles nor deep-copies: a copy (save/load, TorchRL collectors)
        # compiles afresh on its first call.
        return CompiledRollout, (self.backend, self.mode, self.precompiled)
