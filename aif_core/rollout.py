"""Particle propagation through the ensemble and scoring of action sequences (thesis Algorithm 1).

Every candidate sequence is followed by P particles, propagated in one of three ways (``propagation``):

- ``"mixture"`` (the thesis): at each step the particle moves to a draw from the members' mixture, a new
  member each step. For objectives with an epistemic term every member is evaluated on each particle's
  *same* input state, so the spread of their predictions is the mutual information of the next state with
  the parameters.
- ``"ts"`` (trajectory sampling, PETS' TS-inf): each particle keeps one member for the whole horizon and
  draws from that member's Gaussian, so the particles of a candidate sample the model's epistemic
  uncertainty about the whole trajectory; the P particles are dealt to the E members in equal shares.
- ``"mean"``: as ``"ts"`` but each particle follows its member's mean (no aleatoric noise), the usual
  choice on deterministic simulators, where the predicted noise is model error.

With ``"ts"`` and ``"mean"`` the epistemic term is evaluated, every member on the same state, at one
particle per candidate whose member is drawn uniformly per candidate and plan: an unbiased one-particle
estimate of the particle average at 1/P of its cost. Scores are averaged over particles. Only the horizon
is a Python loop: candidates, particles and members are batch dimensions of one matmul per layer.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch as th

from aif_core import cpu_blocks
from aif_core.ensemble import GaussianEnsemble
from aif_core.memory import keep_freed_memory
from aif_core.objectives import Objective
from aif_core.precision import matmul_precision
from aif_core.reward import RewardFn
from aif_core.validation import check_int

PROPAGATIONS = ("mixture", "ts", "mean")

#: ``value_fn(states) -> values``: (M, S) imagined final states -> (M,) values added after the horizon.
ValueFn = Callable[[th.Tensor], th.Tensor]


@dataclass
class SequenceScores:
    """Scores of candidate sequences, each (B, N): the total and its unweighted parts, particle-averaged.

    ``score`` and ``extrinsic`` are float64 (the extrinsic sum of rewards of any size stays finite);
    ``epistemic`` keeps the states' dtype.
    """

    score: th.Tensor
    extrinsic: th.Tensor
    epistemic: th.Tensor


#: The signature of :func:`member_fixed_rollout`, or of its compiled form (:class:`aif_core.CompiledRollout`).
RolloutFn = Callable[..., SequenceScores]

#: The signature of :func:`member_fixed_steps`, or of a compiled run of them.
StepsFn = Callable[..., "RolloutState"]


def imagine_step(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    objective: Objective,
    states: th.Tensor,
    actions: th.Tensor,
    generator: th.Generator | None = None,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """One imagined step from (s_tau, a_tau) for a flat batch of particles.

    :param ensemble: the transition model.
    :param reward_fn: learned reward model or user function, called as ``reward_fn(s, a, s_next)``.
    :param objective: the objective whose per-step values are computed.
    :param states: (M, S) particle states s_tau.
    :param actions: (M, A) actions a_tau in [-1, 1].
    :param generator: optional random generator.
    :return: next states (M, S), extrinsic values (M,), epistemic values (M,).
    """
    if objective.uses_members:
        mean, logvar = ensemble(states, actions)
        next_states = ensemble.sample_next_state(states, mean, logvar, generator)
    else:
        # Reward-only scores need just the mixture draw: evaluate the drawn member alone.
        mean = logvar = None
        next_states = ensemble.sample_one_member(states, actions, generator)
    # The reward of step tau is scored on (s_tau, a_tau), the pairing it was trained on (thesis §3.4.5).
    reward = reward_fn(states, actions, next_states)
    extrinsic, epistemic = objective.step_values(reward, mean, logvar, generator)
    return next_states, extrinsic, epistemic


def resolve_particles(n_particles: int | None, propagation: str, n_members: int) -> int:
    """The particles per candidate: ``n_particles``, or with None one per predicting member for
    member-fixed propagation (the stratified choice) and 1 for the mixture; checked by
    :func:`check_propagation`."""
    if n_particles is None:
        n_particles = 1 if propagation == "mixture" else n_members
    check_propagation(propagation, n_particles, n_members)
    return n_particles


def check_propagation(propagation: str, n_particles: int, n_members: int) -> None:
    """``ValueError`` unless ``propagation`` is known and, for member-fixed particles, P is a multiple of
    E."""
    if propagation not in PROPAGATIONS:
        raise ValueError(f"unknown propagation {propagation!r}; choose one of {PROPAGATIONS}")
    check_int("n_particles", n_particles)
    if propagation != "mixture" and n_particles % n_members != 0:
        raise ValueError(
            f"propagation={propagation!r} deals the particles to the members in equal shares: n_particles "
            f"must be a multiple of the ensemble size {n_members} (its elites, if set), got {n_particles}"
        )


def score_sequences(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    objective: Objective,
    states: th.Tensor,
    actions: th.Tensor,
    n_particles: int = 1,
    generator: th.Generator | None = None,
    propagation: str = "mixture",
    discount: float = 1.0,
    terminal_value: ValueFn | None = None,
    rollout: RolloutFn | None = None,
    matmul_dtype: th.dtype | None = None,
) -> SequenceScores:
    """Score action sequences from a batch of start states by propagating particles.

    :param ensemble: the transition model.
    :param reward_fn: learned reward model or user function.
    :param objective: the objective to score.
    :param states: (B, S) start states, one per environment.
    :param actions: (B, N, H, A) candidate sequences in [-1, 1].
    :param n_particles: particles P per candidate (a multiple of E unless ``propagation="mixture"``).
    :param generator: optional random generator.
    :param propagation: ``"mixture"``, ``"ts"`` or ``"mean"`` (see the module docstring).
    :param discount: the extrinsic value of step tau is weighted by ``discount ** tau`` (1: the thesis'
        plain sum).
    :param terminal_value: a value of the imagined final state added, times ``discount ** H``, to the
        extrinsic sum (e.g. CHI's critic: the return after the horizon), or None.
    :param rollout: the rollout of member-fixed particles: None for :func:`member_fixed_rollout`, or its
        compiled form (:class:`aif_core.CompiledRollout`, the same values faster); the mixture ignores it.
    :param matmul_dtype: run the ensemble's and a learned reward model's matmuls in this lower precision
        (``th.bfloat16`` or ``th.float16``, see :mod:`aif_core.precision`); None: the parameters' dtype.
    :return: :class:`SequenceScores` with (B, N) tensors, each summed over the horizon.

    The first call on CPU raises glibc's malloc thresholds for the process (:mod:`aif_core.memory`;
    ``AIF_KEEP_FREED_MEMORY=0`` turns that off), so that freed outputs are reused, not page-faulted in anew.
    """
    n_batch, n_cand, horizon, action_dim = actions.shape
    if states.shape != (n_batch, ensemble.state_dim):
        raise ValueError(
            f"states must have shape ({n_batch}, {ensemble.state_dim}), got {tuple(states.shape)}"
        )
    check_propagation(propagation, n_particles, ensemble.n_members)
    if states.device.type == "cpu":
        keep_freed_memory()  # once per process: page faults were a quarter of an eager thesis-size plan
    with matmul_precision(matmul_dtype, ensemble, reward_fn), ensemble.thread_balanced(states.device):
        if propagation == "mixture":
            return _score_mixture(
                ensemble, reward_fn, objective, states, actions, n_particles, generator, discount,
                terminal_value,
            )  # fmt: skip
        return (rollout or member_fixed_rollout)(
            ensemble, reward_fn, objective, states, actions, n_particles, generator, propagation == "ts",
            discount, terminal_value,
        )  # fmt: skip


def _score_mixture(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    objective: Objective,
    states: th.Tensor,
    actions: th.Tensor,
    n_particles: int,
    generator: th.Generator | None,
    discount: float,
    terminal_value: ValueFn | None,
) -> SequenceScores:
    n_batch, n_cand, horizon, action_dim = actions.shape
    shape = (n_batch, n_cand, n_particles)
    x = states[:, None, None, :].expand(*shape, -1).reshape(-1, states.shape[-1])
    # The extrinsic sum is float64, like the step values: extreme rewards must not overflow the score.
    extrinsic = th.zeros(x.shape[0], device=x.device, dtype=th.float64)
    epistemic = th.zeros(x.shape[0], device=x.device, dtype=x.dtype)
    for t in range(horizon):
        a = actions[:, :, None, t, :].expand(*shape, action_dim).reshape(-1, action_dim)
        x, ext, epi = imagine_step(ensemble, reward_fn, objective, x, a, generator)
        extrinsic += discount**t * ext
        epistemic += epi
    if terminal_value is not None:
        extrinsic += discount**horizon * terminal_value(x)
    extrinsic = extrinsic.view(shape).mean(-1)
    epistemic = epistemic.view(shape).mean(-1)
    return SequenceScores(objective.combine(extrinsic, epistemic), extrinsic, epistemic)


def member_fixed_step(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    objective: Objective,
    states: th.Tensor,
    actions: th.Tensor,
    probe_states: th.Tensor | None,
    probe_actions: th.Tensor | None,
    noise: th.Tensor | None,
    generator: th.Generator | None = None,
) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
    """One imagined step of member-fixed particles (:func:`member_fixed_rollout` runs it H times).

    Rows are independent, so a compiled step runs them in blocks
    (:func:`aif_core.cpu_blocks.step_block_rows`), which changes nothing but speed.

    :param ensemble: the transition model.
    :param reward_fn: learned reward model or user function, called as ``reward_fn(s, a, s_next)`` and
        scoring each row on its own.
    :param objective: the objective whose per-step values are computed.
    :param states: (E, M, S) particle states, member e's particles in batch e.
    :param actions: (E, M, A) their actions.
    :param probe_states: (K, S) states at which every member is evaluated for the epistemic value, or None
        (no epistemic term).
    :param probe_actions: (K, A) their actions, or None.
    :param noise: (E, M, S) standard-normal draws for trajectory sampling, or None to follow each member's
        mean (then the log-variance is never computed).
    :param generator: random generator, used by the ``knn`` estimator only.
    :return: next states (E, M, S), extrinsic values (E * M,) in float64, epistemic values (K,) or None.
    """
    block = cpu_blocks.step_block_rows(ensemble, states.device)
    epistemic = None
    if probe_states is not None:
        values = []
        for rows in cpu_blocks.row_blocks(probe_states.shape[0], block):
            moments = ensemble.mean_variance(ensemble.features(probe_states[rows], probe_actions[rows]))
            values.append(objective.epistemic_value_from_variance(*moments, generator))
        epistemic = _cat(values, 0)
    blocks = []
    for rows in cpu_blocks.row_blocks(states.shape[1], block):
        block_noise = None if noise is None else noise[:, rows]
        blocks.append(_particle_step(ensemble, reward_fn, states[:, rows], actions[:, rows], block_noise))
    next_states = _cat([block[0] for block in blocks], 1)
    reward = _cat([block[1] for block in blocks], 1).reshape(-1)  # member-major, as the states
    return next_states, objective.extrinsic_value(reward), epistemic


def _particle_step(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    states: th.Tensor,
    actions: th.Tensor,
    noise: th.Tensor | None,
) -> tuple[th.Tensor, th.Tensor]:
    """Next states (E, M', S) and rewards (E, M') of a block of :func:`member_fixed_step`'s particles."""
    features = ensemble.features(states, actions)  # one batch per member: each particle's own member
    if noise is None:
        delta = ensemble.head_mean(features)
    else:
        mean, logvar = ensemble.moments(features)
        delta = mean + (0.5 * logvar).exp() * noise
    next_states = states + ensemble.delta_normalizer.inverse(delta)
    state_dim, action_dim = states.shape[-1], actions.shape[-1]
    reward = reward_fn(
        states.reshape(-1, state_dim), actions.reshape(-1, action_dim), next_states.reshape(-1, state_dim)
    )
    return next_states, reward.view(states.shape[:2])


def _cat(parts: list[th.Tensor], dim: int) -> th.Tensor:
    """``th.cat`` that leaves a single part as it is (no copy)."""
    return parts[0] if len(parts) == 1 else th.cat(parts, dim)


def member_fixed_rollout(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    objective: Objective,
    states: th.Tensor,
    actions: th.Tensor,
    n_particles: int,
    generator: th.Generator | None,
    sample_noise: bool,
    discount: float,
    terminal_value: ValueFn | None,
    steps: StepsFn | None = None,
    chunk: int | None = None,
) -> SequenceScores:
    """Scores of (B, N, H, A) ``actions`` from (B, S) ``states`` with member-fixed particles (``"ts"`` when
    ``sample_noise``, else ``"mean"``); :func:`score_sequences` checks the arguments and calls it (or its
    compiled form, :class:`aif_core.CompiledRollout`, which ``compile_rollout`` makes).

    :param steps: runs ``chunk`` steps (None: :func:`member_fixed_steps`; a compiled run of them, see
        :meth:`aif_core.CompiledRollout.chunk_steps`).
    :param chunk: steps per call of ``steps``, a divisor of H (None: the whole horizon at once).
    """
    steps = steps or member_fixed_steps
    horizon = actions.shape[2]
    chunk = chunk or horizon
    state = member_fixed_start(ensemble, objective, states, actions, n_particles, generator)
    for t in range(0, horizon, chunk):
        weights = [discount**s for s in range(t, t + chunk)]
        state = steps(
            ensemble,
            reward_fn,
            objective,
            state,
            actions[:, :, t : t + chunk],
            weights,
            sample_noise,
            generator,
        )
    return member_fixed_scores(state, actions, objective, discount, terminal_value)


class RolloutState(NamedTuple):
    """Where member-fixed particles stand between imagined steps: states (E, M, S), member e's in batch
    e; the discounted extrinsic sums (E, M) in float64; the epistemic sums (B, N); and each candidate's
    probe particle (its member, the candidate's index), or None without an epistemic term."""

    x: th.Tensor
    extrinsic: th.Tensor
    epistemic: th.Tensor
    probe: tuple[th.Tensor, th.Tensor] | None


def member_fixed_start(
    ensemble: GaussianEnsemble,
    objective: Objective,
    states: th.Tensor,
    actions: th.Tensor,
    n_particles: int,
    generator: th.Generator | None,
) -> RolloutState:
    """The particles of (B, N, H, A) ``actions`` at (B, S) ``states`` before the first step, the sums at
    zero and the probe particles drawn."""
    n_batch, n_cand = actions.shape[:2]
    n_members, state_dim = ensemble.n_members, ensemble.state_dim
    # Particles laid out (E, B, N, k): member e's particles form batch e of every batched matmul. Made
    # contiguous, so that a compiled run of steps sees the strides its later runs see.
    x = states[None, :, None, None, :].expand(n_members, n_batch, n_cand, n_particles // n_members, state_dim)
    x = x.reshape(n_members, -1, state_dim).contiguous()
    extrinsic = th.zeros(x.shape[:2], device=x.device, dtype=th.float64)  # as in the mixture path
    epistemic = th.zeros(n_batch, n_cand, device=x.device, dtype=x.dtype)
    probe = None
    if objective.uses_members:
        # Each candidate's probe particle: the first particle of a uniformly drawn member.
        member = th.randint(n_members, (n_cand,), device=x.device, generator=generator)
        probe = (member, th.arange(n_cand, device=x.device))
    return RolloutState(x, extrinsic, epistemic, probe)


def member_fixed_steps(
    ensemble: GaussianEnsemble,
    reward_fn: RewardFn,
    objective: Objective,
    start: RolloutState,
    actions: th.Tensor,
    weights: Sequence[float] | th.Tensor,
    sample_noise: bool,
    generator: th.Generator | None,
) -> RolloutState:
    """The imagined steps of (B, N, K, A) ``actions`` (K of the horizon's steps) from ``start``; step k's
    extrinsic values are added times ``weights[k]`` (its discount: floats, or a tensor, so that a compiled
    run of K steps serves every K steps of the horizon)."""
    n_batch, n_cand, n_steps, action_dim = actions.shape
    n_members, state_dim = ensemble.n_members, ensemble.state_dim
    x, extrinsic, epistemic, probe = start
    shape = (n_members, n_batch, n_cand, x.shape[1] // (n_batch * n_cand))
    probe_x = probe_a = noise = None
    for t in range(n_steps):
        a = actions[None, :, :, None, t, :].expand(*shape, action_dim).reshape(n_members, -1, action_dim)
        if probe is not None:
            probe_x = x.view(*shape, state_dim)[probe[0], :, probe[1], 0]  # (N, B, S)
            probe_x = probe_x.transpose(0, 1).reshape(-1, state_dim)
            probe_a = actions[:, :, t, :].reshape(-1, action_dim)
        if sample_noise:
            noise = th.randn(x.shape, device=x.device, dtype=x.dtype, generator=generator)
        x, ext, epi = member_fixed_step(
            ensemble, reward_fn, objective, x, a, probe_x, probe_a, noise, generator
        )
        extrinsic = extrinsic + weights[t] * ext.view(extrinsic.shape)
        if epi is not None:
            epistemic = epistemic + epi.view(n_batch, n_cand)
    return RolloutState(x, extrinsic, epistemic, probe)


def member_fixed_scores(
    end: RolloutState,
    actions: th.Tensor,
    objective: Objective,
    discount: float,
    terminal_value: ValueFn | None,
) -> SequenceScores:
    """The (B, N) scores of (B, N, H, A) ``actions`` after the horizon's last step, the terminal value
    added."""
    n_batch, n_cand, horizon = actions.shape[:3]
    x, extrinsic, epistemic = end.x, end.extrinsic, end.epistemic
    per_member = x.shape[1] // (n_batch * n_cand)  # particles per member and candidate
    if terminal_value is not None:
        extrinsic = extrinsic + discount**horizon * terminal_value(x.reshape(-1, x.shape[-1])).view(
            extrinsic.shape
        )
    extrinsic = extrinsic.view(x.shape[0], n_batch, n_cand, per_member).mean((0, 3))
    return SequenceScores(objective.combine(extrinsic, epistemic), extrinsic, epistemic)
