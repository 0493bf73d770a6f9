"""``python -m sb3_aif.zoo.train --algo aif|chi --env ID [rl_zoo3.train's options]``: the Zoo's training."""

from __future__ import annotations

import sys

from sb3_aif.zoo.registry import register_algos, with_default_conf


def main() -> None:
    """Register AIF and CHI with the Zoo, then run ``rl_zoo3.train.train`` on ``sys.argv``."""
    register_algos()
    sys.argv = with_default_conf(sys.argv)
    from rl_zoo3.train import train

    train()


if __name__ == "__main__":
    main()
