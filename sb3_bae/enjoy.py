"""
Run a trained agent with the RL Zoo (``rl_zoo3.enjoy``), with this package's algorithms and environments
registered. Every flag of the Zoo's ``enjoy.py`` works::

    python -m sb3_bae.enjoy --algo bae_ppo --env sb3_bae/Unichain-v0 -f logs/ -n 200 --no-render

(also installed as the console script ``sb3-bae-enjoy``). The Unichain and Mountain Car environments have no
``human`` rendering: pass ``--no-render`` for them.
"""

import sys
from collections.abc import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> None:
    """
    Register the algorithms and run the Zoo's ``enjoy``.

    :param argv: arguments (without the program name), ``None`` for ``sys.argv[1:]``
    """
    from rl_zoo3.enjoy import enjoy

    import sb3_bae.zoo  # noqa: F401  (registers the algorithms and environments)

    saved = sys.argv
    sys.argv = [saved[0], *(sys.argv[1:] if argv is None else argv)]
    try:
        enjoy()
    finally:
        sys.argv = saved


if __name__ == "__main__":
    main()
