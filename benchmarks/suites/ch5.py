"""The ``ch5`` suite: thesis ch. 5's simulated observers on the categorisation task.

For every seed ("participant": one omission layout and one sequence of stimuli) an observer of each
strategy (expected information, predictive, uncertainty, random) plays the same trials of
:class:`sb3_aif.envs.information_sampling.InformationSampling` (15 blocks of 15 trials, §5.2), fixating by
its score, answering with the most probable category and learning from the feedback. Per trial it records
the answer's correctness, the fixated locations and their omission probabilities, the information gained
(eq. 5.7) and, at each fixation and under the observer's own beliefs, the probability that the
expected-information and predictive choices coincide (ties broken at random).

One ``seed<k>.json`` per seed under ``<results>/ch5/<profile>/``: a run resumes by skipping the seeds whose
file exists. The human eye-tracking data of ch. 5 are not available, so the suite reproduces what the
models predict, not their fit to people.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch as th

from aif_core.information_sampling import SamplingObserver, tie_agreement
from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.store import now
from benchmarks.suites.registry import SUITES
from sb3_aif.envs.information_sampling import InformationSampling, revealed_feature

#: Strategies of the suite: the three scores of §5.2 and a random control (§5.3.3).
STRATEGIES = ("expected_information", "predictive", "uncertainty", "random")


@dataclass
class Ch5Config:
    """Settings of the ch5 suite (thesis values unless noted).

    :param blocks: blocks of the experiment (thesis: 15).
    :param trials_per_block: trials per block (thesis: 15).
    :param concentration: the learner's prior count per cell (uniform, §5.3.2; its scale is ours).
    """

    blocks: int = 15
    trials_per_block: int = 15
    concentration: float = 1.0


def run_observer(strategy: str, seed: int, cfg: Ch5Config) -> dict[str, list]:
    """One observer of ``strategy`` through the experiment of participant ``seed``.

    :return: per trial: ``correct``, ``locations``, ``omission`` (of the fixated locations), ``gain``
        (bits, summed over the reveals), ``agreement`` (per fixation).
    """
    env = InformationSampling()
    _, info = env.reset(seed=seed)
    layout = info["omission"]
    observer = SamplingObserver(
        strategy, concentration=cfg.concentration, generator=th.Generator().manual_seed(seed)
    )
    out: dict[str, list] = {k: [] for k in ("correct", "locations", "omission", "gain", "agreement")}
    for trial in range(cfg.blocks * cfg.trials_per_block):
        if trial:
            env.reset()
        observer.begin_trial()
        gain, agreement = 0.0, []
        for _ in range(env.n_reveals):
            allowed = observer.unrevealed()
            agreement.append(
                float(
                    tie_agreement(
                        observer.scores("expected_information"), observer.scores("predictive"), allowed
                    )
                )
            )
            location = observer.fixate()
            obs, *_ = env.step(location)
            gain += observer.see(location, revealed_feature(obs, location))
        obs, reward, *_ = env.step(env.n_locations + observer.answer())
        observer.learn(int(obs[-1]) - 1)
        out["correct"].append(reward)
        out["locations"].append(observer.locations)
        out["omission"].append([float(layout[loc]) for loc in observer.locations])
        out["gain"].append(gain)
        out["agreement"].append(agreement)
    return out


def run_seed(seed: int, cfg: Ch5Config) -> dict[str, Any]:
    """Every strategy on participant ``seed``."""
    start = time.perf_counter()
    layout = InformationSampling().reset(seed=seed)[1]["omission"].tolist()
    res: dict[str, Any] = dict(
        seed=seed, config=asdict(cfg), omission=layout, date=now(), commit=commit_info(),
        machine=machine_info(), threads=th.get_num_threads(),
        strategies={s: run_observer(s, seed, cfg) for s in STRATEGIES},
    )  # fmt: skip
    res["wall_seconds"] = time.perf_counter() - start
    return res


#: Profile -> (seeds, config); "test" is a seconds-long smoke run of the same program.
PROFILES: dict[str, tuple[tuple[int, ...], Ch5Config]] = {
    "cpu": (SUITES["ch5"].seeds, Ch5Config()),
    "test": ((0, 1, 2), Ch5Config(blocks=6, trials_per_block=3)),
}


def run_suite(profile: str, results_dir: Path, seeds: list[int] | None = None) -> int:
    """``python -m benchmarks run --suite ch5 [--profile test] [--seeds ...]``: one ``seed<k>.json`` per
    seed into ``<results>/ch5/<profile>/``, skipping seeds already written; returns the exit status."""
    if profile not in PROFILES:
        print(f"the ch5 suite has profiles {', '.join(PROFILES)}, not {profile!r}")
        return 2
    th.set_num_threads(1)
    default_seeds, cfg = PROFILES[profile]
    out = Path(results_dir) / "ch5" / profile
    out.mkdir(parents=True, exist_ok=True)
    for seed in seeds if seeds is not None else default_seeds:
        path = out / f"seed{seed}.json"
        if path.exists():
            print(f"seed {seed}: {path} exists, skipped", flush=True)
            continue
        res = run_seed(seed, cfg)
        partial = path.with_suffix(".json.partial")
        partial.write_text(json.dumps(res) + "\n")
        partial.replace(path)  # a killed run leaves no half-written result
        print(f"seed {seed}: wrote {path} in {res['wall_seconds']:.1f}s", flush=True)
    return 0
