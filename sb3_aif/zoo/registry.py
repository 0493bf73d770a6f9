"""RL Baselines3 Zoo integration: AIF and CHI as Zoo algorithms, hyperparameters for the benchmarked tasks.

The Zoo picks algorithms from its ``rl_zoo3.utils.ALGOS`` registry (``--algo`` accepts its keys), so an
external algorithm is added to it before the Zoo's own ``train()`` or ``enjoy()`` runs. The entry scripts
``python -m sb3_aif.zoo.train`` and ``python -m sb3_aif.zoo.enjoy`` do that, and take every argument of
``python -m rl_zoo3.train`` / ``rl_zoo3.enjoy``. Without ``--conf-file`` they read this package's
``hyperparams/<algo>.yml`` (the Zoo's format: one entry per env id, the cpu profile of the benchmarks, and a
``default`` entry of the class defaults for any other env);
importing ``sb3_aif`` registers the ``sb3_aif/...`` env ids. Needs the ``zoo`` extra (rl_zoo3).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from sb3_aif.aif import AIF
from sb3_aif.chi import CHI

#: The Zoo names of this package's algorithms.
ZOO_ALGOS = {"aif": AIF, "chi": CHI}
#: The Zoo-format hyperparameter files, ``<algo>.yml``.
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"


def register_algos() -> None:
    """Add ``aif`` and ``chi`` to the Zoo's algorithm registry (idempotent)."""
    from rl_zoo3.utils import ALGOS

    ALGOS.update(ZOO_ALGOS)


def with_default_conf(argv: Sequence[str]) -> list[str]:
    """``argv`` with ``--conf-file hyperparams/<algo>.yml`` added for an ``aif``/``chi`` run that names none.

    :param argv: the command line, ``sys.argv`` style (program name first).
    :return: a new list; unchanged when a conf file is given or the algorithm is not this package's.
    """
    argv = list(argv)
    if "-conf" in argv or "--conf-file" in argv or "--algo" not in argv:
        return argv
    index = argv.index("--algo") + 1
    algo = argv[index] if index < len(argv) else None
    if algo not in ZOO_ALGOS:
        return argv
    return [*argv, "--conf-file", str(HYPERPARAMS_DIR / f"{algo}.yml")]
