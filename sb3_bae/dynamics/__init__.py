"""Bayesian dynamics models in plain torch, behind one interface (``DynamicsModel``)."""

import importlib
from typing import Any

from gymnasium import spaces

from sb3_bae.dynamics.base import DynamicsModel, Prediction
from sb3_bae.dynamics.data import TransitionDataset

__all__ = ["DYNAMICS_MODELS", "DynamicsModel", "Prediction", "TransitionDataset", "make_dynamics"]

# name -> (module, class); imported lazily so that one model's import cost is not everyone's.
DYNAMICS_MODELS: dict[str, tuple[str, str]] = {
    "exact_gp": ("sb3_bae.dynamics.exact_gp", "ExactGPDynamics"),
    "svgp": ("sb3_bae.dynamics.svgp", "SVGPDynamics"),
    "deep_kernel": ("sb3_bae.dynamics.deep_kernel", "DeepKernelDynamics"),
    "ensemble": ("sb3_bae.dynamics.ensemble", "EnsembleDynamics"),
    "bnn": ("sb3_bae.dynamics.bnn", "BNNDynamics"),
}


def make_dynamics(name: str, observation_space: spaces.Space, action_space: spaces.Space, **kwargs: Any) -> DynamicsModel:
    """
    Build a dynamics model by name.

    :param name: one of ``DYNAMICS_MODELS`` (``exact_gp``, ``svgp``, ``deep_kernel``, ``ensemble``, ``bnn``)
    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param kwargs: passed to the model's constructor
    """
    if name not in DYNAMICS_MODELS:
        raise ValueError(f"Unknown dynamics model {name!r}; choose one of {sorted(DYNAMICS_MODELS)}")
    module_name, class_name = DYNAMICS_MODELS[name]
    model_class = getattr(importlib.import_module(module_name), class_name)
    return model_class(observation_space, action_space, **kwargs)
