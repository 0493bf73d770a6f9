"""``python -m sb3_aif.zoo.enjoy --algo aif|chi --env ID -f LOGS [rl_zoo3.enjoy's options]``: the Zoo's
evaluation of a trained agent."""

from __future__ import annotations

from sb3_aif.zoo.registry import register_algos


def main() -> None:
    """Register AIF and CHI with the Zoo, then run ``rl_zoo3.enjoy.enjoy`` on ``sys.argv``."""
    register_algos()
    from rl_zoo3.enjoy import enjoy

    enjoy()


if __name__ == "__main__":
    main()
