"""Bayesian dynamics models in plain torch, behind one interface (``DynamicsModel``)."""

import difflib
import importlib
import inspect
import math
import numbers
import types
import typing
from collections.abc import Sequence
from typing import Any

import numpy as np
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

# Float arguments that are scales, rates or standard deviations (> 0) and weights or floors (>= 0), whichever
# model takes them; everything else a model checks itself
_POSITIVE = frozenset(
    {
        "learning_rate",
        "lengthscale",
        "lengthscale_ratio",
        "outputscale",
        "noise",
        "noise_std",
        "prior_std",
        "init_std",
        "update_step_size",
        "spectral_coefficient",
    }
)
_NON_NEGATIVE = frozenset({"min_noise", "jitter", "weight_decay", "dropout", "beta", "kl_weight", "log_var_bound_coef"})


def _is_integer(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_positive_int_sequence(value: Any) -> bool:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        return False
    return all(_is_integer(width) and width > 0 for width in value)


def _problem(name: str, annotation: Any, value: Any) -> str | None:
    """What is wrong with ``value`` for an argument annotated ``annotation``, ``None`` if nothing."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        rest = [arg for arg in args if arg is not type(None)]
        if value is None or len(rest) != 1:
            return None
        return _problem(name, rest[0], value)
    if annotation is bool:
        return None if isinstance(value, (bool, np.bool_)) else "must be a bool"
    if annotation is int:
        # A count: 2.7 would be truncated silently, 0 leaves nothing to count
        return None if _is_integer(value) and value >= 1 else "must be a positive integer"
    if annotation is float:
        if not _is_real(value) or not math.isfinite(value):
            return "must be a finite number"
        if name in _POSITIVE and value <= 0:
            return "must be positive"
        if name in _NON_NEGATIVE and value < 0:
            return "must be non-negative"
        return None
    if annotation is str:
        return None if isinstance(value, str) else "must be a string"
    if origin in (tuple, list, Sequence) and args and args[0] is int:
        return None if _is_positive_int_sequence(value) else "must be a sequence of positive integers"
    if origin is type and args and inspect.isclass(args[0]):
        base = args[0]
        return None if inspect.isclass(value) and issubclass(value, base) else f"must be a subclass of {base.__name__}"
    return None


def _check_kwargs(name: str, model_class: type, kwargs: dict[str, Any]) -> None:
    """Unknown and ill-typed constructor arguments as ``ValueError`` naming the argument, before building."""
    where = f"make_dynamics({name!r}) ({model_class.__name__})"
    parameters = dict(inspect.signature(model_class.__init__).parameters)
    parameters.pop("self", None)
    for space in ("observation_space", "action_space"):
        parameters.pop(space, None)
    if not any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters.values()):
        accepted = sorted(parameters)
        for key in kwargs:
            if key not in parameters:
                close = difflib.get_close_matches(key, accepted, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"{where}: unknown argument {key!r}{hint}; its arguments are {accepted}")
    try:
        hints = typing.get_type_hints(model_class.__init__)
    except Exception:  # annotations that do not resolve: leave the checks to the model
        hints = {}
    for key, value in kwargs.items():
        problem = _problem(key, hints[key], value) if key in hints else None
        if problem is not None:
            raise ValueError(f"{where}: {key} {problem}, got {value!r}")


def make_dynamics(name: str, observation_space: spaces.Space, action_space: spaces.Space, **kwargs: Any) -> DynamicsModel:
    """
    Build a dynamics model by name.

    Before building, every keyword argument is checked against the model's constructor: an unknown name, a count
    that is not a positive integer, a ``float`` that is not finite (or not positive where it is a scale, rate or
    standard deviation, negative where it is a weight or a floor) raise a ``ValueError`` naming the argument.

    :param name: one of ``DYNAMICS_MODELS`` (``exact_gp``, ``svgp``, ``deep_kernel``, ``ensemble``, ``bnn``)
    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param kwargs: passed to the model's constructor
    :return: the model
    """
    if not isinstance(name, str) or name not in DYNAMICS_MODELS:
        raise ValueError(f"Unknown dynamics model {name!r}; choose one of {sorted(DYNAMICS_MODELS)}")
    module_name, class_name = DYNAMICS_MODELS[name]
    model_class = getattr(importlib.import_module(module_name), class_name)
    _check_kwargs(name, model_class, kwargs)
    return model_class(observation_space, action_space, **kwargs)


def __getattr__(name: str) -> type:
    # ``from sb3_bae.dynamics import SVGPDynamics``: each model class from its own module, imported on first use
    for module_name, class_name in DYNAMICS_MODELS.values():
        if name == class_name:
            return getattr(importlib.import_module(module_name), class_name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
