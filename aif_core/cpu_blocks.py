"""Row blocks of a compiled imagined step on CPU: cache-sized, shared by the threads.

Rows of a member-fixed step (:func:`aif_core.rollout.member_fixed_step`) are independent, so a compiled CPU
step may run them in blocks: each matmul's output then stays in cache for the fused pass and the next
matmul that read it. This changes nothing but speed; eager and GPU steps run one block.
"""

from __future__ import annotations

import torch as th

from aif_core.ensemble import GaussianEnsemble

#: A compiled rollout on CPU runs each step's rows in blocks whose widest activation holds at most this many
#: floats (1 MiB) per torch thread, so that each matmul's output is still in cache when the fused pass after
#: it (bias, activation) and the next matmul read it; the threads share a block's batches (see
#: :meth:`aif_core.GaussianEnsemble.thread_balanced`). The size was chosen by timing compiled thesis-sized
#: plans with blocks of half and twice as many floats; eager rollouts keep one block, since their operators
#: make one pass each whatever the blocks. The cpu profile's sizes fit in one block anyway.
CPU_BLOCK_FLOATS = 2**18


def step_block_rows(ensemble: GaussianEnsemble, device: th.device) -> int | None:
    """Rows per block of a member-fixed step: while ``torch.compile`` traces on CPU, those of
    :func:`cpu_block_rows`; else None, one block (eager operators make one pass per operator whatever the
    blocks, and a GPU wants the largest batches)."""
    if device.type != "cpu" or not th.compiler.is_compiling():
        return None
    return cpu_block_rows(ensemble)


def cpu_block_rows(ensemble: GaussianEnsemble) -> int:
    """Rows per member of a block of a compiled CPU step: as many as keep each thread's share of the widest
    activation of all predicting members within :data:`CPU_BLOCK_FLOATS` (the threads of
    :meth:`~aif_core.GaussianEnsemble.thread_balanced`, 1 outside it), a multiple of the ensemble's
    :attr:`~aif_core.GaussianEnsemble.row_split`, so that every block's matmuls split too."""
    split, floats = ensemble.row_split, CPU_BLOCK_FLOATS * ensemble.balanced_threads
    return max(split, floats // (ensemble.n_members * ensemble.widest_layer) // split * split)


def step_blocks(ensemble: GaussianEnsemble, actions: th.Tensor, n_particles: int, probe: bool = False) -> int:
    """Row blocks (:func:`cpu_block_rows`) of a compiled CPU step of the (B, N, H, A) candidates'
    member-fixed particles, with ``probe`` also those of the probe rows (one per candidate)."""
    block, candidates = cpu_block_rows(ensemble), actions.shape[0] * actions.shape[1]
    blocks = -(-candidates * (n_particles // ensemble.n_members) // block)
    return blocks + (-(-candidates // block) if probe else 0)


def one_step_block(ensemble: GaussianEnsemble, actions: th.Tensor, n_particles: int) -> bool:
    """Whether a compiled CPU step of the (B, N, H, A) candidates' member-fixed particles is one block (its
    probe rows, at most as many per member, then too)."""
    return step_blocks(ensemble, actions, n_particles) == 1


def row_blocks(n_rows: int, size: int | None) -> list[slice]:
    """Slices of ``n_rows`` rows, each of at most ``size`` rows (None: one slice)."""
    if size is None:
        return [slice(0, n_rows)]
    return [slice(i, min(i + size, n_rows)) for i in range(0, n_rows, size)]
