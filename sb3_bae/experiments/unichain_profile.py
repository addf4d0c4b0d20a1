"""
The Unichain profile command, kept under its old name: ``python -m sb3_bae.experiments.unichain_profile`` is
``python -m sb3_bae.experiments.belief_profile`` (same options, same text output; see that module).
"""

from sb3_bae.experiments.belief_profile import ChainProfile, ChainProfileCallback, main, profile_run

__all__ = ["ChainProfile", "ChainProfileCallback", "main", "profile_run"]

if __name__ == "__main__":
    main()
