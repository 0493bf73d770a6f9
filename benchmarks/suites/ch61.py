"""The ``ch61`` suite: thesis §6.1.4's hybrid predictive coding experiments on scikit-learn's 8x8 digits.

MNIST is not shipped by any installable package here (nothing may download at run time), so the suite uses
the 1797 digits bundled with scikit-learn (pixels scaled to [0, 1]), split once (seed-independent) into
1300 training and 497 test images, with the thesis' sizes scaled to them: 64-256-256-10 instead of
784-500-500-10. As in the thesis: tanh, weight normalisation on theta, Adam (learning rate 0.01), batch 64,
test accuracy on the whole test set every 100 batches, labels clamped at the top in training and free at
test. Settings the thesis gives but the digits do not suit, and settings it does not give, were chosen on
seed 100 (not reported): kappa 0.1 (thesis 0.01: with 64 pixels instead of 784 the bottom-up drive of eq.
6.8 is about 12 times weaker, and on seed 100 standard predictive coding with 100 iterations at 0.01 fell
to 80% test accuracy after 300 batches while at 0.1 it learned as the hybrid does), 1000 batches (about
49 epochs), a free top of standard predictive coding initialised at 0. Inference takes the network's
default Euler steps with the monotone safeguard (a step that would raise an example's free energy is
refused and its step size halved), which at kappa 0.1 keeps it from diverging once Adam has grown the
generative gains.

Runs (one JSON file per variant and seed, written when the run ends, skipped when present):

- ``hpc``, ``pc``: 100 iterations, no threshold (Fig. 6.3A, Fig. 6.5D; claims 14, 16).
- ``hpc-10``, ``pc-10``: 10 iterations (Fig. 6.5A; claim 16).
- ``hpc-adaptive``: the 0.005 threshold over 2000 batches, every image (training and test) turned by 90
  degrees from batch 1000 on (Fig. 6.4B and the shift; claim 15).
- ``hpc-n100``, ``hpc-n500``, ``hpc-n1000``: training sets of 100, 500 and 1000 images (§6.1.4 "Learning
  with limited data"; the thesis' 5000 is more than the digits hold, so the fourth size is the whole 1300,
  the ``hpc`` run; claim 17).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from aif_core.predictive_coding import HybridPredictiveCoding
from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.store import now

N_TEST = 497
SPLIT_SEED = 12345


@dataclass(frozen=True)
class Ch61Config:
    """One training run of the ch61 suite.

    :param sizes: nodes per layer, data first.
    :param amortised: hybrid (True) or standard (False) predictive coding.
    :param iterations: most inference iterations N.
    :param threshold: stopping threshold on the summed mean squared errors, or None.
    :param step_size: kappa of eq. 6.8.
    :param lr: Adam's learning rate for theta and phi.
    :param batch_size: training batch size.
    :param batches: training batches of the run.
    :param eval_every: batches between test evaluations (also one before training).
    :param n_train: training images used (None: all).
    :param shift: whether the run lasts ``2 * batches`` batches, every image (training and test) turned by
        90 degrees from batch ``batches`` on.
    :param monotone: the network's safeguard of the Euler steps (a step that would raise an example's free
        energy is refused and that example's step size halved).
    """

    sizes: tuple[int, ...] = (64, 128, 128, 10)
    amortised: bool = True
    iterations: int = 100
    threshold: float | None = None
    step_size: float = 0.1
    lr: float = 0.01
    batch_size: int = 64
    batches: int = 1000
    eval_every: int = 100
    n_train: int | None = None
    shift: bool = False
    monotone: bool = True


#: Variant -> its changes to the default configuration.
VARIANTS: dict[str, dict[str, Any]] = {
    "hpc": {},
    "pc": dict(amortised=False),
    "hpc-10": dict(iterations=10),
    "pc-10": dict(amortised=False, iterations=10),
    "hpc-adaptive": dict(threshold=0.005, shift=True),
    "hpc-n100": dict(n_train=100),
    "hpc-n500": dict(n_train=500),
    "hpc-n1000": dict(n_train=1000),
}
SEEDS = (0, 1, 2)
#: Profile -> overrides of every variant ("test": a seconds-long smoke run of the same program).
PROFILES: dict[str, dict[str, Any]] = {
    "cpu": {},
    "test": dict(sizes=(64, 16, 10), batches=20, eval_every=10),
}


def digits() -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """scikit-learn's 8x8 digits as (train x, train labels, test x, test labels), pixels in [0, 1]; the
    split is fixed (seed :data:`SPLIT_SEED`), the last :data:`N_TEST` images of a permutation are the test
    set."""
    from sklearn.datasets import load_digits

    data = load_digits()
    x = th.tensor(data.data / 16.0, dtype=th.float32)
    y = th.tensor(data.target, dtype=th.long)
    order = th.randperm(len(y), generator=th.Generator().manual_seed(SPLIT_SEED))
    train, test = order[:-N_TEST], order[-N_TEST:]
    return x[train], y[train], x[test], y[test]


def turn(x: th.Tensor) -> th.Tensor:
    """8x8 images (flattened) turned by 90 degrees: the distribution shift of the ``hpc-adaptive`` run."""
    return th.rot90(x.reshape(-1, 8, 8), 1, (1, 2)).reshape(-1, 64)


def evaluate(net: HybridPredictiveCoding, x: th.Tensor, y: th.Tensor) -> dict[str, float]:
    """Test accuracy of inference (the network's own iterations and threshold), its iterations, the
    bottom layer's mean squared error at the end (Fig. 6.3B's generative loss), the share of example-steps
    the safeguard refused and, for the hybrid, the amortised sweep's accuracy."""
    res = net.infer(x)
    out = dict(
        accuracy=float((res.top.argmax(-1) == y).float().mean()),
        iterations=res.iterations,
        free_energy=res.free_energy,
        generative_mse=float(((res.mu[0] - net.predict_down(1, res.mu[1])) ** 2).mean().detach()),
        refused=res.refused / max(1, len(y) * res.iterations),
    )
    if net.amortised:
        out["amortised_accuracy"] = float((net.classify(x, iterations=0) == y).float().mean())
    return out


def train_run(cfg: Ch61Config, seed: int) -> dict[str, Any]:
    """One run: ``cfg.batches`` batches (twice that with ``cfg.shift``) of Algorithm 2 with labels clamped
    and test evaluations every ``cfg.eval_every``; returns the per-batch iterations, initial free
    energies and refused steps, the evaluations and the images generated from each label."""
    th.manual_seed(seed)
    gen = th.Generator().manual_seed(seed)
    x_train, y_train, x_test, y_test = digits()
    if cfg.n_train is not None:
        keep = th.randperm(len(y_train), generator=gen)[: cfg.n_train]
        x_train, y_train = x_train[keep], y_train[keep]
    n_top = cfg.sizes[-1]
    net = HybridPredictiveCoding(
        cfg.sizes, cfg.amortised, cfg.iterations, cfg.step_size, cfg.threshold, monotone=cfg.monotone
    )
    opt = th.optim.Adam(net.parameters(), lr=cfg.lr)
    order = th.empty(0, dtype=th.long)
    iterations, free_energy, refused, evals = [], [], [], []
    wall = time.perf_counter()
    total = 2 * cfg.batches if cfg.shift else cfg.batches
    for batch in range(total + 1):
        shifted = cfg.shift and batch >= cfg.batches
        if batch % cfg.eval_every == 0:
            with th.no_grad():
                evals.append(dict(batch=batch, **evaluate(net, turn(x_test) if shifted else x_test, y_test)))
        if batch == total:
            break
        while len(order) < cfg.batch_size:  # epochs of the training set, reshuffled, cut into batches
            order = th.cat([order, th.randperm(len(y_train), generator=gen)])
        idx, order = order[: cfg.batch_size], order[cfg.batch_size :]
        x = turn(x_train[idx]) if shifted else x_train[idx]
        opt.zero_grad()
        loss, inference = net.learn(x, th.nn.functional.one_hot(y_train[idx], n_top).float())
        loss.backward()
        opt.step()
        iterations.append(inference.iterations)
        free_energy.append(inference.initial_free_energy)
        refused.append(inference.refused)
    samples = net.generate(th.eye(n_top)).detach()
    return dict(
        iterations=iterations,
        initial_free_energy=free_energy,
        refused=refused,
        evals=evals,
        samples=samples.tolist(),
        seconds=time.perf_counter() - wall,
    )


def config_of(variant: str, profile: str) -> Ch61Config:
    """The configuration of ``variant`` under ``profile``."""
    return replace(Ch61Config(), **{**VARIANTS[variant], **PROFILES[profile]})


def result_path(results_dir: Path, profile: str, variant: str, seed: int) -> Path:
    """Where a run's results go: ``<results>/ch61/<profile>/<variant>/seed<k>.json``."""
    return Path(results_dir) / "ch61" / profile / variant / f"seed{seed}.json"


def run_suite(
    profile: str, results_dir: Path, seeds: list[int] | None = None, variants: list[str] | None = None
) -> int:
    """``python -m benchmarks run --suite ch61 [--task hpc pc ...] [--seeds ...]``: every unfinished run
    (variant x seed) one after the other on one thread; returns the exit status."""
    if profile not in PROFILES:
        print(f"the ch61 suite has profiles {', '.join(PROFILES)}, not {profile!r}")
        return 2
    unknown = sorted(set(variants or ()) - set(VARIANTS))
    if unknown:
        print(f"the ch61 suite has the variants {', '.join(VARIANTS)}, not {unknown}")
        return 2
    th.set_num_threads(1)
    for variant in variants or VARIANTS:
        for seed in seeds or SEEDS:
            path = result_path(results_dir, profile, variant, seed)
            if path.exists():
                print(f"done already: {path}")
                continue
            cfg = config_of(variant, profile)
            res = dict(
                variant=variant, seed=seed, profile=profile, config=asdict(cfg), date=now(),
                commit=commit_info(), machine=machine_info(), threads=th.get_num_threads(),
                **train_run(cfg, seed),
            )  # fmt: skip
            path.parent.mkdir(parents=True, exist_ok=True)
            part = path.with_suffix(".part")
            part.write_text(json.dumps(res) + "\n")
            os.replace(part, path)  # a killed run leaves no file, so it reruns whole
            print(f"wrote {path} in {res['seconds']:.1f}s", flush=True)
    return 0


def load(results_dir: Path, profile: str) -> dict[str, list[dict[str, Any]]]:
    """Finished runs by variant (each sorted by seed)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for variant in VARIANTS:
        files = sorted((Path(results_dir) / "ch61" / profile / variant).glob("seed*.json"))
        runs = [json.loads(p.read_text()) for p in files]
        if runs:
            out[variant] = sorted(runs, key=lambda r: r["seed"])
    return out


def curve(runs: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(batches, per-seed values ``(seeds, evaluations)``) of an evaluation statistic."""
    batches = np.array([e["batch"] for e in runs[0]["evals"]])
    return batches, np.array([[e[key] for e in r["evals"]] for r in runs], dtype=float)
