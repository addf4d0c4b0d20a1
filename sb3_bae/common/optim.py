"""Optimiser settings shared by the models that take many small gradient steps per real step."""

import torch as th

__all__ = ["adam_kwargs"]


def _version(text: str) -> tuple[int, int]:
    major, minor = text.split("+")[0].split(".")[:2]
    return int(major), int(minor)


def adam_kwargs(device: th.device | str) -> dict[str, bool]:
    """
    Keyword arguments for ``torch.optim.Adam`` on ``device``: the fused implementation where this torch has it
    (CUDA; the CPU from torch 2.4), one kernel for all parameters instead of a dozen small operations per
    parameter tensor. For the small networks here that is most of an optimiser step's cost.

    :param device: the device of the parameters
    """
    device_type = th.device(device).type
    if device_type == "cuda" or (device_type == "cpu" and _version(th.__version__) >= (2, 4)):
        return {"fused": True}
    return {}
