"""
``python -m sb3_bae.experiments.exploration``: an alias of the suite command (``sb3_bae.experiments.suite``),
kept so that older commands keep working; it takes the same arguments and has the same defaults.
"""

from sb3_bae.experiments.suite import main

__all__ = ["main"]

if __name__ == "__main__":
    main()
