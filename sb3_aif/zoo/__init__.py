"""RL Baselines3 Zoo integration: AIF and CHI as Zoo algorithms (:mod:`sb3_aif.zoo.registry`), and the
entry scripts ``python -m sb3_aif.zoo.train`` / ``python -m sb3_aif.zoo.enjoy``."""

from sb3_aif.zoo.registry import HYPERPARAMS_DIR, ZOO_ALGOS, register_algos, with_default_conf

__all__ = ["HYPERPARAMS_DIR", "ZOO_ALGOS", "register_algos", "with_default_conf"]
