"""The paper's environments (placeholder until the envs module lands)."""


def register_envs() -> None:
    """Register the ``sb3_bae/`` environments with gymnasium."""


__all__ = ["register_envs"]
